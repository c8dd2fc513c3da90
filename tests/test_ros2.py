"""``trackagent node`` / ``trackagent play`` (the ROS 2 extra): a player publishes a rendered
sequence with ground truth, the node tracks it in another process, and this process listens to
what the node publishes. Skipped where the extra (rclpy and the message wheels) is absent.

Discovery stays on this host (``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``, ``ROS_LOCALHOST_ONLY=1``)
on a domain id of this module's own, so parallel runs do not hear each other."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time

import numpy as np
import pytest
import trimesh
from scipy.spatial.transform import Rotation
from conftest import K, W, H, box_model, read_rrd

from trackagent.track.policies import DEFAULT_LIVE
from trackagent.data.bop import read_results_csv
from trackagent.data.sources.folder import write_depth_folder
from trackagent.geometry import make_transform, rotation_from_axis_angle
from trackagent.score.metrics import add_error
from trackagent.score.records import read_records

pytestmark = pytest.mark.slow
rclpy = pytest.importorskip("rclpy")
pytest.importorskip("diagnostic_msgs.msg")
pytest.importorskip("std_srvs.srv")

from diagnostic_msgs.msg import DiagnosticStatus  # noqa: E402
from geometry_msgs.msg import PoseStamped  # noqa: E402
from rclpy.qos import QoSProfile  # noqa: E402
from std_srvs.srv import Trigger  # noqa: E402

from trackagent.ros2.convert import matrix_of_pose, pose_message, header  # noqa: E402

CLI = [sys.executable, "-c", "from trackagent.cli.main import run; run()"]
FRAMES, RATE, START = 45, 30.0, 1000.0
FAST = 600.0
"""Frames per second of the slow-tracker test: 1.7 ms a frame, faster than the agent tracks one."""
DOMAIN = str(40 + os.getpid() % 50)
ENV = {**os.environ, "ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST", "ROS_LOCALHOST_ONLY": "1", "ROS_DOMAIN_ID": DOMAIN,
       "OMP_NUM_THREADS": "1"}


@pytest.fixture(scope="module")
def scene(tmp_path_factory, egl_renderer_cls):
    """A box sliding and turning in front of a wall for FRAMES frames: depth folder, mesh (mm),
    first pose and the GT of every frame."""
    model = box_model(1)
    wall = trimesh.creation.box(extents=(2.0, 2.0, 0.01))
    r = egl_renderer_cls(W, H)
    r.add_mesh("box", model.vertices, model.faces)
    r.add_mesh("wall", np.asarray(wall.vertices), np.asarray(wall.faces))
    poses, depths = [], []
    for i in range(FRAMES):
        T = make_transform(rotation_from_axis_angle([0.3 + 0.01 * i, 0.5, 0.04 * i]),
                           [-0.03 + 0.0015 * i, 0.01, 0.7 + 0.001 * i])
        poses.append(T)
        depths.append(r.render(K, [("box", T), ("wall", make_transform(np.eye(3), [0, 0, 1.0]))]).depth)
    root = tmp_path_factory.mktemp("ros2")
    trimesh.Trimesh(model.vertices * 1000, model.faces, process=False).export(root / "box.ply")
    write_depth_folder(root / "folder", depths, K)
    (root / "init.json").write_text(json.dumps(poses[0].tolist()))
    return root, model, poses


@pytest.fixture(scope="module")
def listener():
    """An rclpy node of this process (spun in a thread) that records what the node publishes."""
    saved = {k: os.environ.get(k) for k in ("ROS_AUTOMATIC_DISCOVERY_RANGE", "ROS_LOCALHOST_ONLY", "ROS_DOMAIN_ID")}
    os.environ.update({k: ENV[k] for k in saved})
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.signals import SignalHandlerOptions

    ctx = rclpy.Context()
    rclpy.init(context=ctx, signal_handler_options=SignalHandlerOptions.NO)
    node = rclpy.create_node("test_listener", context=ctx)
    ex = SingleThreadedExecutor(context=ctx)
    ex.add_node(node)
    th = threading.Thread(target=ex.spin, daemon=True)
    th.start()
    yield node
    ex.shutdown(timeout_sec=2)
    th.join(5)
    node.destroy_node()
    ctx.try_shutdown()
    for k, v in saved.items():
        if v is None:
            os.environ.pop(k, None)
        else:
            os.environ[k] = v


class Heard:
    """Poses and statuses of one object, as they arrive."""

    def __init__(self, node, prefix="/trackagent/box"):
        self.poses: list[PoseStamped] = []
        self.status: list[dict] = []
        self.lock = threading.Lock()
        qos = QoSProfile(depth=500)
        self.subs = [node.create_subscription(PoseStamped, f"{prefix}/pose", self._pose, qos),
                     node.create_subscription(DiagnosticStatus, f"{prefix}/status", self._status, qos)]
        self.node = node

    def _pose(self, msg):
        with self.lock:
            self.poses.append(msg)

    def _status(self, msg):
        with self.lock:
            self.status.append({"level": msg.level, "message": msg.message, "frame_id": msg.hardware_id,
                                **{kv.key: kv.value for kv in msg.values}})

    def close(self):
        for s in self.subs:
            self.node.destroy_subscription(s)


def _index(stamp, rate: float = RATE) -> int:
    """The played frame of a header stamp (``play --start-stamp START --rate rate``)."""
    return int(round((stamp.sec + 1e-9 * stamp.nanosec - START) * rate))


def _node(root, *args, log):
    return subprocess.Popen(CLI + ["node", "--model", str(root / "box.ply"), *map(str, args)], env=ENV,
                            stdout=log, stderr=subprocess.STDOUT, text=True, start_new_session=True)


def _wait_line(path, text, timeout=120.0):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if path.exists() and text in path.read_text():
            return
        time.sleep(0.1)
    raise AssertionError(f"{text!r} not in {path}: {path.read_text() if path.exists() else '(no log)'}")


def _play(root, *args):
    return subprocess.run(CLI + ["play", str(root / "folder"), "--intrinsics", str(root / "folder" / "intrinsics.json"),
                                 "--start-stamp", str(START), "--wait", "60", *map(str, args)],
                          env=ENV, capture_output=True, text=True, timeout=300)


def _stop(proc) -> int:
    proc.send_signal(signal.SIGTERM)
    rc = proc.wait(timeout=60)
    with pytest.raises(ProcessLookupError):  # nothing of the node's session is left running
        os.killpg(proc.pid, 0)
    return rc


def _settle(heard, n, timeout=10.0):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline and len(heard.status) < n:
        time.sleep(0.05)
    time.sleep(0.3)


def test_node_matches_track_on_the_frames_it_tracked(scene, listener, tmp_path):
    root, model, gt = scene
    heard = Heard(listener)
    log = tmp_path / "node.log"
    with open(log, "w") as fh:
        proc = _node(root, "--init-pose", root / "init.json", "--summary-out", tmp_path / "node.json",
                     "--save", tmp_path / "node.rrd", log=fh)
        _wait_line(log, "Ctrl-C stops")
        played = _play(root, "--rate", RATE)
        assert played.returncode == 0, played.stdout + played.stderr
        summary_wait = time.monotonic() + 20
        while time.monotonic() < summary_wait and (not heard.status or int(heard.status[-1]["received"]) < FRAMES):
            time.sleep(0.05)
        _settle(heard, 1)
        rc = _stop(proc)
    text = log.read_text()
    assert rc == 143, text
    summary = json.loads((tmp_path / "node.json").read_text())
    assert summary["interrupted"] and summary["received"] == FRAMES
    assert summary["tracked"] + summary["dropped"] + summary["unsynced"] == FRAMES
    assert len(heard.status) == summary["tracked"]
    rec = read_rrd(tmp_path / "node.rrd")  # --save records the node's frames as `track --save` does
    assert len(rec["/world/camera/objects/1/estimate"]["Transform3D:translation"]) == summary["tracked"]
    ks = [int(round((float(st["stamp"]) - START) * RATE)) for st in heard.status]  # the frames it tracked
    assert ks[0] == 0 and ks == sorted(set(ks))
    published = [st["state"] == "tracking" for st in heard.status]
    assert len(heard.poses) == sum(published) > FRAMES // 2
    for p in heard.poses:  # the depth message's header: its stamp to the nanosecond, its frame
        k = _index(p.header.stamp)
        assert p.header.stamp.sec + 1e-9 * p.header.stamp.nanosec == pytest.approx(START + k / RATE, abs=1e-9)
        assert p.header.frame_id == "camera_depth_optical_frame"
    assert [_index(p.header.stamp) for p in heard.poses] == [k for k, pub in zip(ks, published) if pub]
    # `trackagent track` on exactly the frames the node tracked, in the same order
    sub = tmp_path / "subset"
    (sub / "depth").mkdir(parents=True)
    for j, k in enumerate(ks):
        os.symlink(root / "folder" / "depth" / f"{k:06d}.png", sub / "depth" / f"{j:06d}.png")
    res = subprocess.run(CLI + ["track", "--source", str(sub), "--intrinsics", str(root / "folder" / "intrinsics.json"),
                                "--model", str(root / "box.ply"), "--init-pose", str(root / "init.json"),
                                "--reinit", DEFAULT_LIVE, "--poses-out", str(tmp_path / "track.csv"), "--out", str(tmp_path / "run")],
                         env=ENV, capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stdout + res.stderr
    rows = read_results_csv(tmp_path / "track.csv")
    assert len(rows) == len(ks)
    events = [r.event for r in read_records(tmp_path / "run")]
    assert [st["event"] for st in heard.status] == events  # the same frames judged lost, the same held
    assert add_error(model.points, matrix_of_pose(heard.poses[0].pose), gt[0]) < 0.005  # from --init-pose
    heard_poses = iter(heard.poses)
    for row, k, pub in zip(rows, ks, published):
        if not pub:
            continue
        T = matrix_of_pose(next(heard_poses).pose)
        assert np.abs(T[:3, 3] - row.cam_from_model[:3, 3]).max() < 1e-9  # the same translation
        # the rotation through a quaternion: the nearest rotation to the tracker's matrix (whose
        # float32 updates leave it orthonormal to ~1e-5 only), so the ADDs agree to a few micrometres
        nearest = Rotation.from_matrix(row.cam_from_model[:3, :3]).as_matrix()
        assert np.abs(T[:3, :3] - nearest).max() < 1e-9
        assert abs(add_error(model.points, T, gt[k]) - add_error(model.points, row.cam_from_model, gt[k])) < 1e-5
    heard.close()


def test_node_waits_for_a_pose_then_obeys_init_and_reinit_requests(scene, listener, tmp_path):
    root, model, gt = scene
    heard = Heard(listener)
    init_pub = listener.create_publisher(PoseStamped, "/trackagent/init/box", QoSProfile(depth=10))
    reinit = listener.create_client(Trigger, "/trackagent/reinit")
    log = tmp_path / "node.log"
    with open(log, "w") as fh:
        proc = _node(root, "--ros-args", "-p", "tracker:=icp", log=fh)  # a ROS parameter overrides --tracker
        _wait_line(log, "Ctrl-C stops")
        assert "icp tracks box" in log.read_text()
        player = threading.Thread(target=lambda: _play(root, "--rate", 15))
        player.start()
        deadline = time.monotonic() + 60
        while not heard.status and time.monotonic() < deadline:
            time.sleep(0.02)
        assert heard.status and heard.status[0]["state"] == "waiting" and not heard.poses
        first = int(heard.status[0]["frame"])
        k = int(round((float(heard.status[0]["stamp"]) - START) * 15))
        init_pub.publish(pose_message(gt[k], header(START + k / 15.0, "camera_depth_optical_frame")))
        while time.monotonic() < deadline and not any(s["state"] == "tracking" for s in heard.status):
            time.sleep(0.02)
        assert reinit.wait_for_service(timeout_sec=10)
        fut = reinit.call_async(Trigger.Request())
        while time.monotonic() < deadline and not fut.done():
            time.sleep(0.02)
        player.join(120)
        _settle(heard, 1)
        rc = _stop(proc)
    assert rc == 143, log.read_text()
    response = fut.result()
    assert response.success and "box" in response.message
    states = [s["state"] for s in heard.status]
    tracking = [s for s in heard.status if s["state"] == "tracking"]
    assert states[0] == "waiting" and tracking, states
    assert tracking[0]["reinit_reason"] == "init"  # the pose from ~/init/box
    assert "external" in [s["reinit_reason"] for s in tracking[1:]]  # ~/reinit: from the last pose given
    assert int(tracking[0]["frame"]) > first
    p = heard.poses[0]  # tracked from the pose given on ~/init/box (that of a frame or two before)
    k = _index(p.header.stamp, 15)
    assert add_error(model.points, matrix_of_pose(p.pose), gt[k]) < 0.005
    heard.close()


def test_a_slow_tracker_drops_frames_instead_of_queueing(scene, listener, tmp_path):
    root, model, gt = scene
    heard = Heard(listener)
    log = tmp_path / "node.log"
    with open(log, "w") as fh:
        proc = _node(root, "--init-pose", root / "init.json", "--summary-out", tmp_path / "node.json", "--idle-exit", 3,
                     log=fh)
        _wait_line(log, "Ctrl-C stops")
        played = _play(root, "--rate", FAST)
        assert played.returncode == 0, played.stdout + played.stderr
        rc = proc.wait(timeout=60)
    assert rc == 0, log.read_text()
    s = json.loads((tmp_path / "node.json").read_text())
    assert s["received"] + s["unsynced"] <= FRAMES and s["dropped"] > 0
    assert s["tracked"] + s["dropped"] + s["unsynced"] == s["received"]  # nothing waits in a queue at the end
    _settle(heard, s["tracked"])
    ks = [_index(p.header.stamp, FAST) for p in heard.poses]
    assert ks == sorted(set(ks)) and ks[-1] >= FRAMES - 3, (ks, s)  # the last pose is of (nearly) the newest frame, not of a backlog
    assert s["latency_ms_p95"] < 250.0, s  # a queue of FRAMES frames would wait FRAMES x one frame's time
    heard.close()
