"""The ROS 2 adapter's parts that need no ROS: the newest-frame slot, CameraInfo pairing by stamp,
object names, the checks of the topic and node names given (at option parsing, before any work),
and the depth-message decoding shared with the bag reader. The one test that starts ROS (the
names as a node resolves them) skips cleanly without rclpy."""

from __future__ import annotations

import threading
import time
from types import SimpleNamespace

import numpy as np
import pytest

from trackagent.data.sources.base import SourceError
from trackagent.data.sources.ros_messages import depth_of_image, image_units, stamp_of, stamp_parts
from conftest import invoke, one_error_line
from trackagent.ros2.names import (CameraTopics, RosNameError, check_node_name, check_topic_name, node_name_problem,
                                   object_names, topic_name, topic_name_problem)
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


GOOD_TOPICS = ["/camera/depth/image_raw", "depth", "~/x", "{node}/x", "~", "/a_1/b2", "_x", "a/{ns}_b",
               "/camera/depth/image_rect_raw"]
BAD_TOPICS = ["not a topic!", "bad topic", "/a//b", "1abc", "a/", "", "/", "~x", "a/~/b", "/a/1b", "{x}/a",
              "{node", "a}", "{no de}", "caméra"]


@pytest.mark.parametrize("name", GOOD_TOPICS)
def test_valid_topic_names_pass_and_their_camera_info_sibling_too(name):
    assert topic_name_problem(name) is None and check_topic_name(name) == name
    info = CameraTopics(depth_topic=name).resolved_info_topic()
    assert topic_name_problem(info) is None and info.endswith("camera_info")
    CameraTopics(depth_topic=name).check()


def test_the_camera_info_topic_is_the_depth_topics_sibling():
    sibling = {"/camera/depth/image_raw": "/camera/depth/camera_info", "/depth": "/camera_info",
               "depth": "camera_info", "~/x": "~/camera_info", "~": "camera_info", "a/{node}": "a/camera_info"}
    assert {d: CameraTopics(depth_topic=d).resolved_info_topic() for d in sibling} == sibling
    assert CameraTopics("/d", "/elsewhere/info").resolved_info_topic() == "/elsewhere/info"


@pytest.mark.parametrize("name", BAD_TOPICS)
def test_invalid_topic_names_are_refused_naming_the_rule(name):
    assert topic_name_problem(name)
    with pytest.raises(RosNameError, match=r"--depth-topic .* is not a valid ROS topic name: .*; a ROS topic name is "
                       "tokens of letters, digits and _ separated by single '/'"):
        check_topic_name(name, "--depth-topic")
    with pytest.raises(RosNameError, match="^depth_topic "):
        CameraTopics(depth_topic=name).check()
    if name:  # "" stands for the depth topic's sibling
        with pytest.raises(RosNameError, match="^--info-topic "):
            CameraTopics("/camera/depth", info_topic=name).check(info_what="--info-topic")


def test_node_names_follow_the_ros_rule():
    for good in ("trackagent", "_n", "node_2", "a" * 255):
        assert node_name_problem(good) is None and check_node_name(good) == good
    for bad in ("", "2fast", "my node", "ns/node", "~", "a" * 256, "né"):
        with pytest.raises(RosNameError, match="not a valid ROS node name: .*; a ROS node name is letters, digits"):
            check_node_name(bad, "--name")
    assert topic_name_problem(5) and node_name_problem(None)  # a ROS parameter of another type


@pytest.fixture
def no_work(monkeypatch):
    """The ROS side of ``node`` / ``play`` replaced by a marker: exit 7 once the command's body runs."""
    import typer

    from trackagent.cli import node as cli_node

    def reached(*a, **k):
        print("work began")
        raise typer.Exit(7)

    monkeypatch.setattr(cli_node, "_ros_or_exit", reached)
    monkeypatch.setattr(cli_node, "resolve_models", reached)


def _node(tmp_path, *extra):
    return ("node", "--model", tmp_path / "m.ply", "--tracker", "icp", "--init-pose", tmp_path / "p.json", *extra)


def _play(tmp_path, *extra):
    return ("play", tmp_path / "depth_folder", *extra)


