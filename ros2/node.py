"""``trackagent node``: track objects on a live depth topic and publish, per object, its pose, its
TF transform and a status.

Topics (``~`` is the node's name, ``/trackagent`` by default; ``<name>`` each object's name):

- in: the depth ``sensor_msgs/Image`` (16UC1 mm or 32FC1 m, the encoding decides) and its
  ``sensor_msgs/CameraInfo`` (matched by stamp within ``slop``), both with sensor-data QoS
  (best effort, keep last 1); ``~/init/<name>`` ``geometry_msgs/PoseStamped`` (a pose in the
  camera frame: the object is initialised from it at the next frame); the service ``~/reinit``
  (``std_srvs/Trigger``: every object is re-initialised from the last pose given for it).
- out: ``~/<name>/pose`` ``geometry_msgs/PoseStamped`` in the depth image's frame with its header
  stamp (only while the object is tracked: not when lost, held or waiting for a pose); the TF
  transform depth frame -> ``object_<name>`` on ``/tf`` when ``tf2_msgs`` is importable (a
  sourced ROS 2 installation), else the same ``geometry_msgs/TransformStamped`` on
  ``~/<name>/transform`` (PyPI has no tf2_msgs wheel); ``~/<name>/status``
  ``diagnostic_msgs/DiagnosticStatus`` every frame: tracking / held / lost / waiting, the loss
  probability, visibility, step size, latency and the dropped-frame count.

The tracker works on the newest frame: an image that arrives while a frame is tracked waits in
a one-place slot, and a newer one replaces it (counted as dropped), so the node never falls
behind the camera.
"""

from __future__ import annotations

import re
import threading
import time
from dataclasses import dataclass, field
from typing import Callable, Mapping

import numpy as np
import rclpy
from diagnostic_msgs.msg import DiagnosticStatus
from geometry_msgs.msg import PoseStamped, TransformStamped
from rclpy.exceptions import NameValidationException
from rclpy.executors import SingleThreadedExecutor
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
from rclpy.node import Node
from rclpy.qos import QoSProfile, qos_profile_sensor_data
from sensor_msgs.msg import CameraInfo, Image
from std_srvs.srv import Trigger

from trackagent.data.sources.base import SourceError, make_frame
from trackagent.data.sources.ros_messages import depth_of_image, k_of_info, stamp_of
from trackagent.ros2.convert import matrix_of_pose, pose_message, status_message, transform_message
from trackagent.ros2.names import CameraTopics, RosNameError, check_node_name
from trackagent.ros2.sync import InfoMatcher, LatestSlot

__all__ = ["NodeSettings", "TrackNode", "ros_init", "resolved_topics", "RosArgumentError"]

try:  # a sourced ROS 2 installation has tf2_msgs; the PyPI wheels do not
    from tf2_msgs.msg import TFMessage
except ImportError:  # pragma: no cover - depends on the installation
    TFMessage = None


@dataclass
class NodeSettings(CameraTopics):
    """The node's ROS parameters (``--ros-args -p NAME:=VALUE`` overrides the CLI's values)."""

    slop: float = 0.02
    """Seconds between a depth image's stamp and its CameraInfo's that still pair them."""
    frame_prefix: str = "object_"
    """TF child frame of an object: ``<frame_prefix><name>``."""
    max_frames: int = 0
    """Stop after this many tracked frames (0: run until stopped)."""


@dataclass
class _Stats:
    tracked: int = 0
    unsynced: int = 0
    bad_images: int = 0
    latency_ms: list = field(default_factory=list)


