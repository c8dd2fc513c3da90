"""Signals (issue 18): SIGTERM is handled like Ctrl-C (status interrupted, partial results kept,
one line, exit 143), SIGINT is honoured when inherited as ignored, and the web-viewer child
never outlives its parent. Real signals to real ``trackagent`` processes; every wait is on a
file or an output line, none on a clock."""

from __future__ import annotations

import fcntl
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from trackagent.data.sources.folder import write_depth_folder
from trackagent.score.records import read_records

from conftest import K

CLI = [sys.executable, "-c", "from trackagent.cli.main import run; run()"]
ENV = {**os.environ, "OMP_NUM_THREADS": "1", "COLUMNS": "200", "DISPLAY": "", "WAYLAND_DISPLAY": ""}
DEADLINE_S = 240  # only a bound for a broken run: every wait ends on a condition


def _wait_for(cond, proc) -> None:
    deadline = time.monotonic() + DEADLINE_S
    while not cond():
        assert proc.poll() is None, "the command ended before the signal could be sent"
        assert time.monotonic() < deadline, "condition never met"
        time.sleep(0.05)


def _frames_recorded(run: Path) -> int:
    try:
        return len({r.index for r in read_records(run / "records.csv")})
    except Exception:  # not written yet, or a row half-flushed
        return 0


@pytest.fixture
def long_folder(box_sources, tmp_path):
    """The moving box four times over (48 frames) as a depth folder, with its mesh and first pose."""
    root, _, _, depths = box_sources
    write_depth_folder(tmp_path / "long", list(depths) * 4, K)
    return root, tmp_path / "long"


def _track_jsonl(root: Path, folder: Path, out: Path, **popen):
    """``track --source folder --jsonl`` writing into a 4 KiB pipe that nobody reads yet: the run
    blocks on its stdout after a few frames, so a signal sent then always lands mid-run."""
    r, w = os.pipe()
    fcntl.fcntl(w, fcntl.F_SETPIPE_SZ, 4096)
    err = open(out.parent / f"{out.name}.stderr", "w+")
    proc = subprocess.Popen(CLI + ["track", "--tracker", "icp", "--source", str(folder), "--intrinsics",
                                   str(folder / "intrinsics.json"), "--model", str(root / "box.ply"),
                                   "--init-pose", str(root / "init.json"), "--jsonl", "--out", str(out)],
                            stdout=w, stderr=err, env=ENV, **popen)
    os.close(w)
    return proc, os.fdopen(r), err


def _finish(proc, stdout, err) -> str:
    stdout.read()  # drain: the run may still flush its last lines
    proc.wait(timeout=DEADLINE_S)
    err.seek(0)
    return err.read()


def _assert_interrupted(out: Path, text: str, code: int) -> None:
    lines = [ln for ln in text.splitlines() if ln.startswith("interrupted at")]
    assert len(lines) == 1, text
    assert "Traceback" not in text, text
    conf = json.loads((out / "config.json").read_text())
    assert conf["status"] == "interrupted" and conf["interrupted_at"], conf
    assert code in (129, 130, 143)


@pytest.mark.slow  # starts processes or trains
def test_sigterm_on_track_source_like_ctrl_c(long_folder, tmp_path):
    root, folder = long_folder
    out = tmp_path / "run"
    proc, stdout, err = _track_jsonl(root, folder, out)
    _wait_for(lambda: _frames_recorded(out) >= 3, proc)
    proc.send_signal(signal.SIGTERM)
    text = _finish(proc, stdout, err)
    assert proc.returncode == 143, text
    _assert_interrupted(out, text, proc.returncode)
    n = _frames_recorded(out)
    assert 3 <= n < 48
    assert (out / "results.csv").is_file()  # partial results kept


@pytest.mark.slow  # starts processes or trains
def test_sigint_honoured_when_inherited_as_ignored(long_folder, tmp_path):
    """A background job of a shell script starts with SIGINT ignored; `kill -INT` still stops it."""
    root, folder = long_folder
    out = tmp_path / "run"
    proc, stdout, err = _track_jsonl(root, folder, out,
                                     preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_IGN))
    _wait_for(lambda: _frames_recorded(out) >= 3, proc)
    proc.send_signal(signal.SIGINT)
    text = _finish(proc, stdout, err)
    assert proc.returncode == 130, text
    _assert_interrupted(out, text, proc.returncode)


def _signal_eval_after_first_job(tiny, out: Path, scenes: str, trackers: str, sig: int, **popen) -> tuple[int, str]:
    """Start ``eval`` into ``out``, send ``sig`` once its first job is stored; return the exit
    code and the output. Four tracker seeds per (tracker, scene): after the first job (start-up
    included) the others take ~1 s each, so jobs are left when the signal lands on a loaded machine."""
    args = ["eval", "--dataset", str(tiny), "--scenes", scenes, "--trackers", trackers, "--frames", "all",
            "--seeds", "0-3", "--out", str(out)]
    proc = subprocess.Popen(CLI + args, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=ENV,
                            **popen)
    _wait_for(lambda: (out / "jobs").is_dir() and any((out / "jobs").glob("*.json")), proc)
    proc.send_signal(sig)
    output, _ = proc.communicate(timeout=DEADLINE_S)
    return proc.returncode, output