@pytest.mark.parametrize("command", [_node, _play], ids=["node", "play"])
@pytest.mark.parametrize("option,value", [("--depth-topic", "not a topic!"), ("--depth-topic", "bad topic"),
                                          ("--depth-topic", "/a//b"), ("--info-topic", "1abc"),
                                          ("--info-topic", "a/")])
def test_cli_refuses_a_bad_topic_at_option_parsing(no_work, tmp_path, command, option, value):
    """A usage error (exit 2) naming the option and the rule, before the command's body (no rclpy,
    no mesh or source read, no warm-up), without a traceback."""
    res = invoke(*command(tmp_path, option, value))
    one_error_line(res, code=2)
    text = " ".join(res.output.split())
    assert f"Invalid value for '{option}'" in text and "is not a valid ROS topic name" in text, res.output
    assert "a ROS topic name is tokens of letters" in text and "work began" not in text, res.output


def test_cli_refuses_a_bad_node_name_at_option_parsing(no_work, tmp_path):
    res = invoke(*_node(tmp_path, "--name", "my node"))
    one_error_line(res, code=2)
    text = " ".join(res.output.split())
    assert "Invalid value for '--name'" in text and "is not a valid ROS node name" in text, res.output


@pytest.mark.parametrize("command", [_node, _play], ids=["node", "play"])
def test_cli_takes_good_topics(no_work, tmp_path, command):
    """Valid names (relative, private, substituted) get past the options to the command's body."""
    res = invoke(*command(tmp_path, "--depth-topic", "~/depth", "--info-topic", "{node}/info"))
    assert res.exit_code == 7 and "work began" in res.output, res.output


def test_a_node_refuses_the_names_it_resolves_before_any_work(monkeypatch):
    """The names as ROS gives them to the node: a ``-p depth_topic:=`` override, ``{ns}`` in the root
    namespace (``//x``), a bad remap rule: one-line errors, no node left behind."""
    pytest.importorskip("rclpy")
    pytest.importorskip("sensor_msgs.msg")
    pytest.importorskip("diagnostic_msgs.msg")
    pytest.importorskip("std_srvs.srv")
    for key, value in (("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST"), ("ROS_LOCALHOST_ONLY", "1"),
                       ("ROS_DOMAIN_ID", str(100 + threading.get_native_id() % 50))):
        monkeypatch.setenv(key, value)
    from trackagent.ros2.node import NodeSettings, RosArgumentError, TrackNode, ros_init
    from trackagent.ros2.player import Player, PlaySettings

    with pytest.raises(RosArgumentError, match=r"the ROS arguments were refused: .*'-r __ns:=robot'"):
        ros_init(["t", "--ros-args", "-r", "__ns:=robot"])
    context = ros_init(["t", "--ros-args", "-p", "depth_topic:=bad topic"])
    try:
        with pytest.raises(RosNameError, match=r"depth_topic \(ROS parameter\) 'bad topic' is not a valid ROS topic"):
            TrackNode("trackagent", NodeSettings(), context=context)
        with pytest.raises(RosNameError, match=r"depth_topic '\{ns\}/d' is not a valid ROS topic name in the "
                           r"namespace '/': .*repeated '/'"):
            Player(PlaySettings(depth_topic="{ns}/d"), context=context)
        with pytest.raises(RosNameError, match="not a valid ROS node name"):
            Player(PlaySettings(), node_name="bad name", context=context)
        player = Player(PlaySettings(depth_topic="~/depth"), context=context)
        assert player.info_pub.topic_name == "/trackagent_play/camera_info"
        player.destroy_node()
        for make in (lambda: Player(PlaySettings(depth_topic="/d", info_topic="/d"), context=context),
                     lambda: Player(PlaySettings(depth_topic="~/d", info_topic="/trackagent_play/d"), context=context)):
            with pytest.raises(RosNameError, match="are one topic, /.*d: the depth Image and the CameraInfo"):
                make()  # not rcl's "create_publisher() called for existing ..." traceback
    finally:
        context.try_shutdown()
    context = ros_init(["t"])
    try:
        with pytest.raises(RosNameError, match="are one topic, /d: the depth Image and the CameraInfo"):
            TrackNode("trackagent", NodeSettings(depth_topic="/d", info_topic="/d"), context=context)
    finally:
        context.try_shutdown()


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
