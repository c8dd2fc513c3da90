"""``open_source``: the depth source a spec names (folder, bag / MCAP, RealSense)."""

from __future__ import annotations

from pathlib import Path

from trackagent.data.sources.base import DepthSource, SourceError
from trackagent.data.sources.folder import DepthFolder
from trackagent.data.sources.realsense import RealSenseSource
from trackagent.data.sources.rosbag import RosbagSource

BAG_SUFFIXES = (".bag", ".mcap", ".db3")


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

        return RealSenseSource(text.partition(":")[2] or None, intrinsics=intrinsics)
    path = Path(text)
    if not path.exists():
        raise SourceError(f"source not found: {path} (give a depth-image folder, a .bag/.mcap/.db3 file, "
                          "a ROS 2 bag folder or realsense[:SERIAL])")
    if path.is_file() and path.suffix.lower() in BAG_SUFFIXES or (path / "metadata.yaml").is_file():

        return RosbagSource(path, depth_topic=depth_topic, info_topic=info_topic, intrinsics=intrinsics)
    if path.is_dir():

        return DepthFolder(path, intrinsics=intrinsics, depth_scale=depth_scale)
    raise SourceError(f"{path}: not a source (give a depth-image folder, a .bag/.mcap/.db3 file, a ROS 2 "
                      "bag folder or realsense[:SERIAL])")
