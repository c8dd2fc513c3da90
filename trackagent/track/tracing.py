"""Tracing: the typed records the tracker returns, and the ``Tracer`` protocol.

The core never draws anything. It emits these records to a ``Tracer``; adapters in
``trackagent.viewers`` (Rerun) and the run-directory writer consume them.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Iterable, Protocol, runtime_checkable

import numpy as np

from trackagent.score.records import RecordRow
from trackagent.track.reinit import ReinitPolicy

__all__ = [
    "IterationRecord",
    "ObjectFrameRecord",
    "FrameRecord",
    "SequenceInfo",
    "Tracer",
    "NullTracer",
    "TracerList",
    "FrameCounter",
    "wants_id_images",
]


@dataclass(frozen=True, eq=False)
class IterationRecord:
    """One alignment iteration of one object (pose updaters that iterate report these)."""

    iteration: int
    cam_from_model: np.ndarray = field(repr=False)
    """(4, 4) estimate after this iteration, metres."""
    info: dict = field(default_factory=dict)
    """Updater-specific values (action, distributions, value ...)."""
    step_size: float | None = None
    """The updater's predicted step size after this iteration (None: it has none)."""


@dataclass(frozen=True, eq=False)
class ObjectFrameRecord:
    """What the tracker did for one object in one frame."""

    obj_id: int
    cam_from_model: np.ndarray = field(repr=False)
    """(4, 4) final estimate of this frame, metres."""
    cam_from_model_init: np.ndarray = field(repr=False)
    """(4, 4) pose the frame started from (previous estimate, or the reinit pose)."""
    cam_from_model_gt: np.ndarray | None = field(repr=False)
    """(4, 4) ground truth when the dataset has it."""
    visibility: float
    """Fraction of rendered object pixels whose observed depth is not more than tau in front
    of the rendered depth (NaN when the object renders to no pixel)."""
    n_points: int
    """Observed segment size before sampling."""
    reinit: bool
    reinit_reason: str = ""
    """``init``, ``every:N``, ``visibility`` ... empty when no reinit."""
    event: str = ""
    """Recorded anomaly: ``empty_segment`` (pose held), ``no_depth`` (the frame had no valid
    depth at all; pose held), ``nan_pose`` (update rejected), ``no_reinit_pose`` (source had
    no pose; held), ``lost`` (a reinit trigger fired on a source without ground truth and
    there was no pose to reinit from: the pose is held and tracking goes on from it;
    ``reinit_reason`` names the trigger)."""
    segment: np.ndarray | None = field(default=None, repr=False)
    """(N, 3) sampled observed points in the camera frame, metres."""
    segment_inliers: np.ndarray | None = field(default=None, repr=False)
    """(N,) bool, the points of ``segment`` the updater used (ICP correspondences, the
    agent's segmentation branch); None when the updater does not say."""
    prev_segment: np.ndarray | None = field(default=None, repr=False)
    """(M, 3) the previous frame's segment P_{t-1} (None after a (re)init)."""
    iterations: tuple[IterationRecord, ...] = ()
    info: dict = field(default_factory=dict)
    """Updater summary (e.g. ICP fitness and RMSE)."""
    step_size: float | None = None
    """The updater's final step size of this frame (``UpdateResult.step_size``)."""
    step_size_avg: float | None = None
    """Its mean over the reinit policy's window (over the frames since the last reinit until
    the window is full): what the ``auto`` policy compares with its threshold."""
    add_mm: float = math.nan
    """ADD error against the GT, mm, on ``score.metrics.evaluation_points`` of the model (NaN
    without GT, inf for a non-finite estimate): computed once here, read by the records
    table, the summaries and the viewer."""
    adi_mm: float = math.nan
    """ADI (ADD-S) error, mm, likewise."""
    signals: dict = field(default_factory=dict)
    """The loss detector's inputs after the update (``trackagent.score.quality.SIGNALS``; empty
    when the updater did not update the object)."""
    p_lost: float | None = None
    """The loss detector's probability that the object is lost after this frame (None without a detector)."""


