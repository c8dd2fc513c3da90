"""The Python API (``trackagent.Tracker``) and the README's example of it."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest

import trackagent
from trackagent.score.metrics import add_error

README = Path(__file__).resolve().parents[1] / "README.md"


@pytest.fixture
def box_files(box_sources):
    root, model, poses, _ = box_sources
    return root, model, poses


def test_tracker_follows_the_box_from_a_bag(box_files):
    root, model, poses = box_files
    tracker = trackagent.Tracker.from_checkpoint([root / "box.ply"], tracker="icp", init_pose=root / "init.json")
    with tracker:
        out = [tracker.step(f) for f in trackagent.sources.open(root / "bag")]
    assert len(out) == len(poses) and all(set(p) == {1} for p in out)
    assert out[0][1].reinit and out[0][1].reinit_reason == "init" and not out[1][1].reinit
    errs = [add_error(model.points, p[1].cam_from_model, T) for p, T in zip(out, poses)]
    assert max(errs) < 0.004
    assert out[3][1].stamp == pytest.approx(0.1)
    assert len(tracker.records) == len(poses)


def test_set_pose_and_lost_hold(box_files, moving_box):
    root, model, poses = box_files
    far = poses[0].copy()
    far[:3, 3] += [0.3, 0.0, 0.0]  # out of the image: nothing is rendered (as an initial pose it is refused)
    tracker = trackagent.Tracker.from_checkpoint([root / "box.ply"], tracker="icp", init_pose={1: poses[0]},
                                                 reinit="visibility:10,0.5")
    frames = list(trackagent.sources.open(root / "folder", intrinsics=root / "folder" / "intrinsics.json"))
    a = tracker.step(frames[0])[1]
    tracker.set_pose(1, far)  # an external estimator's wrong pose
    b = tracker.step(frames[1])[1]
    c = tracker.step(frames[2])[1]
    assert a.reinit and a.reinit_reason == "init" and b.reinit and b.reinit_reason == "external"
    assert c.event == "lost" and c.reinit_reason.startswith("visibility") and not c.reinit
    tracker.set_pose(1, poses[3])
    d = tracker.step(frames[3])[1]
    assert d.reinit and d.reinit_reason == "external" and d.event == ""
    assert add_error(model.points, d.cam_from_model, poses[3]) < 0.004
    with pytest.raises(trackagent.sources.SourceError, match="not a rigid"):
        tracker.set_pose(1, np.diag([2.0, 1, 1, 1]))


def test_readme_example_runs(tmp_path, monkeypatch, capsys):
    """The README's Python example, as written, on the own-object example's files."""
    from trackagent.own_object import make_own_object_example

    text = README.read_text()
    section = text[text.index("## Your own object"):]
    code = re.search(r"```python\n(.*?)```", section, re.S).group(1)
    monkeypatch.chdir(tmp_path)
    ex = make_own_object_example(tmp_path / "runs" / "own_object", frames=4, size=(320, 240))
    env: dict = {}
    exec(compile(code, "README.md", "exec"), env)
    out = capsys.readouterr().out
    # the line it prints: "4 frames tracked; last translation (m): [x y z]", every number right
    m = re.fullmatch(r"(\d+) frames tracked; last translation \(m\): \[([^\]]*)\]\n", out)
    assert m, out
    assert int(m.group(1)) == 4 == len(env["tracker"].records)
    printed = np.array(m.group(2).split(), dtype=float)
    assert np.array_equal(printed, env["p"].cam_from_model[:3, 3].round(3))
    gt = np.load(ex.gt_poses)[-1]
    assert np.abs(printed - gt[:3, 3]).max() < 0.005  # the shipped agent followed the bottle (to 5 mm)


def test_the_api_uses_the_cli_thread_default_unless_told_otherwise(box_files):
    import torch

    from trackagent.runtime import DEFAULT_THREADS

    root, _, _ = box_files
    before = torch.get_num_threads()
    try:
        torch.set_num_threads(2)
        trackagent.Tracker.from_checkpoint([root / "box.ply"], tracker="icp", init_pose=root / "init.json")
        assert torch.get_num_threads() == DEFAULT_THREADS == 1
        torch.set_num_threads(2)
        trackagent.Tracker.from_checkpoint([root / "box.ply"], tracker="icp", init_pose=root / "init.json", threads=None)
        assert torch.get_num_threads() == 2
    finally:
        torch.set_num_threads(before)


def test_tracker_refuses_what_cannot_mean_what_it_says(box_files):
    root, model, poses = box_files
    tracker = trackagent.Tracker.from_checkpoint([root / "box.ply"], tracker="icp", init_pose=root / "init.json")
    frames = list(trackagent.sources.open(root / "folder", intrinsics=root / "folder" / "intrinsics.json"))
    with pytest.raises(TypeError, match="takes a trackagent Frame, got ndarray"):
        tracker.step(frames[0].depth)
    tracker.step(frames[0])
    with pytest.raises(ValueError, match=r"no object 7 in this tracker; its objects are \[1\]"):
        tracker.set_pose(7, poses[1])
    behind = poses[1].copy()
    behind[2, 3] = -0.5
    with pytest.raises(ValueError, match="behind the camera"):
        tracker.set_pose(1, behind)
    tracker.close()
    with pytest.raises(RuntimeError, match="closed"):
        tracker.step(frames[1])
    tracker.close()  # closing twice is harmless


def test_a_results_file_for_another_scene_is_refused_at_the_first_frame(box_files, tmp_path):
    from trackagent.data.bop import ResultRow, write_results_csv

    root, model, poses = box_files
    write_results_csv(tmp_path / "bop.csv", [ResultRow(48, 0, 1, 1.0, poses[0], -1)])  # scene 48, not a source's 0
    tracker = trackagent.Tracker.from_checkpoint([root / "box.ply"], tracker="icp", init=f"results:{tmp_path / 'bop.csv'}")
    frame = next(iter(trackagent.sources.open(root / "bag")))
    with pytest.raises(trackagent.sources.SourceError, match="in image 0 of scene 0"):
        tracker.step(frame)


def _box_frames(box_sources, scale=1.0, edit=None):
    from trackagent.data.sources import make_frame
    from conftest import K

    _, _, _, depths = box_sources
    return [make_frame(k, (edit(k, d) if edit else d) * scale, K) for k, d in enumerate(depths)]


@pytest.mark.parametrize("scale", [5.0, 0.3])
def test_depth_that_disagrees_with_the_model_at_its_initial_pose_is_refused(box_sources, scale):
    root, _, poses, _ = box_sources
    frames = _box_frames(box_sources, scale)  # e.g. 0.1 mm depth units read as 0.5 mm: in range, 5x too far
    tracker = trackagent.Tracker.from_checkpoint([root / "box.ply"], tracker="icp", init_pose=poses[0])
    with pytest.raises(trackagent.sources.SourceError, match=r"is \S+x the rendered depth.*depth scale"):
        tracker.step(frames[0])
    forced = trackagent.Tracker.from_checkpoint([root / "box.ply"], tracker="icp", init_pose=poses[0], force=True)
    forced.step(frames[0])  # force goes on


def test_right_depth_passes_and_a_later_change_of_units_is_refused(box_sources):
    root, _, poses, _ = box_sources
    frames = _box_frames(box_sources, edit=lambda k, d: d * 1000.0 if k == 3 else d)  # frame 3 in mm
    tracker = trackagent.Tracker.from_checkpoint([root / "box.ply"], tracker="icp", init_pose=poses[0])
    for f in frames[:3]:
        tracker.step(f)
    with pytest.raises(trackagent.sources.SourceError, match="frame 3: the median depth is 99.*units changed"):
        tracker.step(frames[3])


def test_a_pose_over_missing_depth_is_refused(box_sources):
    root, _, poses, _ = box_sources

    def hole(k, d):  # no depth where the box is (a transposed image, wrong intrinsics look the same)
        d = d.copy()
        d[d < 0.9] = 0.0
        return d

    tracker = trackagent.Tracker.from_checkpoint([root / "box.ply"], tracker="icp", init_pose=poses[0])
    with pytest.raises(trackagent.sources.SourceError, match="only 0 % of the .* pixels of its rendered silhouette"):
        tracker.step(_box_frames(box_sources, edit=hole)[0])


def _one_box_tracker(**kwargs):
    from conftest import box_model

    return trackagent.Tracker.from_checkpoint({1: box_model(1)}, tracker="icp", **kwargs)


def test_make_frame_takes_k_as_9_numbers_like_an_intrinsics_file(box_sources):
    from trackagent.data.sources import make_frame
    from conftest import K

    root, model, poses, depths = box_sources
    flat = make_frame(0, depths[0], K.ravel())  # read_intrinsics takes {"K": 9 numbers} row by row too
    assert flat.K.shape == (3, 3) and np.array_equal(flat.K, K)
    a = trackagent.Tracker.from_checkpoint([root / "box.ply"], tracker="icp", init_pose=poses[0]).step(flat)[1]
    b = trackagent.Tracker.from_checkpoint([root / "box.ply"], tracker="icp", init_pose=poses[0]).step(
        make_frame(0, depths[0], K))[1]
    assert a.event == "" and np.array_equal(a.cam_from_model, b.cam_from_model)
    with pytest.raises(trackagent.sources.SourceError, match=r"K must be \(3, 3\).*got shape \(4,\)"):
        make_frame(0, depths[0], [267.0, 267.0, 79.5, 59.5])
    with pytest.raises(trackagent.sources.SourceError, match=r"a transposed K\?"):
        make_frame(0, depths[0], K.T)


@pytest.mark.parametrize("edit, match", [
    ((0, 0, 0.0), r"focal lengths must be positive and finite, got fx=0 fy=267"),
    ((1, 1, 0.0), r"focal lengths must be positive and finite, got fx=267 fy=0"),
    ((0, 0, -267.0), r"focal lengths must be positive and finite, got fx=-267 fy=267"),
    ((0, 0, np.nan), r"focal lengths must be positive and finite, got fx=nan fy=267"),
    ((0, 2, np.nan), r"the principal point must be finite, got cx=nan cy=59.5"),
])
def test_intrinsics_that_cannot_be_a_camera_are_refused_naming_the_value(box_sources, edit, match):
    from trackagent.data.frame import CameraInfo, Frame
    from trackagent.data.sources import make_frame
    from conftest import K

    _, _, poses, depths = box_sources
    bad = K.copy()
    bad[edit[0], edit[1]] = edit[2]
    with pytest.raises(trackagent.sources.SourceError, match=match):  # it tracked on with empty_segment
        make_frame(0, depths[0], bad)
    with pytest.raises(ValueError, match=match):
        Frame(0, 0, CameraInfo(bad, 1.0), depths[0])
    frame = make_frame(0, depths[0], K.copy())
    frame.K[edit[0], edit[1]] = edit[2]  # edited after the frame was made
    with pytest.raises(trackagent.sources.SourceError, match="frame 0: intrinsics: " + match):
        _one_box_tracker(init_pose=poses[0]).step(frame)


def test_reinit_none_means_the_default_policy(box_sources):
    from trackagent.api import DEFAULT_REINIT
    from trackagent.track.policies import parse_reinit_policy

    _, _, poses, _ = box_sources
    tracker = _one_box_tracker(init_pose=poses[0], reinit=None)
    assert tracker.resolved_config()["reinit"] == str(parse_reinit_policy(DEFAULT_REINIT))
    assert tracker.resolved_config()["reinit"] == _one_box_tracker(init_pose=poses[0]).resolved_config()["reinit"]


def test_an_init_pose_for_an_object_no_model_has_is_refused_at_construction(box_sources):
    _, _, poses, _ = box_sources
    with pytest.raises(ValueError, match=r"init_pose: no model for object id\(s\) \[2\] \(the models are \[1\]\)"):
        _one_box_tracker(init_pose={2: poses[0]})
    with pytest.raises(ValueError, match=r"init_pose: keys are object ids \(ints\), got 'box'"):
        _one_box_tracker(init_pose={"box": poses[0]})
    _one_box_tracker(init_pose={"1": poses[0]})  # an int-like key, as in an init-pose JSON file, is its id


def test_set_pose_refuses_an_id_that_is_not_an_int(box_sources):
    _, _, poses, _ = box_sources
    tracker = _one_box_tracker(init_pose=poses[0])
    with pytest.raises(ValueError, match=r"object ids are ints, got '1'; this tracker's objects are \[1\]"):
        tracker.set_pose("1", poses[1])
    with pytest.raises(ValueError, match="object ids are ints, got True"):
        tracker.set_pose(True, poses[1])
    tracker.set_pose(np.int64(1), poses[1])  # a numpy integer is an int id
