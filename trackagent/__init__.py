"""TrackAgent toolkit: depth-only 6D object pose tracking.

The Python API (see ``trackagent.api``)::

    import trackagent
    tracker = trackagent.Tracker.from_checkpoint(models=["mesh.ply"], init_pose="init_pose.json")
    for frame in trackagent.sources.open("recording.mcap"):
        poses = tracker.step(frame)
"""

from . import sources
from .api import PoseEstimate, Tracker

__all__ = ["Tracker", "PoseEstimate", "sources"]
