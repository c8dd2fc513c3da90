"""Intel RealSense depth through ``pyrealsense2`` (the optional extra ``.[realsense]``): a live
camera (``realsense`` / ``realsense:SERIAL``) or an SDK recording: a ROS 1 ``.bag`` is played
back through the SDK's pipeline, a rosbag2 ``.db3`` (what SDK 2.59 records) is read directly from
its tables (every frame, no SDK needed; see ``read_db3_recording``).

Depth-stream intrinsics (``get_intrinsics``: fx, fy, ppx, ppy) and depth units
(``get_depth_scale``, metres per unit) come from the device or the recording. librealsense
Python API: https://intelrealsense.github.io/librealsense/python_docs/
"""

from __future__ import annotations

import io
import logging
import sqlite3
import time
from pathlib import Path
from typing import Iterator, Sequence

import numpy as np
from PIL import Image

from trackagent.data.frame import Frame
from trackagent.data.sources.base import SourceError, make_frame
from trackagent.data.sources.intrinsics import read_intrinsics
from trackagent.data.sources.rosbag import bag_typestore

__all__ = ["RealSenseSource", "frame_from_realsense", "write_realsense_recording"]

_RECORDING_SUFFIXES = (".db3", ".bag")
log = logging.getLogger("trackagent")


def _rs():
    try:
        import pyrealsense2 as rs  # local: optional extra [realsense]
    except ImportError:
        raise SourceError("RealSense support is an optional extra: pip install -e \".[realsense]\" "
                          "(installs pyrealsense2)") from None
    return rs


def _k_from_intrinsics(intr) -> np.ndarray:
    return np.array([[intr.fx, 0.0, intr.ppx], [0.0, intr.fy, intr.ppy], [0.0, 0.0, 1.0]])


def frame_from_realsense(index: int, depth_frame, units_m: float, K: np.ndarray) -> Frame:
    """A ``pyrealsense2.depth_frame`` as a tracker frame: depth (H, W) metres from the raw z16
    units, ``stamp`` from the frame's timestamp (ms -> s)."""
    raw = np.asanyarray(depth_frame.get_data())
    return make_frame(index, raw.astype(np.float32) * np.float32(units_m), K,
                      stamp=float(depth_frame.get_timestamp()) / 1000.0, depth_scale_mm=units_m * 1000.0)


def _metadata_fields(text: str) -> dict[str, str]:
    return dict(part.split("=", 1) for part in text.split(";") if "=" in part)


def read_db3_recording(path: str | Path) -> Iterator[tuple[np.ndarray, float, np.ndarray, float, int]]:
    """The depth frames of an SDK rosbag2 recording (``.db3``), read from its sqlite tables without
    the SDK: ``(z16 image, metres per unit, K, stamp in s, frame number)`` in recording order.

    Layout as SDK 2.59 writes it (librealsense's rosbag format, read back here with ``rosbags``
    for the CDR messages and Pillow for the images): ``.../Depth_0/image/data/compressedDepth``
    holds ``sensor_msgs/CompressedImage`` with a 12-byte compressedDepth header before a 16-bit
    PNG; ``.../image/camera_info`` the ``CameraInfo`` (K); ``.../image/metadata`` a
    ``key=value;`` string with the frame number and its timestamp (ms);
    ``.../option/Depth_Units/value`` the units. The SDK's ``pipeline`` playback of such a file
    dropped its last frame in 3 of 20 plays here; this reader returns every recorded frame."""
    ts = bag_typestore()
    con = sqlite3.connect(f"file:{Path(path)}?mode=ro", uri=True)
    try:
        topics = {name: (tid, typ) for tid, name, typ in con.execute("SELECT id, name, type FROM topics")}

        def messages(suffix: str):
            found = [(tid, typ) for name, (tid, typ) in topics.items() if name.endswith(suffix)]
            if not found:
                return {}
            tid, typ = found[0]
            rows = con.execute("SELECT timestamp, data FROM messages WHERE topic_id = ? ORDER BY timestamp", (tid,))
            return {t: ts.deserialize_cdr(bytes(data), typ) for t, data in rows}

        images = messages("/image/data/compressedDepth")
        if not images:
            raise SourceError(f"RealSense recording {path}: no depth images (compressedDepth) in it")
        infos, metas = messages("/image/camera_info"), messages("/image/metadata")
        units_msg = list(messages("/option/Depth_Units/value").values())
        units = float(units_msg[0].data) if units_msg else 0.001
        K = None
        for t, msg in images.items():
            if t in infos:
                K = np.asarray(infos[t].k, dtype=np.float64).reshape(3, 3)
            if K is None:
                raise SourceError(f"RealSense recording {path}: a depth image without camera_info")
            meta = _metadata_fields(metas[t].data) if t in metas else {}
            raw = np.asarray(Image.open(io.BytesIO(bytes(msg.data[12:]))), dtype=np.uint16)
            stamp_ms = float(meta.get("timestamp", msg.header.stamp.sec * 1e3 + msg.header.stamp.nanosec * 1e-6))
            yield raw, float(meta.get("depth_units", units)), K, stamp_ms / 1000.0, int(meta.get("Frame number", -1))
    finally:
        con.close()


