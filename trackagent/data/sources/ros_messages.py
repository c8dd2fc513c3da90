"""ROS depth messages as arrays, for bags (``rosbags`` message objects) and live topics (``rclpy``
message objects) alike: the fields are read by name, so one decoding serves both.

``sensor_msgs/Image`` depth follows REP 118 (https://ros.org/reps/rep-0118.html): ``16UC1`` /
``mono16`` in millimetres, ``32FC1`` in metres, 0 or NaN for no depth.
"""

from __future__ import annotations

import math

import numpy as np

from trackagent.data.sources.base import SourceError, depth_units

__all__ = ["ENCODINGS", "DEPTH_ENCODINGS", "check_encoding", "depth_of_image", "image_units", "k_of_info",
           "stamp_of", "stamp_parts"]

ENCODINGS = {"16UC1": (np.uint16, 0.001), "mono16": (np.uint16, 0.001), "32FC1": (np.float32, 1.0)}
"""Depth encodings read: dtype and metres per unit (REP 118: 16-bit mm or 32-bit float m)."""
DEPTH_ENCODINGS = "16UC1 / mono16 (millimetres) or 32FC1 (metres)"


def check_encoding(encoding: str, topic: str) -> None:
    if encoding not in ENCODINGS:
        raise SourceError(f"topic {topic}: unsupported image encoding {encoding!r}; depth must be "
                          f"{DEPTH_ENCODINGS}; pick the depth topic with --depth-topic")


def depth_of_image(msg, topic: str) -> np.ndarray:
    """(H, W) float32 metres of a depth ``Image`` message (rows padded to ``step`` allowed, either
    byte order); SourceError for unsupported encodings or a short ``data``."""
    check_encoding(msg.encoding, topic)
    dtype, scale = ENCODINGS[msg.encoding]
    dt = np.dtype(dtype).newbyteorder(">" if msg.is_bigendian else "<")
    data = msg.data
    raw = np.frombuffer(data if isinstance(data, (bytes, bytearray, memoryview)) else
                        np.asarray(data, dtype=np.uint8).tobytes(), dtype=np.uint8)
    h, w, step = int(msg.height), int(msg.width), int(msg.step)
    if step < w * dt.itemsize or raw.size < h * step:
        raise SourceError(f"topic {topic}: image data holds {raw.size} bytes, {h} rows of step {step} need "
                          f"{h * step} (a {w}x{h} {msg.encoding} image); the publisher's message is malformed")
    rows = raw[: h * step].reshape(h, step)[:, : w * dt.itemsize]
    return np.ascontiguousarray(rows).view(dt).reshape(h, w).astype(np.float32) * np.float32(scale)


def image_units(depth_m: np.ndarray, encoding: str = "16UC1") -> np.ndarray:
    """The pixel values of a depth image (metres) in ``encoding``: 16UC1 rounded millimetres
    (0 where there is no depth or it does not fit 16 bits), 32FC1 metres."""
    if encoding not in ENCODINGS:
        raise ValueError(f"encoding must be one of {sorted(ENCODINGS)}, got {encoding!r}")
    if ENCODINGS[encoding][0] == np.uint16:
        return depth_units(depth_m)
    return np.nan_to_num(np.asarray(depth_m, dtype=np.float64), nan=0.0, posinf=0.0, neginf=0.0).astype(np.float32)


def k_of_info(info) -> np.ndarray:
    """(3, 3) intrinsics of a CameraInfo message (ROS 2 ``k``, ROS 1 ``K``)."""
    k = info.k if hasattr(info, "k") else info.K
    return np.asarray(k, dtype=np.float64).reshape(3, 3)


def stamp_of(msg) -> float:
    """A message's header stamp in seconds."""
    return float(msg.header.stamp.sec) + 1e-9 * float(msg.header.stamp.nanosec)


MAX_STAMP_S = 2**31 - 1
"""The largest stamp a ROS 2 header holds, seconds (``builtin_interfaces/Time.sec`` is int32)."""


def stamp_parts(t: float) -> tuple[int, int]:
    """(sec, nanosec) of a stamp in seconds, nanoseconds rounded (``stamp_of`` inverts it to 1 ns);
    ValueError outside ``builtin_interfaces/Time`` (``int32 sec``: 0 .. ``MAX_STAMP_S``, not
    wrapped around)."""
    if not (math.isfinite(float(t)) and 0 <= float(t) <= MAX_STAMP_S):
        raise ValueError(f"stamp {t!r} s: a ROS stamp is 0 .. {MAX_STAMP_S} s (int32 seconds)")
    ns = int(round(float(t) * 1e9))
    return ns // 1_000_000_000, ns % 1_000_000_000
