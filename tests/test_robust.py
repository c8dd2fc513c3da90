"""Solid under real use (issue 10): inputs checked before work (one line, exit 1; usage errors
exit 2), run directories with a status, Ctrl-C (SIGINT, exit 130), --overwrite / --resume,
runs reproduced from their config.json, the viewer's bind address and ports, help text."""

import json
import os
import socket
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import trimesh
from trackagent.cli.main import app
from conftest import invoke, one_error_line



def _mesh(path: Path, extent_units: float) -> Path:
    trimesh.creation.box(extents=(extent_units,) * 3).export(path)
    return path


def _summary_without_timing(path: Path) -> dict:
    s = json.loads(Path(path).read_text())
    for t in s["trackers"].values():
        t.pop("ms_per_frame")
        t.pop("first_frame_ms", None)
    return s


# ----------------------------------------------------------------------------- bad inputs

def test_bad_inputs_one_line_before_work(tiny, tmp_path):
    """Every bad input of issue 10: one line, exit 1, nothing tracked or written."""
    a_file = tmp_path / "a_file.txt"
    a_file.write_text("x")
    d = ("--dataset", tiny)
    one_error_line(invoke("track", "48", *d, "--tracker", "icp", "--out", a_file), "--out", "is a file")
    one_error_line(invoke("track", "48", *d, "--save", tmp_path), "--save", "is a directory")
    one_error_line(invoke("track", "48", *d, "--save", tmp_path / "x.txt"), ".rrd")
    one_error_line(invoke("track", "48", *d, "--out", a_file / "sub"), "is a file")
    one_error_line(invoke("bench", "--json", tmp_path), "--json", "is a directory")
    assert not Path(str(tmp_path) + ".tmp").exists()
    one_error_line(invoke("bench", "--json", tmp_path / "b.json", "--plot", tmp_path), "--plot")
    one_error_line(invoke("track", "48", *d, "--objects", "1", "--model", _mesh(tmp_path / "big.ply", 100_000)), "big.ply", "100 m across", "--force")  # a 100 m object
    one_error_line(invoke("track", "48", *d, "--objects", "1", "--model", _mesh(tmp_path / "cm.ply", 150),
                    "--model-units", "m"), "cm.ply", "try --model-units mm")  # mm read as metres
    one_error_line(invoke("track", "48", *d, "--objects", "1", "--model", _mesh(tmp_path / "small.ply", 0.1)), "small.ply", "try --model-units m")  # metres read as mm
    one_error_line(invoke("eval", *d, "--scenes", "48", "--trackers", "icp,reg", "--checkpoint",
                    f"reg={tmp_path / 'missing.pt'}", "--out", tmp_path / "e"), "missing.pt")
    assert not (tmp_path / "e").exists()  # the second tracker's checkpoint is checked before the first runs
    one_error_line(invoke("eval", *d, "--scenes", "48", "--sweep", "vis_min=0.2:0.8:2", "--workers", "4096",
                    "--out", tmp_path / "s"), "--workers 4096", "cores")
    one_error_line(invoke("eval", "--from", tmp_path / "nope.json", "--out", tmp_path / "f"), "nope.json")
    one_error_line(invoke("track", "48", *d, "--overwrite", "--resume", "--out", tmp_path / "o"), "exclude")
    one_error_line(invoke("track", "48", *d, "--resume", "--out", tmp_path / "o"), "no run to resume")
    one_error_line(invoke("track", "48", *d, "--max-frames", "0"), code=2)  # typer usage error
    one_error_line(invoke("eval", *d, "--threads", "0"), code=2)


def test_viewer_port_busy_and_bind(tiny, tmp_path):
    from trackagent.viewers.serve import free_port

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        busy = s.getsockname()[1]
        env = {"DISPLAY": "", "WAYLAND_DISPLAY": "", "TRACKAGENT_WEB_PORT": busy,
               "TRACKAGENT_GRPC_PORT": free_port("127.0.0.1", 20000)}
        res = invoke("track", "48", "--dataset", tiny, "--viz", "--out", tmp_path / "r", **env)
        one_error_line(res, f"port {busy}", "TRACKAGENT_WEB_PORT=")
    res = invoke("track", "48", "--dataset", tiny, "--viz", "--bind", "192.0.2.1", "--out", tmp_path / "r",
                 DISPLAY="", WAYLAND_DISPLAY="")
    one_error_line(res, "--bind 192.0.2.1")
    assert "warning:" in res.output and not (tmp_path / "r").exists()


