"""One run per output folder (issue 18): a lock file with the owner's pid in ``--out``; a second
``track`` / ``eval`` into a busy folder is refused with one line naming the owner, a stale lock
(its process gone) is taken over."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest

from trackagent.run.rundir import LOCK_FILE, OutputError, RunLock, check_lock
from conftest import invoke



def _error_lines(res):
    return [ln for ln in res.output.splitlines() if ln.startswith("error:")]


@pytest.fixture
def holder(tmp_path):
    """Another live process holding the lock of ``tmp_path/busy`` (until the test ends)."""
    out = tmp_path / "busy"
    proc = subprocess.Popen([sys.executable, "-c",
                             "import sys\nfrom trackagent.run.rundir import RunLock\n"
                             f"with RunLock({str(out)!r}):\n    print('locked', flush=True)\n    sys.stdin.read()\n"],
                            stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
    assert proc.stdout.readline().strip() == "locked"
    yield out, proc.pid
    proc.stdin.close()
    proc.wait(timeout=60)
    assert not (out / LOCK_FILE).exists()  # released on the way out


def _dead_pid() -> int:
    proc = subprocess.Popen([sys.executable, "-c", "pass"])
    proc.wait()
    return proc.pid


def test_lock_is_exclusive_and_released(tmp_path, holder):
    out, pid = holder
    owner = json.loads((out / LOCK_FILE).read_text())
    assert owner["pid"] == pid
    with pytest.raises(OutputError, match=f"in use by another run \\(pid {pid}\\)"):
        check_lock(out)
    with pytest.raises(OutputError, match=f"pid {pid}"):
        RunLock(out).acquire()
    assert json.loads((out / LOCK_FILE).read_text())["pid"] == pid  # the owner's lock untouched
    # a fresh folder: created for the run, gone again when it stayed empty
    fresh = tmp_path / "a" / "b"
    with RunLock(fresh):
        assert (fresh / LOCK_FILE).is_file()
    assert not fresh.exists()


@pytest.mark.slow  # starts processes or trains
def test_stale_lock_is_taken_over(tmp_path):
    out = tmp_path / "stale"
    out.mkdir()
    for text in (json.dumps({"pid": _dead_pid(), "start": "1"}), "", "not json"):
        (out / LOCK_FILE).write_text(text)
        check_lock(out)  # not busy
        with RunLock(out) as lock:
            assert json.loads(lock.path.read_text())["pid"] == os.getpid()
            (out / "records.csv").write_text("x")
        assert not (out / LOCK_FILE).exists() and (out / "records.csv").is_file()


def test_track_and_eval_into_a_busy_out_refused(box_sources, holder, tmp_path):
    out, pid = holder
    root = box_sources[0]
    res = invoke("track", "--tracker", "icp", "--source", root / "folder", "--intrinsics",
                 root / "folder" / "intrinsics.json", "--model", root / "box.ply", "--init-pose", root / "init.json",
                 "--out", out)
    assert res.exit_code == 1, res.output
    assert len(_error_lines(res)) == 1 and f"pid {pid}" in res.output and "Traceback" not in res.output
    assert sorted(p.name for p in out.iterdir()) == [LOCK_FILE]  # nothing written
    res = invoke("eval", "--dataset", tmp_path / "nodata", "--trackers", "icp", "--out", out)
    assert res.exit_code == 1, res.output
    assert len(_error_lines(res)) == 1 and f"pid {pid}" in res.output
    res = invoke("track", "48", "--tracker", "icp", "--out", out)
    assert res.exit_code == 1 and f"pid {pid}" in res.output, res.output


@pytest.mark.slow  # starts processes or trains
def test_track_over_a_stale_lock_runs_and_releases(box_sources, tmp_path):
    root = box_sources[0]
    out = tmp_path / "run"
    out.mkdir()
    (out / LOCK_FILE).write_text(json.dumps({"pid": _dead_pid()}))
    res = invoke("track", "--tracker", "icp", "--source", root / "folder", "--intrinsics",
                 root / "folder" / "intrinsics.json", "--model", root / "box.ply", "--init-pose", root / "init.json",
                 "--max-frames", 3, "--out", out)
    assert res.exit_code == 0, res.output
    assert json.loads((out / "config.json").read_text())["status"] == "complete"
    assert not (out / LOCK_FILE).exists()
