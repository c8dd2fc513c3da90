"""Depth from ROS 1 / ROS 2 bags and MCAP files, read with ``rosbags`` (pure Python, no ROS).

``sensor_msgs/Image`` depth (``16UC1`` / ``mono16`` millimetres, ``32FC1`` metres) with the
intrinsics of the matching ``sensor_msgs/CameraInfo`` (its ``k``); header stamps are kept.
rosbags: https://ernw.gitlab.io/rosbags/ (``AnyReader``, ``rosbag2.Writer``, typestores).
"""

from __future__ import annotations

from pathlib import Path
from typing import Iterator, Sequence

import numpy as np

from trackagent.data.frame import Frame
from trackagent.data.sources.base import SourceError, make_frame
from trackagent.data.sources.intrinsics import read_intrinsics
from trackagent.data.sources.ros_messages import (
    DEPTH_ENCODINGS,
    ENCODINGS,
    check_encoding,
    depth_of_image,
    image_units,
    k_of_info,
    stamp_of,
    stamp_parts,
)

__all__ = ["RosbagSource", "write_depth_bag"]

IMAGE = "sensor_msgs/msg/Image"
INFO = "sensor_msgs/msg/CameraInfo"


def bag_typestore(ros1: bool = False):
    from rosbags.typesys import (  # local: rosbags only for bag sources
        Stores,
        get_typestore,
    )

    return get_typestore(Stores.ROS1_NOETIC if ros1 else Stores.ROS2_HUMBLE)


def _reader_paths(path: Path) -> list[Path]:
    """What ``AnyReader`` opens: a ROS 2 bag folder for a ``.db3`` inside one, else the path."""
    if path.is_file() and path.suffix == ".db3" and (path.parent / "metadata.yaml").is_file():
        return [path.parent]
    return [path]


class RosbagSource:
    """Frames of one depth topic of a bag. Topics, encoding and intrinsics are checked when the
    source is opened, before any frame is tracked."""

    def __init__(self, path: str | Path, depth_topic: str | None = None, info_topic: str | None = None,
                 intrinsics: str | Path | None = None):
        self.path = Path(path)
        self._K_file = read_intrinsics(intrinsics) if intrinsics is not None else None
        reader = self._open()
        try:
            images = sorted({c.topic for c in reader.connections if c.msgtype == IMAGE})
            infos = [c for c in reader.connections if c.msgtype == INFO]
            self.depth_topic = self._pick_depth(reader, images, depth_topic)  # encoding checked
            self.info_topic = self._pick_info(infos, info_topic)
            self.count = sum(c.msgcount for c in reader.connections if c.topic == self.depth_topic)
            if self._K_file is None:
                info = next(self._messages(reader, [self.info_topic]), None)
                if info is None:
                    raise SourceError(f"{self.path}: CameraInfo topic {self.info_topic} has no messages; "
                                      "pass --intrinsics FILE")
        finally:
            reader.close()
        self.description = f"bag {self.path} topic {self.depth_topic} ({self.count} frames)"

    def _open(self):
        from rosbags.highlevel import AnyReader  # local: rosbags only for bag sources

        try:
            reader = AnyReader(_reader_paths(self.path), default_typestore=bag_typestore())
            reader.open()
        except Exception as exc:  # rosbags raises its own error types per format
            raise SourceError(f"{self.path}: not a readable ROS 1 / ROS 2 bag or MCAP file ({exc})") from None
        return reader

    def _first_encoding(self, reader, topic: str) -> str | None:
        """The encoding of a topic's first image (None when it has no messages)."""
        first = next(self._messages(reader, [topic]), None)
        return None if first is None else first[1].encoding

    def _pick_depth(self, reader, topics: list[str], wanted: str | None) -> str:
        """The depth topic: ``wanted``, else the first image topic with a depth encoding
        ("depth" in its name first); its encoding is checked here, before any tracking."""
        if wanted is not None:
            if wanted not in topics:
                raise SourceError(f"{self.path}: no sensor_msgs/Image topic {wanted!r}; its image topics are "
                                  f"{topics or 'none'} (use --depth-topic)")
            encoding = self._first_encoding(reader, wanted)
            if encoding is None:
                raise SourceError(f"{self.path}: topic {wanted} has no messages")
            check_encoding(encoding, wanted)
            return wanted
        if not topics:
            raise SourceError(f"{self.path}: no sensor_msgs/Image topic; record the depth image topic")
        encodings = {t: self._first_encoding(reader, t) for t in topics}
        depth = sorted((t for t, e in encodings.items() if e in ENCODINGS), key=lambda t: "depth" not in t.lower())
        if not depth:
            found = ", ".join(f"{t} ({e or 'no messages'})" for t, e in encodings.items())
            raise SourceError(f"{self.path}: no depth image topic (sensor_msgs/Image {DEPTH_ENCODINGS}); its image "
                              f"topics: {found}; record the depth stream")
        return depth[0]

    def _pick_info(self, infos, wanted: str | None) -> str | None:
        topics = sorted({c.topic for c in infos})
        if wanted is not None:
            if wanted not in topics:
                raise SourceError(f"{self.path}: no sensor_msgs/CameraInfo topic {wanted!r}; its CameraInfo "
                                  f"topics are {topics or 'none'} (use --info-topic, or --intrinsics FILE)")
            return wanted
        sibling = self.depth_topic.rsplit("/", 1)[0] + "/camera_info"
        if sibling in topics:
            return sibling
        if len(topics) == 1:
            return topics[0]
        if self._K_file is not None:
            return None
        if not topics:
            raise SourceError(f"{self.path}: no CameraInfo topic and no --intrinsics; pass --intrinsics FILE "
                              "(JSON with fx, fy, cx, cy) or record the camera_info topic")
        raise SourceError(f"{self.path}: several CameraInfo topics {topics}; pick one with --info-topic")

    @staticmethod
    def _messages(reader, topics):
        conns = [c for c in reader.connections if c.topic in topics]
        for con, _, raw in reader.messages(connections=conns):
            yield con.topic, reader.deserialize(raw, con.msgtype)

    def __len__(self) -> int:
        return self.count

    def __iter__(self) -> Iterator[Frame]:
        reader = self._open()
        try:
            K = self._K_file
            if K is None:  # the first CameraInfo, even when it was recorded after the first image
                K = k_of_info(next(self._messages(reader, [self.info_topic]))[1])
            topics = [self.depth_topic] + ([self.info_topic] if self.info_topic and self._K_file is None else [])
            index = 0
            for topic, msg in self._messages(reader, topics):
                if topic != self.depth_topic:
                    K = k_of_info(msg)
                    continue
                yield make_frame(index, depth_of_image(msg, topic), K, stamp=stamp_of(msg))
                index += 1
        finally:
            reader.close()

    def close(self) -> None:
        pass