def test_existing_out_refused_then_overwrite_clears_stale_files(tiny, tmp_path):
    out = tmp_path / "e"
    base = ("eval", "--dataset", tiny, "--scenes", "48", "--frames", "all", "--max-frames", "2")
    res = invoke(*base, "--trackers", "icp,trackagent", "--out", out)
    assert res.exit_code == 0, res.output
    assert json.loads((out / "config.json").read_text())["status"] == "complete"
    one_error_line(invoke(*base, "--trackers", "icp", "--out", out), "already holds a run", "--overwrite")
    (out / "notes.txt").write_text("mine")
    res = invoke(*base, "--trackers", "icp", "--out", out, "--overwrite")
    assert res.exit_code == 0, res.output
    assert not (out / "records_trackagent.csv").exists() and not list((out / "jobs").glob("*trackagent*"))
    assert (out / "notes.txt").read_text() == "mine"  # not a run's file: left alone
    assert list(json.loads((out / "summary.json").read_text())["trackers"]) == ["icp"]


# ----------------------------------------------------------------------------- interruption

def _cli(*args) -> list[str]:
    return [sys.executable, "-c", "from trackagent.cli.main import run; run()", *map(str, args)]


@pytest.mark.slow  # starts processes or trains
def test_ctrl_c_stops_with_one_line_and_exit_130(tiny, tmp_path):
    """Ctrl-C after the first of four eval jobs (TRACKAGENT_INTERRUPT_AT, cli/common.py, raises
    the same KeyboardInterrupt a Ctrl-C does, at a known point): exit 130, one line, the
    finished job kept; --resume finishes the run."""
    out = tmp_path / "e"
    proc = subprocess.run(_cli("eval", "--dataset", tiny, "--scenes", "48,49", "--trackers", "icp,trackagent",
                               "--frames", "all", "--max-frames", "3", "--out", out),
                          stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, timeout=600,
                          env={**os.environ, "OMP_NUM_THREADS": "1", "COLUMNS": "200",
                               "TRACKAGENT_INTERRUPT_AT": "job:1"})
    output = proc.stdout
    assert proc.returncode == 130, output
    assert "Traceback" not in output
    line = [ln for ln in output.splitlines() if ln.startswith("interrupted at")]
    assert len(line) == 1 and f"partial results in {out}" in " ".join(output.split()), output
    assert line[0].startswith("interrupted at job 2 of 4"), line
    assert len(list((out / "jobs").glob("*.json"))) == 1  # the finished job, and only it
    conf = json.loads((out / "config.json").read_text())
    assert conf["status"] == "interrupted" and conf["interrupted_at"].startswith("job 2 of 4")
    assert not (out / "summary.json").exists() and not list(out.glob("records_*.csv"))
    # resuming finishes the run
    res = invoke("eval", "--dataset", tiny, "--scenes", "48,49", "--trackers", "icp,trackagent", "--frames", "all",
                 "--max-frames", "3", "--out", out, "--resume")
    assert res.exit_code == 0, res.output
    assert json.loads((out / "config.json").read_text())["status"] == "complete"


def test_ctrl_c_in_track_stops_after_the_frame_it_names(tiny, tmp_path, monkeypatch):
    out = tmp_path / "t"
    args = ("track", "48", "--dataset", tiny, "--tracker", "icp", "--frames", "all", "--out", out)
    monkeypatch.setenv("TRACKAGENT_INTERRUPT_AT", "frame:3")
    res = invoke(*args)
    assert res.exit_code == 130, res.output
    assert "interrupted at frame 3/8 of scene 48" in res.output and "Traceback" not in res.output
    from trackagent.score.records import read_records

    assert sorted({r.index for r in read_records(out)}) == [0, 1, 2]
    assert json.loads((out / "config.json").read_text())["status"] == "interrupted"
    monkeypatch.delenv("TRACKAGENT_INTERRUPT_AT")
    res = invoke(*args, "--resume")
    assert res.exit_code == 0, res.output
    assert "8/8" in res.output and "5/8" not in res.output  # the bar counts the frames done before too
    rows = read_records(out)
    assert sorted({r.index for r in rows}) == list(range(8))
    assert len(rows) == len({(r.index, r.obj_id) for r in rows})  # every frame and object once


