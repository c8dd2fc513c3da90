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


@dataclass(frozen=True, eq=False)
class UpdateResult:
    """A pose updater's output for one object."""

    cam_from_model: np.ndarray
    iterations: tuple[IterationRecord, ...] = ()
    info: dict = field(default_factory=dict)
    inliers: np.ndarray | None = None
    """(N,) bool over the request's segment: the points the updater relied on."""


class PoseUpdater(Protocol):
    """Refines the poses of all objects of a frame together."""

    name: str

    def update(self, requests: Sequence[UpdateRequest]) -> list[UpdateResult]: ...
