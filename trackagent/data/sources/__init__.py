"""Depth sources: where a user's frames come from when they are not a BOP dataset.

Every source is an iterable of ``trackagent.data.frame.Frame`` records (depth in metres, intrinsics,
``scene_id`` 0, ``im_id`` = the frame's 0-based index in the source, the capture ``stamp``
when the source has one, no ground truth), exactly what the tracker already consumes:

- a folder of depth images (``folder.DepthFolder``): 16-bit PNG or ``.npy``, name order;
- a ROS 1 / ROS 2 bag or an MCAP file (``rosbag.RosbagSource``, read with ``rosbags``);
- a RealSense camera, live or a recording (``realsense.RealSenseSource``, ``pyrealsense2``).

``open(spec)`` picks the source from the spec's form; ``SourceError`` explains bad input in
one line that names the problem and the fix.
"""

from trackagent.data.sources.base import DepthSource, SourceError, SourceOptionError, make_frame
from trackagent.data.sources.open import open_source
from trackagent.data.sources.intrinsics import read_intrinsics
from trackagent.data.sources.poses import read_init_poses

open = open_source  # noqa: A001 - ``trackagent.sources.open("recording.mcap")`` reads naturally

__all__ = ["DepthSource", "SourceError", "SourceOptionError", "make_frame", "open", "open_source",
           "read_intrinsics", "read_init_poses"]