def test_interrupt_hook_fires_once_at_its_point(monkeypatch):
    import typer

    from trackagent.cli.common import interrupt_hook

    monkeypatch.setenv("TRACKAGENT_INTERRUPT_AT", "job:2")
    check = interrupt_hook("job")
    check(1)
    with pytest.raises(KeyboardInterrupt):
        check(2)
    check(3)  # once only
    interrupt_hook("frame")(5)  # another kind: nothing
    for bad in ("job", "job:x", "jobs:2", "job:2:later"):
        monkeypatch.setenv("TRACKAGENT_INTERRUPT_AT", bad)
        with pytest.raises(typer.BadParameter, match="TRACKAGENT_INTERRUPT_AT"):
            interrupt_hook("job")
    monkeypatch.delenv("TRACKAGENT_INTERRUPT_AT")
    interrupt_hook("job")(10**6)


def test_resumed_eval_equals_uninterrupted(tiny, tmp_path):
    """Ctrl-C (simulated after the second of four tracker x scene jobs), then --resume: the
    same summary as one uninterrupted run."""
    from trackagent.eval.evaluate import EvalConfig, evaluate
    from trackagent.run.rundir import RunInterrupted, read_config
    from trackagent.run.sequence import RunConfig

    cfg = EvalConfig(dataset=str(tiny), scenes=(48, 49), trackers=("icp", "trackagent"),
                     run=RunConfig(frames="all", max_frames=3))
    full = evaluate(cfg, tmp_path / "full")

    def stop(label, done, total):
        if done == 2:
            raise KeyboardInterrupt

    with pytest.raises(RunInterrupted) as exc:
        evaluate(cfg, tmp_path / "cut", stop)
    assert "job 3 of 4" in str(exc.value)
    prev = read_config(tmp_path / "cut")
    assert prev["status"] == "interrupted"
    resumed = evaluate(cfg, tmp_path / "cut", resume=prev)
    for s in (full, resumed):
        for t in s["trackers"].values():
            t.pop("ms_per_frame")
            t.pop("first_frame_ms", None)
    assert resumed == full
    from trackagent.score.records import read_records

    for name in cfg.trackers:  # every row, pose for pose (timings aside)
        a, b = (read_records(tmp_path / d / f"records_{name}.csv") for d in ("full", "cut"))
        assert [(r.scene_id, r.index, r.obj_id, r.add_mm) for r in a] == [(r.scene_id, r.index, r.obj_id, r.add_mm) for r in b]
        assert all(np.array_equal(x.pose, y.pose) for x, y in zip(a, b))


def test_track_resume_keeps_every_frame_once(tiny, tmp_path):
    from trackagent.data.catalog import open_dataset
    from trackagent.run.rundir import RunInterrupted, read_config
    from trackagent.run.sequence import RunConfig, plan_sequence, track_to_dir
    from trackagent.score.records import read_records

    class StopAt:
        def start_sequence(self, info, models):
            pass

        def log_frame(self, frame, record):
            if record.index == 4:
                raise KeyboardInterrupt

        def end_sequence(self):
            pass

    cfg = RunConfig(tracker="icp", frames="all")
    plan = plan_sequence(open_dataset(str(tiny)), 48, cfg)
    with pytest.raises(RunInterrupted):
        track_to_dir(plan, tmp_path / "t", StopAt())
    assert read_config(tmp_path / "t")["status"] == "interrupted"
    kept = read_records(tmp_path / "t")
    assert sorted({r.index for r in kept}) == [0, 1, 2, 3, 4]  # flushed as tracked
    plan = plan_sequence(open_dataset(str(tiny)), 48, cfg)
    calls = []
    summary = track_to_dir(plan, tmp_path / "t", resume=True, progress=lambda d, t: calls.append((d, t)))
    assert calls == [(5, 8), (6, 8), (7, 8), (8, 8)]  # a progress bar starts at the frames already done
    rows = read_records(tmp_path / "t")
    assert sorted(r.index for r in rows if r.obj_id == rows[0].obj_id) == list(range(8))
    assert [r.im_id for r in rows if r.obj_id == rows[0].obj_id] == plan.frame_ids
    assert read_config(tmp_path / "t")["status"] == "complete"
    assert summary["trackers"]["icp"]["all"]["samples"] == len(rows)