class TrackNode(Node):
    """The tracking node around a ``trackagent.Tracker`` (made by the caller from the same
    parameters). ``run()`` tracks until ``stop`` is set, ``max_frames`` are tracked or the
    process is interrupted; ``close()`` ends the ROS side."""

    def __init__(self, node_name: str, settings: NodeSettings, defaults: Mapping[str, object] | None = None,
                 context=None):
        check_node_name(node_name)
        super().__init__(node_name, context=context)
        try:
            self.settings = self._declare(settings)
            # the topics after ``-p`` overrides, checked before any work (the subscriptions come later)
            self.settings.check("depth_topic (ROS parameter)", "info_topic (ROS parameter)")
            resolved_topics(self, {"depth_topic (ROS parameter)": self.settings.depth_topic,
                                   "the CameraInfo topic": self.settings.resolved_info_topic()})
        except RosNameError:
            self.destroy_node()
            raise
        self.params = {k: self._param(k, v) for k, v in (defaults or {}).items()}
        """The tracker's parameters (tracker, reinit, checkpoint, points ...) after ROS overrides."""
        self.slot = LatestSlot()
        self.infos = InfoMatcher(self.settings.slop)
        self.stats = _Stats()
        self._lock = threading.Lock()
        self._pending: dict[int, np.ndarray] = {}
        self._last_init: dict[int, np.ndarray] = {}
        self._executor: SingleThreadedExecutor | None = None
        self._spin: threading.Thread | None = None
        self.tracker = None
        self.log_lines: list[str] = []

    # -- parameters ---------------------------------------------------------------------------
    def _param(self, name: str, default):
        value = self.declare_parameter(name, "" if default is None else default).value
        return None if value == "" and default is None else value

    def _declare(self, s: NodeSettings) -> NodeSettings:
        return NodeSettings(**{k: self.declare_parameter(k, v).value for k, v in vars(s).items()})

    # -- wiring -------------------------------------------------------------------------------
    def attach(self, tracker, names: Mapping[int, str], K: np.ndarray | None = None,
               init_poses: Mapping[int, np.ndarray] | None = None) -> None:
        """Subscribe and advertise for ``tracker``'s objects (``names``: topic names by id);
        ``K``: fixed intrinsics instead of the CameraInfo topic."""
        self.tracker, self.names, self.K = tracker, dict(names), K
        self._last_init.update({int(k): np.asarray(v, dtype=np.float64) for k, v in (init_poses or {}).items()})
        reliable = QoSProfile(depth=10)
        self.pose_pubs = {oid: self.create_publisher(PoseStamped, f"~/{n}/pose", reliable) for oid, n in self.names.items()}
        self.status_pubs = {oid: self.create_publisher(DiagnosticStatus, f"~/{n}/status", reliable)
                            for oid, n in self.names.items()}
        if TFMessage is not None:
            self.tf_pub = self.create_publisher(TFMessage, "/tf", QoSProfile(depth=100))
            self.tf_pubs = {}
        else:
            self.tf_pub = None
            self.tf_pubs = {oid: self.create_publisher(TransformStamped, f"~/{n}/transform", reliable)
                            for oid, n in self.names.items()}
        for oid, n in self.names.items():
            self.create_subscription(PoseStamped, f"~/init/{n}", lambda msg, oid=oid: self._on_init(oid, msg), reliable)
        self.create_service(Trigger, "~/reinit", self._on_reinit)
        if K is None:
            self.create_subscription(CameraInfo, self.settings.resolved_info_topic(),
                                     lambda m: self.infos.add(stamp_of(m), k_of_info(m)), qos_profile_sensor_data)
        self.create_subscription(Image, self.settings.depth_topic, lambda m: self.slot.put((m, time.monotonic())),
                                 qos_profile_sensor_data)

    def start(self) -> None:
        """Spin the callbacks in a thread (the caller's thread tracks)."""
        self._executor = SingleThreadedExecutor(context=self.context)
        self._executor.add_node(self)
        self._spin = threading.Thread(target=self._executor.spin, name="ros-spin", daemon=True)
        self._spin.start()

    def close(self) -> None:
        """Stop spinning and destroy the node (nothing left running)."""
        if self._executor is not None:
            self._executor.shutdown(timeout_sec=2.0)
        if self._spin is not None:
            self._spin.join(timeout=5.0)
        self.destroy_node()

    # -- requests -----------------------------------------------------------------------------
    def _on_init(self, oid: int, msg: PoseStamped) -> None:
        try:
            T = matrix_of_pose(msg.pose)
        except ValueError as exc:
            self.get_logger().error(f"~/init/{self.names[oid]}: {exc}; ignored")
            return
        with self._lock:
            self._pending[oid] = T
            self._last_init[oid] = T

    def _on_reinit(self, request, response):
        with self._lock:
            self._pending.update(self._last_init)
            known = sorted(self._last_init)
        missing = [self.names[o] for o in self.names if o not in known]
        response.success = bool(known)
        response.message = (f"re-initialising {', '.join(self.names[o] for o in known) or 'nothing'} at the next frame"
                            + (f"; no pose given yet for {', '.join(missing)} (publish one on ~/init/<name>)"
                               if missing else ""))
        return response

    def _apply_pending(self) -> None:
        with self._lock:
            pending, self._pending = self._pending, {}
        for oid, T in pending.items():
            self.tracker.set_pose(oid, T)

    # -- tracking -----------------------------------------------------------------------------
    def run(self, stop: threading.Event | None = None, idle_exit: float | None = None,
            on_frame: Callable[[int], None] | None = None) -> None:
        """Track the newest frame until ``stop``, ``max_frames`` or, with ``idle_exit``, that many
        seconds without an image after the first (a played recording's end)."""
        stop = stop or threading.Event()
        last = time.monotonic()
        while not stop.is_set():
            if self.settings.max_frames and self.stats.tracked >= self.settings.max_frames:
                return
            item = self.slot.take(timeout=0.05)
            if item is None:
                if idle_exit is not None and self.stats.tracked and time.monotonic() - last > idle_exit:
                    return
                continue
            last = time.monotonic()
            self._track(*item)
            if on_frame is not None:
                on_frame(self.stats.tracked)

    def _track(self, msg: Image, received: float) -> None:
        stamp = stamp_of(msg)
        K = self.K if self.K is not None else self.infos.match(stamp, wait=max(self.settings.slop, 0.05))
        if K is None:
            self.stats.unsynced += 1
            self._warn_once("unsynced", f"no CameraInfo on {self.settings.resolved_info_topic()} within "
                            f"{self.settings.slop} s of a depth image's stamp: image skipped (see slop, or --intrinsics)")
            return
        try:
            depth = depth_of_image(msg, self.settings.depth_topic)
        except SourceError as exc:
            self.stats.bad_images += 1
            self._warn_once("bad", f"{exc}; image skipped")
            return
        self._apply_pending()
        frame = make_frame(self.stats.tracked, depth, K, stamp=stamp)
        poses = self.tracker.step(frame)  # the first frame is checked first (SourceError explains)
        self.stats.tracked += 1
        self._publish(msg.header, poses, received)

    def _publish(self, hdr, poses, received: float) -> None:
        latency = 1000.0 * (time.monotonic() - received)
        self.stats.latency_ms.append(latency)
        transforms = []
        for oid, p in poses.items():
            name = self.names[oid]
            finite = bool(np.isfinite(p.cam_from_model).all())
            if p.event == "lost":
                state, text = "lost", f"lost ({p.reinit_reason or 'trigger'}): pose not published"
            elif not finite or p.event == "no_reinit_pose":
                state, text = "waiting", f"waiting for an initial pose on ~/init/{name}"
            elif p.event:
                state, text = "held", f"pose held ({p.event}): not published"
            else:
                state, text = "tracking", "tracking"
            if state == "tracking":
                self.pose_pubs[oid].publish(pose_message(p.cam_from_model, hdr))
                tf = transform_message(p.cam_from_model, hdr, self.settings.frame_prefix + name)
                if self.tf_pub is not None:
                    transforms.append(tf)
                else:
                    self.tf_pubs[oid].publish(tf)
            self.status_pubs[oid].publish(status_message(
                f"trackagent/{name}", state, text, hdr.frame_id,
                {"state": state, "obj_id": oid, "frame": self.stats.tracked - 1, "stamp": f"{p.stamp:.9f}",
                 "p_lost": p.p_lost,
                 "visibility": p.visibility, "step_size": p.step_size, "event": p.event,
                 "reinit_reason": p.reinit_reason, "latency_ms": latency, "dropped": self.slot.dropped,
                 "received": self.slot.received, "unsynced": self.stats.unsynced}))
        if transforms:
            self.tf_pub.publish(TFMessage(transforms=transforms))

    def _warn_once(self, key: str, text: str) -> None:
        if key not in self.log_lines:
            self.log_lines.append(key)
            self.get_logger().warning(text)

    def summary(self) -> dict:
        lat = np.asarray(self.stats.latency_ms) if self.stats.latency_ms else np.zeros(0)
        return {"received": self.slot.received, "tracked": self.stats.tracked, "dropped": self.slot.dropped,
                "unsynced": self.stats.unsynced, "bad_images": self.stats.bad_images,
                "latency_ms_median": float(np.median(lat)) if lat.size else None,
                "latency_ms_p95": float(np.percentile(lat, 95)) if lat.size else None}


