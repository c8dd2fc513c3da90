"""``trackagent.run.source``: ``track`` as library calls. A depth source into a run directory
(complete, interrupted by Ctrl-C or a closed reader, failed), a dataset sequence around
``track_to_dir``, and the outputs checked before anything is loaded."""

from __future__ import annotations

import contextlib
import json

import pytest

from trackagent.api import Tracker
from trackagent.data.bop import read_results_csv
from trackagent.run.config import RunConfig
from trackagent.run.rundir import LOCK_FILE, OutputError, RunInterrupted
from trackagent.run.source import (
    STDOUT_CLOSED,
    SourceConfig,
    check_outputs,
    source_name,
    track_sequence_run,
    track_source_to_dir,
)
from trackagent.score.records import read_records


class Viewer:
    """A stand-in for the viewer's tracer: what it was shown, and whether it was closed."""

    def __init__(self, out):
        self.locked = (out / LOCK_FILE).is_file()  # made holding the run lock
        self.frames = 0
        self.closed = False

    def start_sequence(self, info, models):
        pass

    def log_frame(self, frame, record):
        self.frames += 1

    def end_sequence(self):
        pass

    def close(self):
        self.closed = True


def _progress(calls, stop_at=None, exc=KeyboardInterrupt):
    """A ``progress`` that records its total and every frame; raises ``exc`` after ``stop_at``."""

    @contextlib.contextmanager
    def progress(total):
        calls.append(("total", total))

        def on_frame(done, poses):
            calls.append((done, sorted(poses)))
            if done == stop_at:
                raise exc

        yield on_frame

    return progress


def _config(box, **kw):
    root = box[0]
    return SourceConfig(str(root / "folder"), {3: root / "box.ply"}, tracker="icp", init_pose=root / "init.json", **kw)


def _conf(out):
    return json.loads((out / "config.json").read_text())


def test_source_name():
    assert source_name("data/run.bag") == "run" and source_name("frames/") == "frames"
    assert source_name("realsense:123") == "realsense_123" and source_name("/") == "source"


def test_folder_source_complete(box_sources, tmp_path):
    out = tmp_path / "run"
    calls, viewers = [], []
    n = len(box_sources[2])
    run = track_source_to_dir(_config(box_sources), out, make_tracker=Tracker, poses_out=tmp_path / "p.csv",
                              progress=_progress(calls), make_tracer=lambda: viewers.append(Viewer(out)) or viewers[0])
    assert (run.status, run.reason, run.frames, run.out) == ("complete", None, n, out)
    assert calls == [("total", n)] + [(k, [3]) for k in range(1, n + 1)]
    assert run.tracer is viewers[0] and viewers[0].locked and viewers[0].frames == n and not viewers[0].closed
    assert run.first_frame_s > 0 and run.ms_per_frame > 0
    assert sorted({r.index for r in run.rows}) == list(range(n)) == sorted(r.index for r in read_records(out))
    conf = _conf(out)
    assert conf["status"] == "complete" and conf["frames_tracked"] == n and conf["source_arg"] == str(box_sources[0] / "folder")
    assert conf["objects"] == {"3": str((box_sources[0] / "box.ply").resolve())}
    assert [(r.im_id, r.obj_id) for r in read_results_csv(tmp_path / "p.csv")] == [(i, 3) for i in range(n)]
    assert len(read_results_csv(out / "results.csv")) == n and not (out / LOCK_FILE).exists()


@pytest.mark.parametrize("exc,reason", [(KeyboardInterrupt, None), (BrokenPipeError, STDOUT_CLOSED)])
def test_interrupted_run_returns_its_frames(box_sources, tmp_path, exc, reason):
    out = tmp_path / "run"
    run = track_source_to_dir(_config(box_sources, max_frames=8), out, make_tracker=Tracker,
                              poses_out=tmp_path / "p.csv", progress=_progress(calls := [], stop_at=3, exc=exc))
    assert (run.status, run.reason, run.frames) == ("interrupted", reason, 3) and calls[0] == ("total", 8)
    conf = _conf(out)
    assert conf["status"] == "interrupted" and conf["frames_tracked"] == 3 and conf.get("reason") == reason
    assert conf["interrupted_at"].startswith("frame 3 of ")
    assert len(read_results_csv(out / "results.csv")) == 3 == len(read_results_csv(tmp_path / "p.csv"))


def test_failed_run_keeps_the_frames_before_the_failure(box_sources, tmp_path):
    out = tmp_path / "run"

    class Failing(Tracker):
        def step(self, frame):
            if frame.im_id == 2:
                raise RuntimeError("a damaged image")
            return super().step(frame)

    with pytest.raises(RuntimeError, match="a damaged image"):
        track_source_to_dir(_config(box_sources), out, make_tracker=Failing)
    conf = _conf(out)
    assert conf["status"] == "failed" and conf["error"] == "a damaged image"
    assert sorted({r.im_id for r in read_results_csv(out / "results.csv")}) == [0, 1]
    assert not (out / LOCK_FILE).exists()


def test_outputs_are_checked_before_anything_is_loaded(box_sources, tmp_path):
    (tmp_path / "p.csv").write_text("")
    made = []
    with pytest.raises(OutputError, match="exists; pass --overwrite"):
        track_source_to_dir(_config(box_sources), tmp_path / "run", poses_out=tmp_path / "p.csv",
                            make_tracker=lambda *a, **k: made.append(a))
    assert not made and not (tmp_path / "run").exists()
    with pytest.raises(OutputError, match="the run's own results.csv"):
        check_outputs(tmp_path / "run", False, poses_out=tmp_path / "run" / "results.csv")
    with pytest.raises(OutputError, match="must end in .rrd"):
        check_outputs(tmp_path / "run", False, save=tmp_path / "rec.txt")


def test_sequence_run_and_its_poses_out(tiny, tmp_path):
    out, order = tmp_path / "run", []
    cfg = RunConfig(tracker="icp", frames="all", max_frames=3, objects=(1,))

    @contextlib.contextmanager
    def progress(total):
        order.append(("total", total))
        yield lambda done, total: order.append(done)

    run = track_sequence_run(str(tiny), 48, cfg, out, poses_out=tmp_path / "p.csv",
                             prepare=lambda: order.append("prepare"), progress=progress,
                             make_tracer=lambda: Viewer(out))
    assert order == ["prepare", ("total", 3), 0, 1, 2, 3]
    assert run.tracer.locked and run.tracer.frames == 3 and run.summary["trackers"]["icp"]["objects"]
    assert sorted({r.index for r in run.rows}) == [0, 1, 2] and _conf(out)["status"] == "complete"
    assert (tmp_path / "p.csv").read_text() == (out / "results.csv").read_text()


def test_sequence_run_interrupted_closes_the_tracer(tiny, tmp_path):
    out = tmp_path / "run"
    viewer = []

    @contextlib.contextmanager
    def progress(total):
        def update(done, total):
            if done == 2:
                raise KeyboardInterrupt

        yield update

    with pytest.raises(RunInterrupted, match="interrupted at frame 2/4"):
        track_sequence_run(str(tiny), 48, RunConfig(tracker="icp", frames="all", max_frames=4, objects=(1,)), out,
                           progress=progress, make_tracer=lambda: viewer.append(Viewer(out)) or viewer[0])
    assert viewer[0].closed and _conf(out)["status"] == "interrupted"
    assert sorted({r.index for r in read_records(out)}) == [0, 1]