# ----------------------------------------------------------------------------- reproducibility

def test_eval_config_records_and_reproduces(tiny, tmp_path):
    a, b = tmp_path / "a", tmp_path / "b"
    res = invoke("eval", "--dataset", tiny, "--scenes", "48", "--trackers", "icp,trackagent", "--frames", "all",
                 "--max-frames", "3", "--out", a)
    assert res.exit_code == 0, res.output
    conf = json.loads((a / "config.json").read_text())
    agent = conf["resolved"]["trackagent"]
    assert agent["points_per_segment"] == agent["updater"]["source_points"]  # what the agent really used
    assert agent["updater"]["iterations"] == 10 and len(agent["updater"]["checkpoint_sha256"]) == 64
    assert Path(agent["updater"]["checkpoint"]).is_file()
    assert conf["resolved"]["icp"]["points_per_segment"] == 1024
    prov = conf["provenance"]
    assert prov["version"] and prov["git_revision"] and prov["command"]  # sys.argv (pytest here)
    res = invoke("eval", "--from", a / "config.json", "--out", b)
    assert res.exit_code == 0, res.output
    assert _summary_without_timing(b / "summary.json") == _summary_without_timing(a / "summary.json")


def test_version():
    res = invoke("--version")
    assert res.exit_code == 0 and res.output.startswith("trackagent ") and "git" in res.output


# ----------------------------------------------------------------------------- help

def _commands(group, prefix=()):
    import typer.main

    cmd = typer.main.get_command(group) if not hasattr(group, "commands") else group
    for name, sub in cmd.commands.items():
        if hasattr(sub, "commands"):
            yield from _commands(sub, prefix + (name,))
        else:
            yield prefix + (name,), sub


def test_help_every_option_documented_no_markup_accidents():
    commands = list(_commands(app))
    assert {c[0] for c, _ in commands} >= {"track", "eval", "inspect", "train", "bench", "load"}
    for path, cmd in commands:
        for p in cmd.params:
            if getattr(p, "hidden", False) or p.name == "help":
                continue
            if p.param_type_name == "option":
                assert p.help, f"{' '.join(path)} {p.opts} has no help"
                if not p.is_flag:
                    assert p.metavar and not p.metavar.startswith("<"), f"{' '.join(path)} {p.opts}: metavar"
        res = invoke(*path, "--help")
        assert res.exit_code == 0 and "<bool>" not in res.output, res.output
    res = invoke("eval", "--help", COLUMNS=200)
    assert "vis_min=A:B:N" in res.output


# ----------------------------------------------------------------------------- inspect on eval folders

def test_inspect_eval_folder_tracker_plot_open(tiny, tmp_path):
    out = tmp_path / "e"
    res = invoke("eval", "--dataset", tiny, "--scenes", "48", "--trackers", "icp,trackagent", "--frames", "all",
                 "--max-frames", "4", "--out", out)
    assert res.exit_code == 0, res.output
    one_error_line(invoke("inspect", out), "several trackers", "--tracker")
    # an unknown --tracker is a usage error naming the trackers there, also on a records file
    for target, needle in ((out, f"{out} has no records of tracker 'late': it has icp, trackagent"),
                           (out / "records_icp.csv", f"{out / 'records_icp.csv'} holds the records of icp, not "
                                                     f"'late'; {out} has records of icp, trackagent")):
        res = invoke("inspect", target, "--tracker", "late")
        assert res.exit_code == 2 and needle in " ".join(res.output.replace("│", " ").split()), res.output
    res = invoke("inspect", out, "--tracker", "icp", "--threshold-mm", "0.001", "--plots")
    assert res.exit_code == 0, res.output
    assert len(list((out / "plots" / "icp").glob("*.png"))) == 5
    res = invoke("inspect", out / "records_trackagent.csv", "--tracker", "trackagent", "--plots")  # the file itself
    assert res.exit_code == 0, res.output
    assert len(list((out / "plots" / "trackagent").glob("*.png"))) == 5
    rrd = tmp_path / "case.rrd"
    res = invoke("inspect", out, "--tracker", "icp", "--threshold-mm", "0.001", "--open", "0", "--margin", "1",
                 "--save", rrd)
    assert res.exit_code == 0, res.output
    assert rrd.stat().st_size > 0
    # a replay that cannot run writes nothing
    conf = json.loads((out / "config.json").read_text())
    conf["dataset"] = str(tmp_path / "gone")
    (out / "config.json").write_text(json.dumps(conf))
    bad = tmp_path / "bad.rrd"
    one_error_line(invoke("inspect", out, "--tracker", "icp", "--threshold-mm", "0.001", "--open", "0", "--save", bad), "dataset not found")
    assert not bad.exists()


