"""``trackagent demo own-object``: the example renders, writes both sources and tracks."""

from __future__ import annotations

import json

import numpy as np

from trackagent.own_object import (
    make_own_object_example,
    run_own_object_demo,
    score_poses,
)


def test_example_tracks_from_folder_and_bag(tmp_path, egl_renderer_cls):
    ex = make_own_object_example(tmp_path / "ex", frames=6, size=(320, 240))
    for p in (ex.mesh, ex.init_pose, ex.gt_poses, ex.intrinsics, ex.bag / "metadata.yaml"):
        assert p.is_file(), p
    assert len(list((ex.folder / "depth").glob("*.png"))) == 6
    np.testing.assert_allclose(json.loads(ex.init_pose.read_text()), np.load(ex.gt_poses)[0], atol=1e-8)
    res = run_own_object_demo(ex, tracker="icp")
    assert set(res) == {"folder", "bag"}
    for r in res.values():
        assert r["frames"] == 6 and r["add_median_mm"] < 10.0  # tracked, not lost
    assert res["folder"]["add_auc"] == res["bag"]["add_auc"]  # the same depth through both sources
    from trackagent.data.sources import open_source

    folder = list(open_source(ex.folder, intrinsics=ex.intrinsics))
    bag = list(open_source(ex.bag))
    assert all(np.array_equal(a.depth, b.depth) for a, b in zip(folder, bag))  # the writers round alike


def test_score_poses_counts_missing_as_failures():
    pts = np.random.default_rng(0).normal(size=(50, 3)) * 0.05
    gt = np.tile(np.eye(4), (2, 1, 1))
    s = score_poses(pts, [np.eye(4), np.full((4, 4), np.nan)], gt)
    assert s["add_auc"] == 50.0 and s["add_max_mm"] == float("inf")


def test_demo_prints_whole_commands_that_run(tmp_path, egl_renderer_cls):
    """The "same from the command line" lines are one line each (no console wrapping inside a
    command, even on a narrow terminal and with a space in the path), and pasted they run."""
    import shlex

    from typer.testing import CliRunner

    from trackagent.cli.main import app

    runner = CliRunner()
    out = tmp_path / "with space" / ("long" * 12)
    res = runner.invoke(app, ["demo", "own-object", "--out", str(out), "--n-frames", "2", "--width", "160",
                              "--height", "120", "--tracker", "icp"], env={"COLUMNS": "60"})
    assert res.exit_code == 0, res.output
    commands = [ln.strip() for ln in res.output.splitlines() if ln.strip().startswith("trackagent track")]
    assert len(commands) == 2, res.output
    folder, bag = (shlex.split(c) for c in commands)
    assert folder[-2:] == ["--tracker", "icp"] and str(out / "depth_folder") in folder
    assert bag[-4:] == ["--tracker", "icp", "--poses-out", str(out / "poses.csv")]
    res = runner.invoke(app, bag[1:])
    assert res.exit_code == 0, res.output
    from trackagent.data.bop import read_results_csv

    poses = read_results_csv(out / "poses.csv")  # one BOP row per frame, each a finite pose near the camera
    assert len(poses) == 2 and all(np.isfinite(r.cam_from_model).all() and 0.2 < r.cam_from_model[2, 3] < 3
                                   for r in poses)
    # a second demo into the same folder is refused, the first's files kept; --overwrite replaces
    # the example's files only
    before = (out / "results.json").read_text()
    (out / "notes.txt").write_text("mine")
    args = ["demo", "own-object", "--out", str(out), "--n-frames", "2", "--width", "160", "--height", "120",
            "--tracker", "icp"]
    res = runner.invoke(app, args)
    assert res.exit_code == 1 and "already holds an own-object example" in " ".join(res.output.split())
    assert (out / "results.json").read_text() == before
    res = runner.invoke(app, args + ["--overwrite"])
    assert res.exit_code == 0, res.output
    assert (out / "notes.txt").read_text() == "mine" and json.loads((out / "results.json").read_text())