@dataclass(frozen=True, eq=False)
class FrameRecord:
    """One tracked frame: all objects plus stage timings (milliseconds)."""

    scene_id: int
    im_id: int
    index: int
    """Position in the tracked frame sequence (0-based)."""
    objects: tuple[ObjectFrameRecord, ...]
    timings_ms: dict[str, float]
    """``render``, ``preprocess``, ``update``, ``total``."""
    seed: int = 0
    """The tracker seed (``TrackerConfig.seed``) the frame was tracked with."""
    rendered_ids: np.ndarray | None = field(default=None, repr=False)
    """(H, W) int16 object id rendered at each pixel under the start poses, 0 = none
    (the propagated masks). Built only for a tracer whose ``wants_id_images`` is true (a
    viewer) or with ``TrackerConfig.history_arrays``; None otherwise."""
    visible_ids: np.ndarray | None = field(default=None, repr=False)
    """(H, W) int16 object id where the rendered pixel counts as visible, 0 elsewhere (built
    when ``rendered_ids`` is)."""


@dataclass(frozen=True)
class SequenceInfo:
    """Static facts about a tracked sequence, sent once before its first frame."""

    scene_id: int
    tracker: str
    obj_ids: tuple[int, ...]
    width: int
    height: int
    config: dict
    """The resolved tracker configuration."""
    policy: ReinitPolicy | None = None
    """The reinit policy (viewers draw its thresholds)."""


@runtime_checkable
class Tracer(Protocol):
    """Receives the tracker's records as they are produced.

    A tracer may also have a ``wants_id_images`` attribute (optional, read once per
    sequence through ``wants_id_images(tracer)``): true asks the loop for the frames'
    instance-id images (``FrameRecord.rendered_ids`` / ``visible_ids``), which cost a few
    milliseconds per frame and only a viewer draws; without it, or false, they are None.
    """

    def start_sequence(self, info: SequenceInfo, models: dict) -> None: ...

    def log_frame(self, frame, record: FrameRecord) -> None: ...

    def end_sequence(self) -> None: ...


def wants_id_images(tracer) -> bool:
    """Whether ``tracer`` asks for the frames' instance-id images (its optional
    ``wants_id_images`` attribute; False when it has none)."""
    return bool(getattr(tracer, "wants_id_images", False))


class NullTracer:
    """A tracer that ignores everything (the default)."""

    wants_id_images = False

    def start_sequence(self, info: SequenceInfo, models: dict) -> None:
        pass

    def log_frame(self, frame, record: FrameRecord) -> None:
        pass

    def end_sequence(self) -> None:
        pass


class TracerList:
    """Fan records out to several tracers."""

    def __init__(self, tracers):
        self.tracers = list(tracers)

    @property
    def wants_id_images(self) -> bool:
        """True when any of the tracers asks for the id images."""
        return any(wants_id_images(t) for t in self.tracers)

    def start_sequence(self, info: SequenceInfo, models: dict) -> None:
        for t in self.tracers:
            t.start_sequence(info, models)

    def log_frame(self, frame, record: FrameRecord) -> None:
        for t in self.tracers:
            t.log_frame(frame, record)

    def end_sequence(self) -> None:
        for t in self.tracers:
            t.end_sequence()


class FrameCounter:
    """Calls ``callback(frames_so_far)`` after every frame (progress bars); ignores the records."""

    wants_id_images = False

    def __init__(self, callback):
        self.callback = callback
        self.n = 0

    def start_sequence(self, info: SequenceInfo, models: dict) -> None:
        pass

    def log_frame(self, frame, record: FrameRecord) -> None:
        self.n += 1
        self.callback(self.n)

    def end_sequence(self) -> None:
        pass


def rows_from_records(records: Iterable[FrameRecord]) -> list[RecordRow]:
    """Flatten frame records into records-table rows (errors as the loop computed them)."""
    rows = []
    for fr in records:
        t = fr.timings_ms
        for o in fr.objects:
            rows.append(RecordRow(fr.scene_id, fr.im_id, fr.index, o.obj_id, o.reinit,
                                  o.reinit_reason, o.event, o.visibility, o.n_points, o.add_mm, o.adi_mm,
                                  t["render"], t["preprocess"], t["update"], t["total"],
                                  o.cam_from_model, o.cam_from_model_gt,
                                  math.nan if o.step_size_avg is None else float(o.step_size_avg),
                                  dict(o.signals), math.nan if o.p_lost is None else float(o.p_lost),
                                  fr.seed))
    return rows