@pytest.mark.slow  # starts processes or trains
def test_soak_benchmark_interrupt_and_resume_lose_nothing(tiny, tmp_path):
    """benchmarks/soak.py on 8 frames: a real SIGINT at frame 4, resumed; every frame once."""
    script = Path(__file__).resolve().parents[1] / "benchmarks" / "soak.py"
    report = tmp_path / "soak.json"
    res = subprocess.run([sys.executable, str(script), "--dataset", str(tiny), "--scene", "48", "--trackers", "icp",
                          "--every", "2", "--interrupt-at", "4", "--out", str(tmp_path / "soak"), "--json", str(report)],
                         capture_output=True, text=True, env={**os.environ, "OMP_NUM_THREADS": "1"}, timeout=600)
    assert res.returncode == 0, res.stderr
    r = json.loads(report.read_text())["trackers"]["icp"]
    assert r["interrupted"]["status"] == "interrupted" and r["interrupted"]["frames_on_disk"] == 5
    assert r["every_frame_once"] and r["status"] == "complete" and r["frames"] == 8
    assert [s["frame"] for s in r["rss"]] == [0, 2, 4, 6] and all(s["rss_mb"] > 0 for s in r["rss"])


class _FullDisk:
    """A records file that takes ``frames`` whole writes, then half of the next and ENOSPC."""

    def __init__(self, f, frames):
        self.f, self.left = f, frames

    def write(self, text):
        import errno

        if self.left == 0:
            self.f.write(text[: len(text) // 2])
            self.f.flush()
            raise OSError(errno.ENOSPC, "No space left on device", str(self.f.name))
        self.left -= 1
        return self.f.write(text)

    def __getattr__(self, name):
        return getattr(self.f, name)


def test_a_full_disk_ends_in_one_line_failed_and_resume_continues(tiny, tmp_path, monkeypatch):
    from trackagent.run.rundir import RecordsStream, read_config
    from trackagent.score.records import read_records

    start = RecordsStream.start_sequence

    def start_then_fill(self, info, models):
        start(self, info, models)
        self._f = _FullDisk(self._f, 3)

    monkeypatch.setattr(RecordsStream, "start_sequence", start_then_fill)
    args = ("track", "seq48", "--dataset", tiny, "--tracker", "icp", "--frames", "all", "--objects", "1",
            "--out", tmp_path / "t")
    res = invoke(*args)
    one_error_line(res, "No space left on device", "--resume")
    assert read_config(tmp_path / "t")["status"] == "failed"
    text = (tmp_path / "t" / "records.csv").read_text()
    assert text.endswith("\n")  # the half-written frame was cut away
    assert sorted(r.index for r in read_records(tmp_path / "t")) == [0, 1, 2]
    monkeypatch.setattr(RecordsStream, "start_sequence", start)
    res = invoke(*args, "--resume")
    assert res.exit_code == 0, res.output
    assert sorted(r.index for r in read_records(tmp_path / "t")) == list(range(8))
    assert read_config(tmp_path / "t")["status"] == "complete"


def test_a_records_line_cut_short_is_dropped_on_reading(tiny, tmp_path):
    from trackagent.score.records import read_records

    res = invoke("track", "seq48", "--dataset", tiny, "--tracker", "icp", "--frames", "all", "--max-frames", "3",
                 "--objects", "1", "--out", tmp_path / "t")
    assert res.exit_code == 0, res.output
    path = tmp_path / "t" / "records.csv"
    path.write_text(path.read_text()[:-40])  # a kill in the middle of the last line
    assert sorted(r.index for r in read_records(path)) == [0, 1]
