"""``trackagent play``: publish a recorded depth source (a depth-image folder, a bag, a RealSense
recording: whatever ``track --source`` reads) as ROS 2 ``sensor_msgs/Image`` + ``CameraInfo``
topics at a steady rate, so that the node can be watched without a robot (and tested)."""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Callable

from rclpy.node import Node
from rclpy.qos import qos_profile_sensor_data
from sensor_msgs.msg import CameraInfo, Image

from trackagent.data.sources.ros_messages import stamp_parts
from trackagent.ros2.convert import header, image_message, info_message
from trackagent.ros2.names import CameraTopics, RosNameError, check_node_name
from trackagent.ros2.node import resolved_topics

__all__ = ["PlaySettings", "Player"]


@dataclass
class PlaySettings(CameraTopics):
    rate: float = 30.0
    """Frames per second."""
    frame_id: str = "camera_depth_optical_frame"
    encoding: str = "16UC1"
    start_stamp: float | None = None
    """Header stamp of the first frame, seconds (frame k: start + k / rate); None: the wall clock
    at the first frame (so that the node's latency reads as stamp -> pose)."""
    wait_subscribers: float = 10.0
    """Seconds to wait for a subscriber of the depth topic before the first frame (0: none)."""


class Player(Node):
    def __init__(self, settings: PlaySettings, node_name: str = "trackagent_play", context=None):
        if not settings.rate > 0:
            raise ValueError(f"--rate must be > 0 frames per second, got {settings.rate}")
        check_node_name(node_name)
        settings.check()
        super().__init__(node_name, context=context)
        self.s = settings
        try:  # the names as this node's namespace and remap rules resolve them
            resolved_topics(self, {"depth_topic": settings.depth_topic,
                                   "the CameraInfo topic": settings.resolved_info_topic()})
        except RosNameError:
            self.destroy_node()
            raise
        self.depth_pub = self.create_publisher(Image, settings.depth_topic, qos_profile_sensor_data)
        self.info_pub = self.create_publisher(CameraInfo, settings.resolved_info_topic(), qos_profile_sensor_data)
        self.published = 0

    def wait_for_subscriber(self) -> bool:
        """True once the depth topic has a subscriber (False after ``wait_subscribers`` seconds)."""
        deadline = time.monotonic() + self.s.wait_subscribers
        while self.depth_pub.get_subscription_count() == 0:
            if time.monotonic() > deadline:
                return False
            time.sleep(0.02)
        time.sleep(0.2)  # let the matched subscriber's reader settle (discovery is per endpoint)
        return True

    def prepare(self, frame) -> tuple[CameraInfo, Image]:
        """A frame's CameraInfo and Image messages (stamped when published)."""
        hdr = header(0.0, self.s.frame_id)
        h, w = frame.depth.shape
        return info_message(frame.K, w, h, hdr), image_message(frame.depth, hdr, self.s.encoding)

    def play(self, frames, preload: bool = True, on_frame: Callable[[int, float], None] | None = None) -> float:
        """Publish ``frames`` (``trackagent.data.frame.Frame``) paced at ``rate``; returns the
        seconds it took. ``preload``: decode and convert every frame first (a steady rate even
        where decoding an image takes longer than a period). A frame late by more than a period
        is sent at once (no catch-up burst beyond it)."""
        messages = [self.prepare(f) for f in frames] if preload else (self.prepare(f) for f in frames)
        period = 1.0 / self.s.rate
        t0 = time.monotonic()
        start = self.s.start_stamp if self.s.start_stamp is not None else time.time()
        for k, (info, image) in enumerate(messages):
            due = t0 + k * period
            delay = due - time.monotonic()
            if delay > 0:
                time.sleep(delay)
            stamp = start + k * period if self.s.start_stamp is not None else time.time()
            sec, nanosec = stamp_parts(stamp)
            for msg in (info, image):
                msg.header.stamp.sec, msg.header.stamp.nanosec = sec, nanosec
            self.info_pub.publish(info)
            self.depth_pub.publish(image)
            self.published += 1
            if on_frame is not None:
                on_frame(k, stamp)
        return time.monotonic() - t0
