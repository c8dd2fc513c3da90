"""``trackagent track --source``: each source end to end, poses out, and the bad inputs."""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys

import numpy as np
import pytest
from conftest import K
from typer.testing import CliRunner

from trackagent.data.bop import read_results_csv
from trackagent.data.sources.folder import write_depth_folder
from trackagent.score.metrics import add_error
from trackagent.score.records import read_records
from trackagent.track.policies import DEFAULT_LIVE

runner = CliRunner()


def cli(*args):
    from trackagent.cli.main import app

    return runner.invoke(app, [str(a) for a in args])


@pytest.fixture
def box(box_sources):
    return box_sources


def _icp(*args):
    return cli("track", "--tracker", "icp", *args)


def test_folder_source_poses_out_and_records(box, tmp_path):
    root, model, poses, _ = box
    res = _icp("--source", root / "folder", "--intrinsics", root / "folder" / "intrinsics.json",
               "--model", root / "box.ply", "--init-pose", root / "init.json",
               "--poses-out", tmp_path / "poses.csv", "--out", tmp_path / "run")
    assert res.exit_code == 0, res.output
    rows = read_results_csv(tmp_path / "poses.csv")
    assert [(r.scene_id, r.im_id, r.obj_id) for r in rows] == [(0, i, 1) for i in range(len(poses))]
    assert max(add_error(model.points, r.cam_from_model, T) for r, T in zip(rows, poses)) < 0.004
    recs = read_records(tmp_path / "run")
    assert len(recs) == len(poses) and recs[0].reinit_reason == "init"
    conf = json.loads((tmp_path / "run" / "config.json").read_text())
    assert conf["status"] == "complete" and conf["reinit"] == DEFAULT_LIVE and "depth folder" in conf["source"]


def test_bag_source_jsonl_and_model_ids(box, tmp_path):
    root, model, poses, _ = box
    res = _icp("--source", root / "bag.bag", "--model", f"7={root / 'box.ply'}",
               "--init-pose", root / "init.json", "--jsonl", "--max-frames", 5, "--out", tmp_path / "run")
    assert res.exit_code == 0, res.output
    lines = [json.loads(ln) for ln in res.stdout.splitlines() if ln.startswith("{")]
    assert [d["im_id"] for d in lines] == list(range(5)) and {d["obj_id"] for d in lines} == {7}
    assert lines[2]["stamp"] == pytest.approx(2 / 30)
    assert add_error(model.points, np.array(lines[4]["cam_from_model"]), poses[4]) < 0.004


def test_realsense_recording_source(box, tmp_path):
    pytest.importorskip("pyrealsense2")
    from trackagent.data.sources.realsense import write_realsense_recording

    root, model, poses, depths = box
    rec = write_realsense_recording(tmp_path / "rec.db3", depths, K)
    res = _icp("--source", f"realsense:{rec}", "--model", root / "box.ply", "--init-pose", root / "init.json",
               "--poses-out", tmp_path / "poses.csv", "--out", tmp_path / "run")
    assert res.exit_code == 0, res.output
    rows = read_results_csv(tmp_path / "poses.csv")
    assert len(rows) == len(poses)
    assert max(add_error(model.points, r.cam_from_model, T) for r, T in zip(rows, poses)) < 0.004


def test_dropout_frame_is_an_event(box, tmp_path):
    root, model, poses, depths = box
    ds = [d.copy() for d in depths]
    ds[4][:] = 0.0
    write_depth_folder(tmp_path / "f", ds, K)
    res = _icp("--source", tmp_path / "f", "--intrinsics", tmp_path / "f" / "intrinsics.json",
               "--model", root / "box.ply", "--init-pose", root / "init.json", "--out", tmp_path / "run")
    assert res.exit_code == 0, res.output
    assert [r.event for r in read_records(tmp_path / "run")][3:6] == ["", "no_depth", ""]


