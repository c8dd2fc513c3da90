"""Reinitialisation sources (which pose to reinit from): ``gt`` (benchmarks) and
``results:FILE`` (a BOP results CSV of any pose estimator), and the init poses of your own
objects. The policies (when to reinit) are ``trackagent.track.policies``, re-exported here.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from trackagent.data.bop import read_results_csv
from trackagent.data.frame import Frame
from trackagent.track.policies import (
    DEFAULT_AUTO,
    DEFAULT_AUTO_BUDGET,
    DEFAULT_LEARNED,
    DEFAULT_VISIBILITY,
    AutoTrigger,
    EveryN,
    LearnedTrigger,
    ReinitPolicy,
    VisibilityTrigger,
    parse_reinit_policy,
)

__all__ = ["DEFAULT_VISIBILITY", "DEFAULT_AUTO", "DEFAULT_AUTO_BUDGET", "DEFAULT_LEARNED", "ReinitPolicy", "EveryN", "VisibilityTrigger",
           "AutoTrigger", "LearnedTrigger", "parse_reinit_policy", "ReinitSource", "GtSource", "ResultsSource", "InitPoseSource",
           "parse_reinit_source"]


class ReinitSource:
    """Gives the pose to (re)initialise an object from, or None when it has none."""

    name = "source"
    missing_event = "no_reinit_pose"
    """The event recorded when a trigger fires and ``pose`` has nothing (the pose is held)."""

    def pose(self, frame: Frame, obj_id: int) -> np.ndarray | None:
        raise NotImplementedError

    def requested(self, obj_id: int) -> bool:
        """True when the source has a new pose for the object that should be applied now
        (an external estimator's; see ``InitPoseSource.set_pose``)."""
        return False


class GtSource(ReinitSource):
    """Ground truth of the frame (benchmarks)."""

    name = "gt"

    def pose(self, frame: Frame, obj_id: int) -> np.ndarray | None:
        for ann in frame.gt:
            if ann.obj_id == obj_id:
                return ann.cam_from_model
        return None


class ResultsSource(ReinitSource):
    """Poses of a BOP results CSV (highest score per scene, image and object)."""

    def __init__(self, path: str | Path):
        self.name = f"results:{path}"
        best: dict[tuple[int, int, int], tuple[float, np.ndarray]] = {}
        for row in read_results_csv(path):
            key = (row.scene_id, row.im_id, row.obj_id)
            if key not in best or row.score > best[key][0]:
                best[key] = (row.score, row.cam_from_model)
        self._poses = {k: v[1] for k, v in best.items()}

    def pose(self, frame: Frame, obj_id: int) -> np.ndarray | None:
        return self._poses.get((frame.scene_id, frame.im_id, obj_id))

    def check_covers(self, scene_id: int, im_id: int, obj_ids) -> None:
        """ValueError naming what the file holds unless it has a pose of every object in
        ``obj_ids`` at image ``im_id`` of scene ``scene_id`` (the first frame a run tracks)."""
        missing = [o for o in obj_ids if (scene_id, im_id, o) not in self._poses]
        if not missing:
            near = [o for o in obj_ids if np.linalg.norm(self._poses[(scene_id, im_id, o)][:3, 3]) < 0.05]
            if near and len(near) == len(list(obj_ids)):
                raise ValueError(f"--init {self.name}: every first-frame pose lies under 50 mm from the camera (objects "
                                 f"{near}): t in metres? a BOP results CSV gives t in mm")
            return
        if not self._poses:
            raise ValueError(f"--init {self.name}: the file holds no results rows; give a BOP results CSV "
                             "(scene_id,im_id,obj_id,score,R,t,time) with the first frame's poses")
        scenes = sorted({k[0] for k in self._poses})
        objs = sorted({k[2] for k in self._poses})
        images = sorted({k[1] for k in self._poses if k[0] == scene_id})
        small = max(float(np.linalg.norm(T[:3, 3])) for T in self._poses.values()) < 0.05
        hint = (" (its translations are all under 50 mm from the camera: t in metres? BOP gives t in mm)"
                if small else "")
        raise ValueError(f"--init {self.name}: no pose of object(s) {missing} in image {im_id} of scene {scene_id}, "
                         f"the first frame tracked; the file holds scenes {scenes[:8]}, objects {objs[:12]}"
                         + (f", images {images[0]}..{images[-1]} of scene {scene_id}" if images else "") + hint)


class InitPoseSource(ReinitSource):
    """Poses given by the user (``--init-pose``, the Python API's ``set_pose``) for sources
    without ground truth. The first frame initialises from them; a later trigger either
    re-reads them (``on_lost="init-pose"``) or holds the current pose and records ``lost``
    (``on_lost="hold"``, the default: the object has moved since the first frame)."""

    missing_event = "lost"

    def __init__(self, poses: dict[int, np.ndarray], on_lost: str = "hold", name: str = "init-pose"):
        if on_lost not in ("hold", "init-pose"):
            raise ValueError(f"on_lost must be 'hold' or 'init-pose', got {on_lost!r}")
        self.name = name
        self.on_lost = on_lost
        self._poses = {int(k): np.asarray(v, dtype=np.float64) for k, v in poses.items()}
        self._used: set[int] = set()
        self._pending: set[int] = set()

    @property
    def poses(self) -> dict[int, np.ndarray]:
        """The initial (or last given) pose of every object, by id."""
        return {k: v.copy() for k, v in self._poses.items()}

    def set_pose(self, obj_id: int, cam_from_model: np.ndarray) -> None:
        """Reinitialise ``obj_id`` from this pose at the next frame."""
        self._poses[int(obj_id)] = np.asarray(cam_from_model, dtype=np.float64)
        self._pending.add(int(obj_id))
        self._used.discard(int(obj_id))

    def requested(self, obj_id: int) -> bool:
        return obj_id in self._pending

    def pose(self, frame: Frame, obj_id: int) -> np.ndarray | None:
        self._pending.discard(obj_id)
        if obj_id not in self._poses or (obj_id in self._used and self.on_lost == "hold"):
            return None
        self._used.add(obj_id)
        return self._poses[obj_id].copy()


def parse_reinit_source(text: str) -> ReinitSource:
    """``gt`` or ``results:FILE``."""
    if text == "gt":
        return GtSource()
    if text.startswith("results:"):
        return ResultsSource(text.partition(":")[2])
    raise ValueError(f"bad reinit source {text!r}: use gt or results:FILE (a BOP results CSV)")
