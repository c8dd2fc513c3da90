"""The ROS 2 adapter's parts that need no ROS: the newest-frame slot, CameraInfo pairing by stamp,
object names, and the depth-message decoding shared with the bag reader."""

from __future__ import annotations

import threading
import time
from types import SimpleNamespace

import numpy as np
import pytest

from trackagent.data.sources.base import SourceError
from trackagent.data.sources.ros_messages import depth_of_image, image_units, stamp_of, stamp_parts
from trackagent.ros2.names import object_names, topic_name
from trackagent.ros2.sync import InfoMatcher, LatestSlot


def test_slot_keeps_only_the_newest_and_counts_the_dropped():
    slot = LatestSlot()
    assert slot.take(timeout=0.01) is None
    for i in range(5):
        slot.put(i)
    assert slot.take(timeout=0.01) == 4 and slot.take(timeout=0.01) is None
    assert (slot.received, slot.dropped) == (5, 4)
    slot.put("a")
    assert slot.take(0) == "a" and slot.dropped == 4


def test_slot_wakes_a_waiting_taker():
    slot = LatestSlot()
    threading.Timer(0.05, slot.put, args=("x",)).start()
    t = time.monotonic()
    assert slot.take(timeout=5) == "x" and time.monotonic() - t < 2


def test_info_matcher_pairs_by_nearest_stamp_within_slop():
    m = InfoMatcher(slop=0.01)
    m.add(1.0, "a")
    m.add(1.1, "b")
    assert m.match(1.004) == "a" and m.match(1.097) == "b"
    assert m.match(1.05) is None  # 0.05 s from both
    threading.Timer(0.05, m.add, args=(2.0, "late")).start()
    assert m.match(2.0, wait=2.0) == "late"  # the CameraInfo that comes just after its image
    with pytest.raises(ValueError):
        InfoMatcher(slop=-1)


def test_topic_names_are_valid_and_distinct():
    assert topic_name("006_mustard_bottle") == "obj_006_mustard_bottle"
    assert topic_name("my box (v2)") == "my_box_v2"
    assert topic_name("a__b") == "a_b" and topic_name("---") == "object"
    assert object_names({1: "box", 2: "box", 3: "can"}) == {1: "box_1", 2: "box_2", 3: "can"}


def _image(units: np.ndarray, encoding: str, big: bool = False, pad: int = 0):
    h, w = units.shape
    dt = units.dtype.newbyteorder(">" if big else "<")
    rows = np.zeros((h, w * units.itemsize + pad), np.uint8)
    rows[:, : w * units.itemsize] = units.astype(dt).view(np.uint8).reshape(h, -1)
    return SimpleNamespace(height=h, width=w, encoding=encoding, is_bigendian=int(big), step=rows.shape[1],
                           data=rows.tobytes())


@pytest.mark.parametrize("encoding", ["16UC1", "32FC1"])
@pytest.mark.parametrize("big", [False, True])
def test_depth_messages_round_trip_with_padding_and_byte_order(encoding, big):
    depth = np.array([[0.0, 0.5, 1.2345], [65.5, np.nan, 0.701]], dtype=np.float32)
    units = image_units(depth, encoding)
    back = depth_of_image(_image(units, encoding, big, pad=6), "/d")
    want = np.where(np.isfinite(depth) & (depth < 65.535), depth, 0) if encoding == "16UC1" else np.nan_to_num(depth)
    np.testing.assert_allclose(back, want, atol=5e-4 if encoding == "16UC1" else 0)
    assert back.dtype == np.float32


def test_malformed_or_foreign_images_are_refused_in_one_line():
    units = image_units(np.full((4, 5), 0.7), "16UC1")
    short = _image(units, "16UC1")
    short.data = short.data[:-3]
    with pytest.raises(SourceError, match="malformed"):
        depth_of_image(short, "/d")
    with pytest.raises(SourceError, match="unsupported image encoding 'rgb8'"):
        depth_of_image(_image(units, "rgb8"), "/d")


def test_stamps_round_trip_to_the_nanosecond():
    for t in (0.0, 1000 + 1 / 30, 1766400000.123456789):
        sec, ns = stamp_parts(t)
        assert 0 <= ns < 1_000_000_000
        msg = SimpleNamespace(header=SimpleNamespace(stamp=SimpleNamespace(sec=sec, nanosec=ns)))
        assert stamp_of(msg) == pytest.approx(t, abs=1e-9 * max(1, t) * 1e-6 + 1e-9)
