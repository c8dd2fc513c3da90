"""Depth sources (folder, bags, RealSense recording), intrinsics and init-pose files."""

from __future__ import annotations

import json
import sys

import numpy as np
import pytest
from PIL import Image

from trackagent.data.sources import (
    SourceError,
    open_source,
    read_init_poses,
    read_intrinsics,
)
from trackagent.data.sources.folder import write_depth_folder
from trackagent.data.sources.rosbag import write_depth_bag

K = np.array([[50.0, 0, 15.5], [0, 52.0, 11.5], [0, 0, 1]])


def depths(n=4, h=24, w=32):
    rng = np.random.default_rng(0)
    out = []
    for i in range(n):
        d = np.round(rng.uniform(0.4, 1.2, (h, w)), 3).astype(np.float32)
        d[0, :3] = 0.0  # holes stay holes
        out.append(d)
    return out


def assert_frames(frames, ds, K_expected=K, tol=1e-6):
    assert [f.im_id for f in frames] == list(range(len(ds)))
    assert all(f.scene_id == 0 and f.gt == () for f in frames)
    for f, d in zip(frames, ds):
        np.testing.assert_allclose(f.depth, d, atol=tol)
        np.testing.assert_allclose(f.K, K_expected)


# ---------------------------------------------------------------- intrinsics


@pytest.mark.parametrize("content", [
    {"fx": 50.0, "fy": 52.0, "cx": 15.5, "cy": 11.5},
    {"K": K.tolist()},
    {"0": {"cam_K": K.reshape(-1).tolist(), "depth_scale": 0.1}, "1": {"cam_K": [1] * 9, "depth_scale": 0.1}},
])
def test_read_intrinsics_forms(tmp_path, content):
    p = tmp_path / "k.json"
    p.write_text(json.dumps(content))
    np.testing.assert_allclose(read_intrinsics(p), K)


def test_read_intrinsics_bad(tmp_path):
    p = tmp_path / "k.json"
    p.write_text(json.dumps({"focal": 3}))
    with pytest.raises(SourceError, match="no intrinsics found"):
        read_intrinsics(p)
    with pytest.raises(SourceError, match="not found"):
        read_intrinsics(tmp_path / "missing.json")
    expected = r"expected keys fx, fy, cx, cy \(pixels\), or K \(3x3\), or a BOP scene_camera.json"
    for content, missing in (({"fx": 50.0, "fy": 52.0, "cx": 15.5}, "missing key cy; "),
                             ({"fx": 50.0, "cy": 11.5}, "missing keys fy, cx; "),
                             ({"3": {"depth_scale": 1.0}}, "image 3 has no cam_K; ")):
        p.write_text(json.dumps(content))
        with pytest.raises(SourceError, match=missing + expected):
            read_intrinsics(p)


# ---------------------------------------------------------------- folder


def test_folder_round_trip_with_color(tmp_path):
    ds = depths()
    root = write_depth_folder(tmp_path / "seq", ds, K)
    (root / "rgb").mkdir()
    Image.fromarray(np.full((24, 32, 3), 7, np.uint8)).save(root / "rgb" / "000002.png")
    src = open_source(root, intrinsics=root / "intrinsics.json")
    frames = list(src)
    assert len(src) == 4
    assert_frames(frames, ds)
    assert frames[2].color is not None and frames[2].color[0, 0, 0] == 7 and frames[0].color is None


def test_folder_depth_scale_and_npy(tmp_path):
    ds = depths(2)
    (tmp_path / "d").mkdir()
    for i, d in enumerate(ds):  # units of 0.1 mm, as YCB-V's depth PNGs
        np.save(tmp_path / "d" / f"{i:04d}.npy", np.round(d * 10000).astype(np.uint16))
    (tmp_path / "k.json").write_text(json.dumps({"K": K.tolist()}))
    assert_frames(list(open_source(tmp_path / "d", intrinsics=tmp_path / "k.json", depth_scale=0.1)), ds, tol=1e-6)