def write_depth_bag(path: str | Path, depths_m: Sequence[np.ndarray], K: np.ndarray,
                    stamps: Sequence[float] | None = None, *, fmt: str = "mcap",
                    depth_topic: str = "/camera/depth/image_rect_raw",
                    info_topic: str = "/camera/depth/camera_info", encoding: str = "16UC1",
                    info: bool = True) -> Path:
    """Write depth images (metres) as ``sensor_msgs/Image`` + ``CameraInfo`` messages:
    ``fmt`` = ``mcap`` / ``sqlite3`` (a ROS 2 bag folder) or ``ros1`` (a ``.bag`` file).
    ``encoding`` 16UC1 (mm) or 32FC1 (m); ``info=False`` leaves CameraInfo out (tests)."""
    path = Path(path)
    ros1 = fmt == "ros1"
    ts = bag_typestore(ros1)
    T = ts.types
    Image, Info = T[IMAGE], T[INFO]
    Header, Time, Roi = T["std_msgs/msg/Header"], T["builtin_interfaces/msg/Time"], T["sensor_msgs/msg/RegionOfInterest"]
    K = np.asarray(K, dtype=np.float64)
    P = np.concatenate([K, np.zeros((3, 1))], axis=1)
    stamps = list(stamps) if stamps is not None else [i / 30.0 for i in range(len(depths_m))]

    def header(i: int, t: float):
        kw = {"seq": i} if ros1 else {}
        sec, nanosec = stamp_parts(t)
        return Header(**kw, stamp=Time(sec=sec, nanosec=nanosec), frame_id="camera_depth_optical_frame")

    def messages():
        for i, (d, t) in enumerate(zip(depths_m, stamps)):
            units = image_units(d, encoding)
            h, w = units.shape
            img = Image(header=header(i, t), height=h, width=w, encoding=encoding, is_bigendian=0,
                        step=w * units.itemsize, data=units.view(np.uint8).reshape(-1))
            nsec = int(round(t * 1e9))
            yield depth_topic, IMAGE, nsec, img
            if info:
                dist = {"D": np.zeros(5), "K": K.reshape(-1), "R": np.eye(3).reshape(-1), "P": P.reshape(-1)} if ros1 else \
                       {"d": np.zeros(5), "k": K.reshape(-1), "r": np.eye(3).reshape(-1), "p": P.reshape(-1)}
                yield info_topic, INFO, nsec, Info(header=header(i, t), height=h, width=w, distortion_model="plumb_bob",
                                                   **dist, binning_x=0, binning_y=0,
                                                   roi=Roi(x_offset=0, y_offset=0, height=0, width=0, do_rectify=False))

    if ros1:
        from rosbags.rosbag1 import Writer  # local: rosbags only for bag sources

        writer, serialize = Writer(path), ts.serialize_ros1
    else:
        from rosbags.rosbag2 import (  # local: rosbags only for bag sources
            StoragePlugin,
            Writer,
        )

        plugin = StoragePlugin.MCAP if fmt == "mcap" else StoragePlugin.SQLITE3
        writer, serialize = Writer(path, version=9, storage_plugin=plugin), ts.serialize_cdr
    with writer as w:
        conns = {}
        for topic, msgtype, nsec, msg in messages():
            if topic not in conns:
                conns[topic] = w.add_connection(topic, msgtype, typestore=ts)
            w.write(conns[topic], nsec, serialize(msg, msgtype))
    return path
