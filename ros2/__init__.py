"""The ROS 2 adapter (``trackagent node``, ``trackagent play``): a node that tracks a depth topic
live and publishes poses, TF and a status per object, and a player that publishes a recorded
depth source as ROS 2 topics. Needs the extra: ``pip install "trackagent[ros2]"`` (rclpy and the
standard messages as PyPI wheels). The core never imports this package (import-linter)."""

from __future__ import annotations

import os

__all__ = ["RosUnavailableError", "require_ros", "localhost_discovery", "dds_profile"]

EXTRA_HINT = 'pip install "trackagent[ros2]"'


class RosUnavailableError(RuntimeError):
    """rclpy or a standard message package is missing (the message names the install)."""


def localhost_discovery(widen: bool = False) -> dict[str, str]:
    """Limit DDS discovery to this host (``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST`` and, for
    older distributions, ``ROS_LOCALHOST_ONLY=1``) unless the user set either variable or asked to
    widen it; returns what was set. Must run before ``rclpy.init``."""
    set_now: dict[str, str] = {}
    if widen or "ROS_AUTOMATIC_DISCOVERY_RANGE" in os.environ or "ROS_LOCALHOST_ONLY" in os.environ:
        return set_now
    for key, value in (("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST"), ("ROS_LOCALHOST_ONLY", "1")):
        os.environ[key] = value
        set_now[key] = value
    return set_now


def dds_profile(widen: bool = False) -> str | None:
    """Point Fast DDS at this package's profile (``fastdds_localhost.xml`` / ``fastdds_subnet.xml``:
    shared-memory segments large enough for depth images; the localhost one also binds UDP to
    127.0.0.1) unless the user set a profile file or chose another RMW; returns the file set
    (None: left as it was). Must run before ``rclpy.init``."""
    from pathlib import Path

    if any(k in os.environ for k in ("FASTDDS_DEFAULT_PROFILES_FILE", "FASTRTPS_DEFAULT_PROFILES_FILE")):
        return None
    if os.environ.get("RMW_IMPLEMENTATION", "rmw_fastrtps_cpp") != "rmw_fastrtps_cpp":
        return None
    path = str(Path(__file__).with_name(f"fastdds_{'subnet' if widen else 'localhost'}.xml"))
    os.environ["FASTDDS_DEFAULT_PROFILES_FILE"] = path
    return path


def require_ros() -> None:
    """RosUnavailableError naming the install when rclpy or a message package is missing."""
    missing = []
    for mod in ("rclpy", "sensor_msgs.msg", "geometry_msgs.msg", "std_srvs.srv", "diagnostic_msgs.msg"):
        try:
            __import__(mod)
        except ImportError:
            missing.append(mod.split(".")[0])
    if missing:
        raise RosUnavailableError(f"the ROS 2 node needs {', '.join(missing)}: {EXTRA_HINT} "
                                  "(or source a ROS 2 installation)")