def test_folder_bad_inputs(tmp_path):
    root = write_depth_folder(tmp_path / "seq", depths(2), K)
    (root / "intrinsics.json").rename(tmp_path / "k.json")
    with pytest.raises(SourceError, match="carries no intrinsics; pass --intrinsics"):
        open_source(root)
    (tmp_path / "k.json").rename(root / "intrinsics.json")
    Image.fromarray(np.zeros((24, 32), np.uint8)).save(root / "depth" / "000009.png")
    with pytest.raises(SourceError, match="8-bit PNG.*16-bit"):
        open_source(root, intrinsics=root / "intrinsics.json")
    (root / "depth" / "000009.png").unlink()
    Image.fromarray(np.zeros((30, 32), np.uint16)).save(root / "depth" / "000009.png")
    with pytest.raises(SourceError, match="different sizes"):
        open_source(root, intrinsics=root / "intrinsics.json")
    (tmp_path / "empty").mkdir()
    with pytest.raises(SourceError, match="no depth images"):
        open_source(tmp_path / "empty", intrinsics=root / "intrinsics.json")
    with pytest.raises(SourceError, match="source not found"):
        open_source(tmp_path / "nope")


# ---------------------------------------------------------------- bags


@pytest.mark.parametrize("fmt,name", [("mcap", "bag2"), ("sqlite3", "bag2db"), ("ros1", "b.bag")])
def test_bag_round_trip(tmp_path, fmt, name):
    ds = depths(3)
    stamps = [10.0, 10.5, 11.25]
    path = write_depth_bag(tmp_path / name, ds, K, stamps, fmt=fmt)
    src = open_source(path)
    frames = list(src)
    assert_frames(frames, ds)
    assert [f.stamp for f in frames] == pytest.approx(stamps)
    assert src.depth_topic == "/camera/depth/image_rect_raw" and src.info_topic == "/camera/depth/camera_info"


def test_bag_mcap_file_and_float_encoding(tmp_path):
    ds = [np.where(d > 0, d + 0.0004, 0).astype(np.float32) for d in depths(2)]  # 32FC1: sub-mm depth kept
    write_depth_bag(tmp_path / "bag", ds, K, fmt="mcap", encoding="32FC1")
    (mcap,) = (tmp_path / "bag").glob("*.mcap")
    assert_frames(list(open_source(mcap)), ds, tol=1e-7)


def _bag_with_encoding(path, encoding):
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.typesys import Stores, get_typestore

    ts = get_typestore(Stores.ROS2_HUMBLE)
    Img, Header, Time = (ts.types[n] for n in ("sensor_msgs/msg/Image", "std_msgs/msg/Header",
                                                "builtin_interfaces/msg/Time"))
    with Writer(path, version=9, storage_plugin=StoragePlugin.MCAP) as w:
        c = w.add_connection("/camera/depth/image_raw", Img.__msgtype__, typestore=ts)
        msg = Img(header=Header(stamp=Time(sec=0, nanosec=0), frame_id="c"), height=2, width=2, encoding=encoding,
                  is_bigendian=0, step=6, data=np.zeros(12, np.uint8))
        w.write(c, 0, ts.serialize_cdr(msg, Img.__msgtype__))


def test_bag_bad_inputs(tmp_path):
    path = write_depth_bag(tmp_path / "bag", depths(2), K, fmt="mcap", info=False)
    with pytest.raises(SourceError, match="no CameraInfo topic and no --intrinsics"):
        open_source(path)
    (tmp_path / "k.json").write_text(json.dumps({"K": K.tolist()}))
    assert len(list(open_source(path, intrinsics=tmp_path / "k.json"))) == 2
    with pytest.raises(SourceError, match=r"no sensor_msgs/Image topic '/nope'.*image_rect_raw"):
        open_source(path, depth_topic="/nope", intrinsics=tmp_path / "k.json")
    _bag_with_encoding(tmp_path / "rgb", "rgb8")
    # only a colour image: the missing depth topic is named (with what is there), not the CameraInfo
    for kw in ({}, {"intrinsics": tmp_path / "k.json"}):
        with pytest.raises(SourceError, match=r"no depth image topic .*16UC1.*32FC1.*"
                                              r"its image topics: /camera/depth/image_raw \(rgb8\)"):
            open_source(tmp_path / "rgb", **kw)
    with pytest.raises(SourceError, match="unsupported image encoding 'rgb8'"):
        open_source(tmp_path / "rgb", depth_topic="/camera/depth/image_raw")
    from trackagent.data.sources import SourceOptionError

    with pytest.raises(SourceOptionError, match="--depth-scale: a bag's Image encoding gives its depth units"):
        open_source(path, depth_scale=0.1, intrinsics=tmp_path / "k.json")  # refused, not ignored
    (tmp_path / "junk.bag").write_bytes(b"not a bag")
    with pytest.raises(SourceError, match="not a readable"):
        open_source(tmp_path / "junk.bag")


