"""What a run did to its object-frames, and whether it tracked at all: the health line that
``track`` and ``eval`` print under their tables.

Every (frame, object) row of a records table has one outcome (``OUTCOMES``):

- ``updated``: a segment reached the updater and a finite pose came back;
- ``empty``: too few depth points inside the propagated mask (the pose is held);
- ``no_depth``: the frame had no valid depth (held);
- ``nan``: the updater returned a non-finite pose (held);
- ``lost``: a reinit trigger fired and no pose could be taken (live sources: held);
- ``no_pose``: the object has no pose (never initialised, or a reinit found no pose to take).

Two counts overlap them: ``reinit`` (a pose was re-taken from the reinit source, the initial
poses aside) and ``judged_lost`` (the pose fails the free-space test ``judged_lost``: more than
``LOST_FRONT`` of the model's surface points that project onto valid depth lie over 2 cm in front
of it, where the sensor would have seen the object — ``score.quality``'s ``proj_front`` signal).

A run *tracked nothing* when no object-frame was updated, or when no update moved a pose (every
updated pose equal to the one before it, reinits aside): its numbers then come from the
initial and reinit poses alone, whatever its table says. ``problems`` names these cases.
"""

from __future__ import annotations

import math
from collections import Counter
from dataclasses import dataclass, field
from typing import Iterable

import numpy as np

from trackagent.score.records import RecordRow

__all__ = ["OUTCOMES", "LOST_FRONT", "Health", "health", "outcome", "judged_lost"]

OUTCOMES = ("updated", "empty", "no_depth", "nan", "lost", "no_pose")

LOST_FRONT = 0.15
"""An updated pose is judged lost when more than this fraction of the model's projecting surface
points lie in front of the observed depth (``proj_front``). Chosen on training rollouts
(``benchmarks/health_calibration.py`` on synthetic training scenes 1-6, ref / trackagent / icp,
every:30): 3 % of the tracked object-frames and 74 % of the lost ones (ADI over 10 % of the
diameter) are judged lost there; its precision and recall on the replica of the test videos are
in docs/results.md ("The health line")."""

_EVENT_OUTCOME = {"empty_segment": "empty", "no_depth": "no_depth", "nan_pose": "nan", "lost": "lost",
                  "no_reinit_pose": "no_pose"}


def outcome(row: RecordRow) -> str:
    """The row's outcome (``OUTCOMES``)."""
    if row.event in _EVENT_OUTCOME:
        return _EVENT_OUTCOME[row.event]
    if not np.isfinite(row.pose).all():
        return "no_pose"
    return "updated"


def judged_lost(row: RecordRow) -> bool:
    """Whether an updated row's pose fails the free-space test (False without the signal)."""
    front = row.signals.get("proj_front", math.nan) if row.signals else math.nan
    return bool(math.isfinite(front) and front > LOST_FRONT)


@dataclass(frozen=True)
class Health:
    """The outcome counts of a set of rows (one tracker's), and what they imply."""

    object_frames: int
    counts: dict = field(default_factory=dict)
    """Outcome -> object-frames (every name of ``OUTCOMES``)."""
    reinit: int = 0
    judged_lost: int = 0
    moved: int = 0
    """Updated object-frames whose pose differs from the row before it (same track), reinits aside."""
    comparable: int = 0
    """Updated object-frames, reinits aside, that have a posed row before them (``moved`` of these)."""

    def line(self) -> str:
        """One line: ``N object-frames: U updated, E empty, ...`` (zero counts left out)."""
        c = self.counts
        parts = [f"{c['updated']} updated"]
        parts += [f"{c[k]} {name}" for k, name in (("empty", "held (empty segment)"), ("no_depth", "held (no depth)"),
                                                   ("nan", "held (NaN pose)"), ("lost", "lost (trigger, no pose)"),
                                                   ("no_pose", "without a pose")) if c[k]]
        parts.append(f"{self.reinit} re-initialised")
        parts.append(f"{self.judged_lost} judged lost (proj_front > {LOST_FRONT:g})")
        return f"{self.object_frames} object-frames: " + ", ".join(parts)

    def problems(self) -> list[str]:
        """Why the run's numbers do not show tracking (empty: it tracked)."""
        c = self.counts
        if not self.object_frames:
            return ["no object-frame was tracked"]
        if c["no_pose"] == self.object_frames:
            return ["no object-frame has a pose (every pose NaN): check the initial poses (--init)"]
        if not c["updated"]:
            held = ", ".join(f"{c[k]} {k}" for k in OUTCOMES if c[k])
            return [f"no object-frame was updated ({held}): the numbers are the initial and reinit poses'; "
                    "check the depth scale, the masks (--mask-scale) and the initial poses"]
        if self.comparable and not self.moved:
            return [f"no update moved a pose ({c['updated']} updated object-frames, every pose as it started): "
                    "the numbers are the initial and reinit poses'; check --points and the depth"]
        return []


def health(rows: Iterable[RecordRow]) -> Health:
    """The ``Health`` of ``rows`` (any order; tracks are (scene, object, seed), ordered by index)."""
    rows = list(rows)
    counts = Counter(outcome(r) for r in rows)
    tracks: dict[tuple, list[RecordRow]] = {}
    for r in rows:
        tracks.setdefault((r.scene_id, r.obj_id, r.seed), []).append(r)
    moved = comparable = 0
    for track in tracks.values():
        track.sort(key=lambda r: r.index)
        for prev, r in zip(track, track[1:]):
            if outcome(r) == "updated" and not r.reinit and np.isfinite(prev.pose).all():
                comparable += 1
                moved += not np.array_equal(r.pose, prev.pose)
    return Health(object_frames=len(rows), counts={k: counts.get(k, 0) for k in OUTCOMES},
                  reinit=sum(r.reinit and r.reinit_reason != "init" for r in rows),
                  judged_lost=sum(outcome(r) == "updated" and judged_lost(r) for r in rows), moved=moved,
                  comparable=comparable)
