"""trackagent.data.sources.checks: set-ups that cannot track are refused before the first
frame is tracked (silent wrong results before: exit 0 with every object lost)."""

from __future__ import annotations

import numpy as np
import pytest

import trackagent
from trackagent.data.frame import CameraInfo, Frame
from trackagent.data.sources import SourceError
from trackagent.data.sources.checks import check_setup

K = np.array([[500.0, 0, 320], [0, 500.0, 240], [0, 0, 1]])


def _frame(depth_m=0.7, K=K) -> Frame:
    return Frame(0, 0, CameraInfo(K, 1.0), np.full((480, 640), depth_m, np.float32))


def _pose(x=0.0, y=0.0, z=0.7):
    T = np.eye(4)
    T[:3, 3] = (x, y, z)
    return T


def test_a_trackable_setup_passes():
    check_setup(_frame(), {1: _pose()})
    check_setup(_frame(), None)


@pytest.mark.parametrize("frame, poses, match", [
    (_frame(K=np.array([[500.0, 0, 5000], [0, 500.0, 240], [0, 0, 1]])), None, r"principal point \(5000.0, 240.0\)"),
    (_frame(depth_m=0.0007), None, r"median depth is 0.0007 m .*in metres or centimetres\? --depth-scale .*1000 for metres"),
    (_frame(depth_m=70.0), None, r"median depth is 70 m .*0.1 for 0.1 mm units"),
    (_frame(), {3: _pose(z=-1.0)}, r"object 3 puts it behind the camera \(z = -1 m\)"),
    (_frame(), {3: _pose(x=2.0)}, r"object 3 projects to \(1749, 240\) px, outside the 640x480 image"),
])
def test_impossible_setups_are_one_line_naming_the_fix(frame, poses, match):
    with pytest.raises(SourceError, match=match):
        check_setup(frame, poses)


def test_the_api_refuses_a_pose_behind_the_camera_before_tracking(box_sources):
    root, _, _, _ = box_sources
    frames = list(trackagent.sources.open(root / "folder", intrinsics=root / "folder" / "intrinsics.json"))
    tracker = trackagent.Tracker.from_checkpoint([root / "box.ply"], tracker="icp", init_pose=_pose(z=-1.0))
    with pytest.raises(SourceError, match="behind the camera"):
        tracker.step(frames[0])
    assert tracker.records == []
