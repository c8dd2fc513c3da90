"""``open_source``: the depth source a spec names (folder, bag / MCAP, RealSense)."""

from __future__ import annotations

from pathlib import Path

from trackagent.data.sources.base import DepthSource, SourceError, SourceOptionError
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
    what a source carries; a folder without it needs its own ``intrinsics.json`` or BOP
    ``scene_camera.json``; ``depth_scale``: millimetres per depth unit of a folder's images
    (default: a BOP scene_camera.json's ``depth_scale``, else 1); the topics select a bag's
    streams. An option that does not apply to the source raises ``SourceOptionError`` (a bag's
    or a RealSense's depth carries its units: ``depth_scale`` is refused there, not ignored).
    """
    text = str(spec)
    if text == "realsense" or text.startswith("realsense:"):
        _only_for("a RealSense", depth_scale=depth_scale, depth_topic=depth_topic, info_topic=info_topic)
        return RealSenseSource(text.partition(":")[2] or None, intrinsics=intrinsics)
    path = Path(text)
    if not path.exists():
        raise SourceError(f"source not found: {path} (give a depth-image folder, a .bag/.mcap/.db3 file, "
                          "a ROS 2 bag folder or realsense[:SERIAL])")
    if path.is_file() and path.suffix.lower() in BAG_SUFFIXES or (path / "metadata.yaml").is_file():
        _only_for("a bag", depth_scale=depth_scale)
        return RosbagSource(path, depth_topic=depth_topic, info_topic=info_topic, intrinsics=intrinsics)
    if path.is_dir():
        _only_for("a depth-image folder", depth_topic=depth_topic, info_topic=info_topic)
        return DepthFolder(path, intrinsics=intrinsics, depth_scale=depth_scale)
    raise SourceError(f"{path}: not a source (give a depth-image folder, a .bag/.mcap/.db3 file, a ROS 2 "
                      "bag folder or realsense[:SERIAL])")



_UNITS = {"a bag": "a bag's Image encoding gives its depth units (16UC1 / mono16: millimetres, 32FC1: metres)",
          "a RealSense": "a RealSense reports its own depth scale"}


def _only_for(kind: str, **given) -> None:
    """SourceOptionError for the first of ``given`` (options that do not apply to ``kind``) that is set."""
    for name, value in given.items():
        if value is None:
            continue
        flag = "--" + name.replace("_", "-")
        if name == "depth_scale":
            raise SourceOptionError(flag, f"{_UNITS[kind]}; {flag} is for a depth-image folder only: drop it")
        raise SourceOptionError(flag, f"{flag} is for a bag source, not {kind}: drop it")