@pytest.mark.slow  # starts processes or trains
def test_sighup_on_eval_is_an_interrupt_and_nohup_keeps_running(tiny, tmp_path):
    """The terminal closing (SIGHUP) stops an eval like Ctrl-C: exit 129, status interrupted,
    not 'running' (which would block the folder). Under nohup (SIGHUP ignored) it runs on."""
    code, output = _signal_eval_after_first_job(tiny, tmp_path / "e", "48,49", "icp", signal.SIGHUP,  # a terminal's
                                                preexec_fn=lambda: signal.signal(signal.SIGHUP, signal.SIG_DFL))
    assert code == 129, output
    _assert_interrupted(tmp_path / "e", output, code)
    code, output = _signal_eval_after_first_job(tiny, tmp_path / "n", "48,49", "icp", signal.SIGHUP,
                                                preexec_fn=lambda: signal.signal(signal.SIGHUP, signal.SIG_IGN))
    assert code == 0, output
    assert json.loads((tmp_path / "n" / "config.json").read_text())["status"] == "complete"


@pytest.mark.slow  # starts processes or trains
def test_sigterm_on_eval_keeps_finished_jobs(tiny, tmp_path):
    """SIGTERM after the first of eight jobs (icp and the agent, four seeds each): exit 143, one
    line, status interrupted, the finished jobs kept for --resume (tests/test_robust.py resumes)."""
    out = tmp_path / "e"
    code, output = _signal_eval_after_first_job(tiny, out, "48", "icp,trackagent", signal.SIGTERM)
    assert code == 143, output
    _assert_interrupted(out, output, code)
    assert f"partial results in {out}" in " ".join(output.split())
    kept = list((out / "jobs").glob("*.json"))
    assert 1 <= len(kept) < 8 and not (out / "summary.json").exists()
    assert not (out / ".trackagent.lock").exists()  # the run lock released on the way out


def _group_alive(pgid: int) -> bool:
    try:
        os.killpg(pgid, 0)
        return True
    except ProcessLookupError:
        return False


@pytest.mark.slow  # starts processes or trains
@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGKILL])
def test_viewer_child_ends_with_its_parent(tmp_path, sig):
    """The `rerun --serve-web` child (and the viewer binary under it) ends when the process
    that started it ends, however it ends: SIGTERM with the default action, or SIGKILL."""
    from trackagent.viewers.serve import _port_free, free_port

    web = free_port("127.0.0.1", 21000)
    grpc = free_port("127.0.0.1", web + 1)
    script = ("import sys, time\n"
              "from trackagent.viewers.serve import ServeConfig, WebServer\n"
              f"s = WebServer(ServeConfig('127.0.0.1', {web}, {grpc}))\n"
              "print(s.proc.pid, flush=True)\n"
              "sys.stdin.read()\n")
    parent = subprocess.Popen([sys.executable, "-c", script], stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                              text=True, env=ENV)
    line = parent.stdout.readline()
    assert line.strip(), "the viewer did not start"
    pgid = int(line)
    assert _group_alive(pgid) and not _port_free("127.0.0.1", web)
    parent.send_signal(sig)
    parent.wait(timeout=60)
    deadline = time.monotonic() + 60
    while _group_alive(pgid) and time.monotonic() < deadline:
        time.sleep(0.05)
    assert not _group_alive(pgid), "the viewer outlived its parent"
    assert _port_free("127.0.0.1", web) and _port_free("127.0.0.1", grpc)


@pytest.mark.slow  # starts processes or trains
def test_sigterm_on_load_keeps_finished_scenes(tmp_path, egl_renderer_cls):
    """SIGTERM while `load ycbv-synth` renders its second scene: exit 143, one line, the first
    scene complete and kept, the interrupted one left unfinished (the same command resumes)."""
    from trackagent.data.synth import SynthConfig, synth_scene_status

    root = tmp_path / "d"
    cfg = SynthConfig(scenes=(48, 49), frames=12)  # 24 frames: rendered serially, scene by scene
    proc = subprocess.Popen(CLI + ["load", "ycbv-synth", "--out", str(root), "--scenes", "48,49", "--scene-frames", "12"],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=ENV)
    _wait_for(lambda: (root / "test").is_dir() and synth_scene_status(root, cfg).get(48) == "done", proc)
    proc.send_signal(signal.SIGTERM)
    output, _ = proc.communicate(timeout=DEADLINE_S)
    assert proc.returncode == 143, output
    assert "Traceback" not in output
    assert len([ln for ln in output.splitlines() if ln.startswith("interrupted:")]) == 1, output
    assert synth_scene_status(root, cfg) == {48: "done", 49: "missing"}


def test_interruptible_turns_a_signal_inside_a_compiled_call_back_into_ctrl_c():
    """CPython reports a KeyboardInterrupt raised while a C function returns as a SystemError
    caused by it (a chain of them through numba); ``runtime.interruptible`` raises the
    KeyboardInterrupt itself, and leaves
    any other SystemError alone."""
    from trackagent.runtime import interruptible

    def interrupted():  # as numba's dispatcher after a handler ran inside _numba_unpickle
        try:
            try:
                raise KeyboardInterrupt
            except KeyboardInterrupt as exc:
                raise SystemError("<function _numba_unpickle> returned a result with an exception set") from exc
        except SystemError as exc:
            raise SystemError("CPUDispatcher(<function icp_stages>) returned a result with an exception set") from exc

    def broken():
        raise SystemError("something else")

    with pytest.raises(KeyboardInterrupt):
        interruptible(interrupted)()
    with pytest.raises(SystemError, match="something else"):
        interruptible(broken)()
    assert interruptible(lambda x: x + 1)(1) == 2
