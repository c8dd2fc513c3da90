"""Between arrays and rclpy messages: depth ``Image`` and ``CameraInfo`` (REP 118 depth, decoded by
``trackagent.data.sources.ros_messages``, the same code that reads bags), poses as
``PoseStamped`` / ``TransformStamped``, and the per-object ``DiagnosticStatus``. Message
definitions: https://docs.ros.org/en/rolling/p/sensor_msgs/, .../geometry_msgs/, .../diagnostic_msgs/."""

from __future__ import annotations

import numpy as np
from diagnostic_msgs.msg import DiagnosticStatus, KeyValue
from geometry_msgs.msg import PoseStamped, TransformStamped
from scipy.spatial.transform import Rotation
from sensor_msgs.msg import CameraInfo, Image
from std_msgs.msg import Header

from trackagent.data.sources.ros_messages import image_units, stamp_parts

__all__ = ["header", "image_message", "info_message", "pose_message", "transform_message", "matrix_of_pose",
           "status_message"]


def header(stamp: float, frame_id: str) -> Header:
    h = Header(frame_id=frame_id)
    h.stamp.sec, h.stamp.nanosec = stamp_parts(stamp)
    return h


def image_message(depth_m: np.ndarray, hdr: Header, encoding: str = "16UC1") -> Image:
    """A depth image (metres) as ``sensor_msgs/Image`` (16UC1 millimetres or 32FC1 metres)."""
    units = np.ascontiguousarray(image_units(depth_m, encoding))
    h, w = units.shape
    return Image(header=hdr, height=h, width=w, encoding=encoding, is_bigendian=0, step=w * units.itemsize,
                 data=units.tobytes())


def info_message(K: np.ndarray, width: int, height: int, hdr: Header) -> CameraInfo:
    """Pinhole intrinsics (no distortion: rectified depth) as ``sensor_msgs/CameraInfo``."""
    K = np.asarray(K, dtype=np.float64).reshape(3, 3)
    P = np.concatenate([K, np.zeros((3, 1))], axis=1)
    return CameraInfo(header=hdr, height=int(height), width=int(width), distortion_model="plumb_bob",
                      d=[0.0] * 5, k=K.reshape(-1).tolist(), r=np.eye(3).reshape(-1).tolist(), p=P.reshape(-1).tolist())


def _quat(T: np.ndarray) -> np.ndarray:
    return Rotation.from_matrix(np.asarray(T, dtype=np.float64)[:3, :3]).as_quat()  # x, y, z, w


def pose_message(T: np.ndarray, hdr: Header) -> PoseStamped:
    """A (4, 4) camera-from-model pose (metres) in ``hdr``'s frame."""
    msg = PoseStamped(header=hdr)
    p, q = msg.pose.position, msg.pose.orientation
    p.x, p.y, p.z = (float(v) for v in T[:3, 3])
    q.x, q.y, q.z, q.w = (float(v) for v in _quat(T))
    return msg


def transform_message(T: np.ndarray, hdr: Header, child_frame_id: str) -> TransformStamped:
    """The same pose as the transform ``hdr.frame_id`` -> ``child_frame_id`` (TF's convention:
    the child frame's pose in the parent frame)."""
    msg = TransformStamped(header=hdr, child_frame_id=child_frame_id)
    t, q = msg.transform.translation, msg.transform.rotation
    t.x, t.y, t.z = (float(v) for v in T[:3, 3])
    q.x, q.y, q.z, q.w = (float(v) for v in _quat(T))
    return msg


def matrix_of_pose(pose) -> np.ndarray:
    """(4, 4) of a ``geometry_msgs/Pose`` (a PoseStamped's ``pose``); ValueError for a zero or
    non-finite quaternion."""
    q = np.array([pose.orientation.x, pose.orientation.y, pose.orientation.z, pose.orientation.w], dtype=np.float64)
    t = np.array([pose.position.x, pose.position.y, pose.position.z], dtype=np.float64)
    if not (np.isfinite(q).all() and np.isfinite(t).all()) or np.linalg.norm(q) < 1e-9:
        raise ValueError(f"not a pose: position {t.tolist()}, orientation (x, y, z, w) {q.tolist()}")
    T = np.eye(4)
    T[:3, :3] = Rotation.from_quat(q / np.linalg.norm(q)).as_matrix()
    T[:3, 3] = t
    return T


LEVELS = {"tracking": DiagnosticStatus.OK, "held": DiagnosticStatus.WARN, "lost": DiagnosticStatus.ERROR,
          "waiting": DiagnosticStatus.WARN}


def status_message(name: str, state: str, message: str, hardware_id: str, values: dict) -> DiagnosticStatus:
    """``DiagnosticStatus``: level from ``state`` (tracking OK, held / waiting WARN, lost ERROR),
    ``values`` as key-value strings (None -> "")."""
    kv = [KeyValue(key=str(k), value="" if v is None else (f"{v:.6g}" if isinstance(v, float) else str(v)))
          for k, v in values.items()]
    return DiagnosticStatus(level=LEVELS[state], name=name, message=message, hardware_id=hardware_id, values=kv)