class RealSenseSource:
    """Depth frames of a RealSense pipeline. ``target``: None (the first camera), a serial
    number, or a recording file. The device (or file) is opened and checked here, before any
    frame is tracked; frames are read as the iterator is consumed."""

    def __init__(self, target: str | None = None, intrinsics: str | Path | None = None, timeout_ms: int = 5000):
        self.timeout_ms = timeout_ms
        self._K_file = read_intrinsics(intrinsics) if intrinsics is not None else None
        self.recording = target is not None and (Path(target).suffix.lower() in _RECORDING_SUFFIXES
                                                 or Path(target).is_file())
        self._pipe, self._db3 = None, None
        if self.recording and Path(target).suffix.lower() == ".db3":
            if not Path(target).is_file():
                raise SourceError(f"RealSense recording not found: {target}")
            self._db3 = Path(target)
            self.description = f"RealSense recording {target}"
            return
        rs = self._rs = _rs()
        cfg = rs.config()
        if self.recording:
            if not Path(target).is_file():
                raise SourceError(f"RealSense recording not found: {target}")
            cfg.enable_device_from_file(str(target), repeat_playback=False)
            self.description = f"RealSense recording {target}"
        else:
            serials = [d.get_info(rs.camera_info.serial_number) for d in rs.context().query_devices()]
            if not serials:
                raise SourceError("no RealSense camera connected: plug one in (USB 3) or play a recording with "
                                  "--source realsense:FILE.db3")
            if target is not None and target not in serials:
                raise SourceError(f"no RealSense camera with serial {target}; connected: {', '.join(serials)}")
            if target is not None:
                cfg.enable_device(target)
            cfg.enable_stream(rs.stream.depth)
            self.description = f"RealSense camera {target or serials[0]} (live)"
        self._cfg = cfg

    def _start(self):
        rs = self._rs
        pipe = rs.pipeline()
        try:
            profile = pipe.start(self._cfg)
        except RuntimeError as exc:
            raise SourceError(f"{self.description}: cannot start the depth stream ({exc})") from None
        device = profile.get_device()
        if self.recording:
            device.as_playback().set_real_time(False)  # every recorded frame, as fast as tracked
        units = float(device.first_depth_sensor().get_depth_scale())
        intr = profile.get_stream(rs.stream.depth).as_video_stream_profile().get_intrinsics()
        K = self._K_file if self._K_file is not None else _k_from_intrinsics(intr)
        self._pipe = pipe
        return pipe, units, K

    def __iter__(self) -> Iterator[Frame]:
        if self._db3 is not None:
            for index, (raw, units, K, stamp, _) in enumerate(read_db3_recording(self._db3)):
                K = self._K_file if self._K_file is not None else K
                yield make_frame(index, raw.astype(np.float32) * np.float32(units), K, stamp=stamp,
                                 depth_scale_mm=units * 1000.0)
            return
        pipe, units, K = self._start()
        try:
            index, last = 0, None
            while True:
                ok, frames = pipe.try_wait_for_frames(self.timeout_ms)
                if not ok:
                    if self.recording:
                        return  # end of the recording
                    raise SourceError(f"{self.description}: no frame for {self.timeout_ms} ms; check the cable")
                depth = frames.get_depth_frame()
                if not depth:
                    continue
                number = depth.get_frame_number()
                if last is not None and number > last + 1:
                    log.warning("%s: %d frame(s) missing before frame number %d", self.description,
                                number - last - 1, number)
                last = number
                yield frame_from_realsense(index, depth, units, K)
                index += 1
        finally:
            self.close()

    def close(self) -> None:
        if self._pipe is not None:
            try:
                self._pipe.stop()
            except RuntimeError:
                pass
            self._pipe = None


def write_realsense_recording(path: str | Path, depths_m: Sequence[np.ndarray], K: np.ndarray,
                              units_m: float = 0.001, fps: int = 30) -> Path:
    """Record depth images (metres) with the SDK's ``software_device`` + ``recorder`` into an
    SDK recording (SDK 2.59 writes rosbag2 ``.db3``): a camera-free stand-in for tests and demos."""

    rs = _rs()
    path = Path(path)
    h, w = np.asarray(depths_m[0]).shape
    dev = rs.software_device()
    sensor = dev.add_sensor("Depth")
    intr = rs.intrinsics()
    intr.width, intr.height = w, h
    intr.fx, intr.fy, intr.ppx, intr.ppy = float(K[0, 0]), float(K[1, 1]), float(K[0, 2]), float(K[1, 2])
    intr.model, intr.coeffs = rs.distortion.none, [0.0] * 5
    vs = rs.video_stream()
    vs.type, vs.index, vs.uid, vs.width, vs.height, vs.fps, vs.bpp = rs.stream.depth, 0, 0, w, h, fps, 2
    vs.fmt, vs.intrinsics = rs.format.z16, intr
    profile = sensor.add_video_stream(vs)
    sensor.add_read_only_option(rs.option.depth_units, units_m)
    path.parent.mkdir(parents=True, exist_ok=True)
    recorder = rs.recorder(str(path), dev)
    queue = rs.frame_queue(len(depths_m) + 1)
    sensor.open(profile)
    sensor.start(queue)
    try:
        for i, d in enumerate(depths_m):
            units = np.clip(np.round(np.asarray(d) / units_m), 0, 65535).astype(np.uint16)
            f = rs.software_video_frame()
            f.pixels, f.stride, f.bpp = units, w * 2, 2
            f.timestamp, f.domain, f.frame_number = i * 1000.0 / fps, rs.timestamp_domain.hardware_clock, i
            f.profile = profile.as_video_stream_profile()
            sensor.on_video_frame(f)
            queue.wait_for_frame(2000)
            time.sleep(0.02)  # the recorder writes asynchronously
        time.sleep(0.5)  # let it write the last frames before the device closes
    finally:
        sensor.stop()
        sensor.close()
        del recorder
    return path
