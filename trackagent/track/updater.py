"""The pose-updater contract of the tracking loop: what an updater gets per object
(``UpdateRequest``), what it returns (``UpdateResult``) and the ``PoseUpdater`` protocol."""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from typing import Protocol, Sequence

import numpy as np

from trackagent.data.objects import ObjectModel
from trackagent.track.tracing import IterationRecord

log = logging.getLogger("trackagent")


@dataclass(frozen=True, eq=False)
class UpdateRequest:
    """One object's input to a pose updater."""

    model: ObjectModel
    segment: np.ndarray
    """(N, 3) sampled observed points, camera frame, metres."""
    prev_segment: np.ndarray | None
    """(N, 3) the previous frame's segment (None after a (re)init)."""
    cam_from_model: np.ndarray
    """(4, 4) start pose of this frame."""
    reinit: bool
    """True when the start pose is a fresh (re)initialisation."""
    prev_dense: np.ndarray | None = None
    """(M, 6) the previous frame's observed points with their pixel-grid normals, camera frame
    (``geometry.depth_points_normals``): only for an updater whose ``dense_prev_points`` > 0
    (None after a (re)init, or when the updater does not ask)."""


@dataclass(frozen=True, eq=False)
class UpdateResult:
    """A pose updater's output for one object."""

    cam_from_model: np.ndarray
    """(4, 4) the refined pose, metres."""
    iterations: tuple[IterationRecord, ...] = ()
    """Per-iteration records (only when the updater traces iterations)."""
    info: dict = field(default_factory=dict)
    """Updater-specific diagnostics (ICP fitness, the agent's inlier fraction ...): shown by
    viewers and saved, never read by the loop."""
    inliers: np.ndarray | None = None
    """(N,) bool over the request's segment: the points the updater relied on."""
    step_size: float | None = None
    """The step the updater would still take after its last iteration (the agent: expected
    step size of its final action distributions, radians + normalised units summed over the
    six axes, ``trackagent.agent.actions.expected_step_size``); None when it has no such
    estimate (ICP). The ``auto`` reinit policy averages it: large means lost."""


class PoseUpdater(Protocol):
    """Refines the poses of all objects of a frame together. Everything the loop uses of an
    updater is declared here; a class may subclass this protocol explicitly to inherit the
    defaults below (no fixed input size, nothing to reset, no settings)."""

    name: str
    """The tracker name recorded with every result (``trackagent``, ``icp`` ...)."""
    points_per_segment: int | None = None
    """Observed points the updater takes per object (the agent's fixed input size): the loop
    samples exactly this many; None leaves it to ``TrackerConfig.points_per_segment``."""
    auto_step_max: float | None = None
    """The updater's own step threshold for plain ``auto`` (a calibrated checkpoint's); None: the
    policy's ``step_max``."""
    reports_step_size: bool = True
    """Whether its results carry ``UpdateResult.step_size``; False (ICP): the loop resolves an
    ``auto`` policy to its visibility part, the only part that can fire."""
    dense_prev_points: int = 0
    """Points of the previous frame's dense cloud with normals the updater takes
    (``UpdateRequest.prev_dense``); 0: none are computed."""

    def update(self, requests: Sequence[UpdateRequest]) -> list[UpdateResult]:
        """One result per request, in order."""
        ...

    def reset(self) -> None:
        """Forget per-sequence state (random streams, caches that depend on the sequence),
        so that a sequence's result does not depend on what was tracked before."""
        return None

    def config_dict(self) -> dict:
        """The updater's resolved settings, saved in ``config.json`` beside every result."""
        return {}