class RosArgumentError(ValueError):
    """rcl refused the ROS arguments (``--ros-args ...``): the message is rcl's reason, one line."""


def _rcl_reason(exc: BaseException) -> str:
    """rcl's message without its source locations (``, at /project/src/rcl/x.c:42``)."""
    return re.sub(r",? at /\S+\.c(pp)?:\d+", "", " ".join(str(exc).split()))


def resolved_topics(node: Node, topics: Mapping[str, str]) -> dict[str, str]:
    """The fully qualified names ``node`` will use for ``topics`` (by what to call each in an
    error: an option, a parameter), after its namespace and the remap rules; RosNameError naming
    the first that does not resolve to a valid name (``{ns}/x`` in the root namespace is ``//x``),
    or two that resolve to one name."""
    out = {}
    for what, topic in topics.items():
        try:
            out[what] = node.resolve_topic_name(topic)
        except (_rclpy.RCLError, NameValidationException) as exc:
            reason = _rcl_reason(exc).removeprefix("failed to resolve name: ")
            raise RosNameError(f"{what} {topic!r} is not a valid ROS topic name in the namespace "
                               f"{node.get_namespace()!r}: {reason}") from None
    seen: dict[str, str] = {}
    for what, name in out.items():  # one topic carries one message type: rcl refuses a second one
        if name in seen:
            raise RosNameError(f"{seen[name]} and {what} are one topic, {name}: the depth Image and the "
                               "CameraInfo need a topic each; give another --info-topic (or leave it out: the "
                               "depth topic's sibling camera_info)")
        seen[name] = what
    return out


def ros_init(args: list[str] | None = None):
    """An rclpy context of its own, without rclpy's signal handlers (the CLI's handle SIGINT,
    SIGTERM and SIGHUP: one exit path). RosArgumentError where rcl refuses ``args`` (a remap rule
    such as ``-r __ns:=robot``: a namespace starts with ``/``)."""
    from rclpy.signals import SignalHandlerOptions

    context = rclpy.Context()
    try:
        rclpy.init(args=args, context=context, signal_handler_options=SignalHandlerOptions.NO)
    except _rclpy.RCLError as exc:
        reason = _rcl_reason(exc).removeprefix("failed to initialize rcl: ").split(". Error:")[0]
        raise RosArgumentError(f"the ROS arguments were refused: {reason} (ROS 2's command-line arguments: "
                               "https://docs.ros.org/en/rolling/How-To-Guides/Node-arguments.html)") from None
    return context