@pytest.mark.parametrize("case,match", [
    ("no_intrinsics", "carries no intrinsics; pass --intrinsics"),
    ("topic", "no sensor_msgs/Image topic '/nope'"),
    ("no_init", "give the first frame's pose with --init-pose"),
    ("no_model", "--source needs the object's mesh"),
    ("not_rigid", "not a rigid transform"),
    ("missing_source", "source not found"),
    ("both", "give a sequence or --source, not both"),
])
def test_bad_inputs_one_line_nothing_written(box, tmp_path, case, match):
    root, _, _, _ = box
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps(np.diag([1.0, 2.0, 1.0, 1.0]).tolist()))
    base = ["--model", root / "box.ply", "--init-pose", root / "init.json"]
    bare = write_depth_folder(tmp_path / "bare", [np.full((4, 4), 0.7)], K)  # a folder without intrinsics.json
    (bare / "intrinsics.json").unlink()
    args = {"no_intrinsics": ["--source", bare, *base],
            "topic": ["--source", root / "bag.bag", "--depth-topic", "/nope", *base],
            "no_init": ["--source", root / "bag.bag", "--model", root / "box.ply"],
            "no_model": ["--source", root / "bag.bag", "--init-pose", root / "init.json"],
            "not_rigid": ["--source", root / "bag.bag", "--model", root / "box.ply", "--init-pose", bad],
            "missing_source": ["--source", tmp_path / "nothing", *base],
            "both": ["48", "--source", root / "bag.bag", *base]}[case]
    res = _icp(*args, "--poses-out", tmp_path / "p.csv", "--out", tmp_path / "run")
    assert res.exit_code != 0
    text = re.sub(r"[\s│╭╮╰╯─]+", " ", res.output)  # typer boxes usage errors
    assert match in text and "Traceback" not in res.output
    assert not (tmp_path / "p.csv").exists() and not (tmp_path / "run").exists()


@pytest.mark.slow  # starts processes or trains
def test_sigint_keeps_partial_results(box, tmp_path):
    """A real SIGINT on a (long) source: exit 130, one line, the poses so far on disk. The
    interrupt hook (TRACKAGENT_INTERRUPT_AT=frame:5:wait, cli/common.py) holds the run after
    frame 5 and says so on stderr; the signal is sent on that line, so it lands there."""
    root, _, poses, depths = box
    many = [d for _ in range(40) for d in depths]  # 480 frames
    write_depth_folder(tmp_path / "long", many, K)
    env = {**os.environ, "OMP_NUM_THREADS": "1", "TRACKAGENT_INTERRUPT_AT": "frame:5:wait"}
    proc = subprocess.Popen([sys.executable, "-m", "trackagent.cli.main", "track", "--tracker", "icp",
                             "--source", str(tmp_path / "long"), "--intrinsics", str(tmp_path / "long" / "intrinsics.json"),
                             "--model", str(root / "box.ply"), "--init-pose", str(root / "init.json"),
                             "--poses-out", str(tmp_path / "p.csv"), "--out", str(tmp_path / "run")],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
    seen = []
    for line in proc.stderr:  # blocks until the hook's line (or the end of a failed run)
        seen.append(line)
        if "waiting for a signal after frame 5" in line:
            break
    assert proc.poll() is None, "".join(seen)
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, err
    assert "interrupted at frame 5;" in err and "Traceback" not in err
    assert sorted({r.index for r in read_records(tmp_path / "run")}) == [0, 1, 2, 3, 4]
    assert len(read_results_csv(tmp_path / "p.csv")) == 5
    conf = json.loads((tmp_path / "run" / "config.json").read_text())
    assert conf["status"] == "interrupted" and conf["frames_tracked"] == 5


@pytest.mark.slow  # starts processes or trains
def test_jsonl_reader_closing_the_pipe_stops_the_run_early(box, tmp_path):
    """`--jsonl | head -1`: the reader takes one line and closes the pipe. The run stops at the
    next write with exit 141 (128 + SIGPIPE) and one line; config.json says interrupted, reason
    "stdout closed" (not complete); the frames tracked so far are kept."""
    root, _, _, depths = box
    write_depth_folder(tmp_path / "long", [d for _ in range(40) for d in depths], K)  # 480 frames
    proc = subprocess.Popen([sys.executable, "-m", "trackagent.cli.main", "track", "--tracker", "icp",
                             "--source", str(tmp_path / "long"), "--intrinsics", str(tmp_path / "long" / "intrinsics.json"),
                             "--model", str(root / "box.ply"), "--init-pose", str(root / "init.json"), "--jsonl",
                             "--poses-out", str(tmp_path / "p.csv"), "--out", str(tmp_path / "run")],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env={**os.environ, "OMP_NUM_THREADS": "1"})
    first = proc.stdout.readline()  # what `head -1` does: one line, then close
    proc.stdout.close()
    err = proc.stderr.read()
    proc.wait(timeout=120)
    assert json.loads(first)["im_id"] == 0, err
    assert proc.returncode == 141, err
    assert "Traceback" not in err and "Exception ignored" not in err, err
    conf = json.loads((tmp_path / "run" / "config.json").read_text())
    assert conf["status"] == "interrupted" and conf["reason"] == "stdout closed", conf
    n = conf["frames_tracked"]
    assert 1 <= n < 480 and f"stopped after frame {n}: stdout closed by its reader" in err
    assert sorted({r.index for r in read_records(tmp_path / "run")}) == list(range(n))
    assert len(read_results_csv(tmp_path / "p.csv")) == n