# ---------------------------------------------------------------- RealSense


def test_realsense_recording_plays_back(tmp_path):
    pytest.importorskip("pyrealsense2")
    from trackagent.data.sources.realsense import write_realsense_recording

    ds = depths(5, 24, 32)
    path = write_realsense_recording(tmp_path / "rec.db3", ds, K)
    src = open_source(f"realsense:{path}")
    frames = list(src)
    # z16 at 1 mm units; the SDK stores the intrinsics as float32
    assert_frames(frames, ds, K_expected=K.astype(np.float32), tol=1e-6)
    assert [f.stamp for f in frames] == pytest.approx([i / 30 for i in range(5)], abs=1e-6)


def test_realsense_db3_is_read_whole_without_the_sdk(tmp_path, monkeypatch):
    """Every recorded frame, in order (the SDK's pipeline playback sometimes dropped the last)."""
    pytest.importorskip("pyrealsense2")
    from trackagent.data.sources.realsense import read_db3_recording, write_realsense_recording

    ds = depths(12, 24, 32)
    path = write_realsense_recording(tmp_path / "rec.db3", ds, K)
    monkeypatch.setitem(sys.modules, "pyrealsense2", None)
    rows = list(read_db3_recording(path))
    assert [r[4] for r in rows] == list(range(12))
    assert all(r[1] == pytest.approx(0.001) for r in rows)
    np.testing.assert_allclose(rows[0][2], K)
    assert_frames(list(open_source(f"realsense:{path}")), ds, tol=1e-6)


def test_realsense_not_connected_or_not_installed(monkeypatch):
    rs = pytest.importorskip("pyrealsense2")
    if len(rs.context().query_devices()):
        pytest.skip("a RealSense camera is connected")
    with pytest.raises(SourceError, match="no RealSense camera connected"):
        open_source("realsense")
    monkeypatch.setitem(sys.modules, "pyrealsense2", None)
    with pytest.raises(SourceError, match=r'pip install -e "\.\[realsense\]"'):
        open_source("realsense:1234")


# ---------------------------------------------------------------- init poses


def rigid(angle=0.3, t=(0.01, -0.02, 0.7)):
    from trackagent.geometry import make_transform, rotation_from_axis_angle

    return make_transform(rotation_from_axis_angle([0, angle, 0.1]), t)


def test_init_pose_formats(tmp_path):
    A, B = rigid(0.3), rigid(-0.5, (0.1, 0, 0.9))
    (tmp_path / "one.json").write_text(json.dumps(A.tolist()))
    (tmp_path / "two.json").write_text(json.dumps({"7": B.tolist(), "3": A.tolist()}))
    np.save(tmp_path / "two.npy", np.stack([A, B]))
    (tmp_path / "one.txt").write_text("\n".join(" ".join(f"{x:.12f}" for x in row) for row in A))
    np.testing.assert_allclose(read_init_poses(tmp_path / "one.json", [1])[1], A, atol=1e-9)
    got = read_init_poses(tmp_path / "two.json", [3, 7])
    np.testing.assert_allclose(got[7], B, atol=1e-9)
    np.testing.assert_allclose(read_init_poses(tmp_path / "two.npy", [1, 2])[2], B, atol=1e-9)
    np.testing.assert_allclose(read_init_poses(tmp_path / "one.txt", [4])[4], A, atol=1e-9)


def test_init_pose_bad(tmp_path):
    A = rigid()
    bad = A.copy()
    bad[:3, :3] *= 1.5
    (tmp_path / "scaled.json").write_text(json.dumps(bad.tolist()))
    with pytest.raises(SourceError, match="not a rigid transform"):
        read_init_poses(tmp_path / "scaled.json", [1])
    mm = A.copy()
    mm[:3, 3] *= 1000
    (tmp_path / "mm.json").write_text(json.dumps(mm.tolist()))
    with pytest.raises(SourceError, match="translations are in metres"):
        read_init_poses(tmp_path / "mm.json", [1])
    (tmp_path / "one.json").write_text(json.dumps(A.tolist()))
    with pytest.raises(SourceError, match="1 pose\\(s\\) for 2 object"):
        read_init_poses(tmp_path / "one.json", [1, 2])
    (tmp_path / "d.json").write_text(json.dumps({"1": A.tolist()}))
    with pytest.raises(SourceError, match=r"no pose for object id\(s\) \[2\]"):
        read_init_poses(tmp_path / "d.json", [1, 2])
