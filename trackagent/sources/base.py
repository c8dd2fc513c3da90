"""The common shape of depth sources and ``open_source``, which picks one from a spec."""

from __future__ import annotations

from pathlib import Path
from typing import Iterator, Protocol

import numpy as np

from ..bop import CameraInfo, Frame

__all__ = ["SourceError", "DepthSource", "make_frame", "open_source"]

SOURCE_SCENE_ID = 0
"""The ``scene_id`` of every frame of a source that is not a BOP dataset (BOP results CSVs
written for it use this scene id)."""

BAG_SUFFIXES = (".bag", ".mcap", ".db3")


class SourceError(RuntimeError):
    """Bad source input (missing topic, encoding, intrinsics, image ...); the message names
    the problem and the fix."""


class DepthSource(Protocol):
    """Frames of one depth stream, in capture order."""

    description: str
    """One line naming the source (shown in progress bars and saved in ``config.json``)."""

    def __iter__(self) -> Iterator[Frame]: ...

    def close(self) -> None: ...


def make_frame(index: int, depth_m: np.ndarray, K: np.ndarray, stamp: float | None = None,
               color: np.ndarray | None = None, depth_scale_mm: float = 1.0) -> Frame:
    """A source's frame record: depth (H, W) metres (0 = no depth; non-finite values become
    0), (3, 3) intrinsics, ``im_id`` = ``index``."""
    depth = np.nan_to_num(np.asarray(depth_m, dtype=np.float32), nan=0.0, posinf=0.0, neginf=0.0)
    depth[depth < 0] = 0.0
    return Frame(scene_id=SOURCE_SCENE_ID, im_id=int(index),
                 camera=CameraInfo(K=np.asarray(K, dtype=np.float64), depth_scale=float(depth_scale_mm)),
                 depth=depth, stamp=stamp, color=color)


def open_source(spec: str | Path, *, intrinsics: str | Path | None = None, depth_scale: float | None = None,
                depth_topic: str | None = None, info_topic: str | None = None) -> DepthSource:
    """The source a spec names:

    - ``realsense`` / ``realsense:SERIAL``: a live RealSense camera; ``realsense:FILE.db3`` /
      ``FILE.bag`` plays a RealSense SDK recording through the same code;
    - a ``.bag`` (ROS 1), ``.mcap`` / ``.db3`` file or a ROS 2 bag folder (``metadata.yaml``);
    - a folder of depth images (``DIR/*.png|*.npy`` or ``DIR/depth/*``).

    ``intrinsics`` (a JSON file: fx, fy, cx, cy / a 3x3 K / a BOP scene_camera.json) overrides
    what a source carries and is required for a folder; ``depth_scale``: millimetres per depth
    unit of a folder's images (default 1); the topics select a bag's streams.
    """
    text = str(spec)
    if text == "realsense" or text.startswith("realsense:"):
        from .realsense import RealSenseSource

        return RealSenseSource(text.partition(":")[2] or None, intrinsics=intrinsics)
    path = Path(text)
    if not path.exists():
        raise SourceError(f"source not found: {path} (give a depth-image folder, a .bag/.mcap/.db3 file, "
                          "a ROS 2 bag folder or realsense[:SERIAL])")
    if path.is_file() and path.suffix.lower() in BAG_SUFFIXES or (path / "metadata.yaml").is_file():
        from .rosbag import RosbagSource

        return RosbagSource(path, depth_topic=depth_topic, info_topic=info_topic, intrinsics=intrinsics)
    if path.is_dir():
        from .folder import DepthFolder

        return DepthFolder(path, intrinsics=intrinsics, depth_scale=depth_scale)
    raise SourceError(f"{path}: not a source (give a depth-image folder, a .bag/.mcap/.db3 file, a ROS 2 "
                      "bag folder or realsense[:SERIAL])")
