"""The Python API: track your own objects in your own code, one frame at a time.

    import trackagent

    tracker = trackagent.Tracker.from_checkpoint(models=["mesh.ply"], init_pose="init_pose.json")
    for frame in trackagent.sources.open("recording.mcap"):
        poses = tracker.step(frame)          # {obj_id: PoseEstimate}
        print(poses[1].cam_from_model)       # (4, 4) camera-from-model, metres

``Tracker`` wraps the tracking loop (``trackagent.track.loop.TrackingLoop``) as a stream: the CLI's
``trackagent track --source`` uses exactly this class.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterable, Mapping, Sequence, Union

import numpy as np

from trackagent.data.bop import ResultRow
from trackagent.data.frame import Frame, intrinsics_problem
from trackagent.data.objects import ObjectModel, load_mesh_object
from trackagent.data.sources import SourceError, make_frame, read_init_poses
from trackagent.data.sources.checks import check_setup
from trackagent.data.sources.poses import check_rigid
from trackagent.geometry import make_transform
from trackagent.render import Renderer
from trackagent.run.config import DEFAULT_TRACKER
from trackagent.run.registry import make_updater
from trackagent.runtime import DEFAULT_THREADS, set_threads
from trackagent.track.detector import load_detector
from trackagent.track.loop import TrackerConfig, TrackingLoop, light_record
from trackagent.track.plausibility import check_frame_depth, diagnose
from trackagent.track.policies import DEFAULT_LIVE, live_reinit_problem
from trackagent.track.reinit import (
    InitPoseSource,
    ReinitSource,
    ResultsSource,
    parse_reinit_policy,
    parse_reinit_source,
)
from trackagent.track.tracing import FrameRecord, ObjectFrameRecord, Tracer

__all__ = ["Tracker", "PoseEstimate", "load_models", "warm_up"]

ModelSpec = Union[str, Path, ObjectModel]
DEFAULT_REINIT = DEFAULT_LIVE
"""Triggers for a source without ground truth: visibility or (agent) step size, without the
budget of plain ``auto`` (a live object is flagged when it is lost, not once per 30 frames);
with the default ``on_lost="hold"`` a trigger holds the pose and records ``lost``."""


@dataclass(frozen=True, eq=False)
class PoseEstimate:
    """One object's result of one frame."""

    obj_id: int
    cam_from_model: np.ndarray = field(repr=False)
    """(4, 4) camera-from-model, metres (NaN before the object has a pose)."""
    visibility: float
    """Fraction of the rendered object consistent with the observed depth (NaN: not rendered)."""
    step_size: float | None
    """The agent's final step size (None for ICP): small when converged, large when lost."""
    event: str
    """``""`` or a recorded event: ``lost``, ``no_depth``, ``empty_segment``, ``no_reinit_pose`` ..."""
    reinit: bool
    reinit_reason: str
    scene_id: int
    im_id: int
    stamp: float | None
    p_lost: float | None = None
    """The loss detector's probability that the object is lost (None: the policy runs no detector)."""

    @classmethod
    def of(cls, frame: Frame, rec: ObjectFrameRecord) -> "PoseEstimate":
        step = rec.step_size
        return cls(rec.obj_id, rec.cam_from_model, float(rec.visibility), None if step is None else float(step),
                   rec.event, bool(rec.reinit), rec.reinit_reason, int(frame.scene_id), int(frame.im_id), frame.stamp,
                   None if rec.p_lost is None else float(rec.p_lost))

    def to_json(self) -> dict:
        """A JSON-ready dict (the CLI's ``--jsonl`` line)."""
        finite = lambda x: x if x is not None and np.isfinite(x) else None  # noqa: E731
        return {"im_id": self.im_id, "stamp": self.stamp, "obj_id": self.obj_id,
                "cam_from_model": [[finite(float(v)) for v in row] for row in self.cam_from_model],
                "visibility": finite(self.visibility), "step_size": finite(self.step_size),
                "event": self.event, "reinit": self.reinit, "reinit_reason": self.reinit_reason}


def load_models(models: Iterable[ModelSpec] | Mapping[int, ModelSpec], units: str = "mm") -> dict[int, ObjectModel]:
    """Objects by id from mesh paths (ids 1, 2, ... in order), ``{id: path}`` or ObjectModels;
    one path or ObjectModel alone is one object (id 1), not a sequence of characters."""
    if isinstance(models, (str, os.PathLike, ObjectModel)):
        models = [models]
    items = list(models.items()) if isinstance(models, Mapping) else list(enumerate(models, start=1))
    out: dict[int, ObjectModel] = {}
    for oid, m in items:
        if isinstance(oid, bool) or not isinstance(oid, (int, np.integer)):
            raise ValueError(f"models: the keys of a mapping are object ids (ints), got {oid!r}; or give a list "
                             "of mesh paths (ids 1, 2, ...)")
        if isinstance(m, ObjectModel):
            out[int(m.obj_id if not isinstance(models, Mapping) else oid)] = m
        else:
            out[int(oid)] = load_mesh_object(m, units, int(oid))
    if not out:
        raise ValueError("give at least one model")
    return out


def _init_source(obj_ids: Sequence[int], init_pose, init: str | None, on_lost: str) -> ReinitSource:
    if init_pose is not None and init is not None:
        raise ValueError("give init_pose or init, not both")
    if init is not None:
        return parse_reinit_source(init)
    if init_pose is None:
        return InitPoseSource({}, on_lost)
    if isinstance(init_pose, (str, Path)):

        return InitPoseSource(read_init_poses(init_pose, obj_ids), on_lost, name=f"init-pose:{init_pose}")

    if isinstance(init_pose, Mapping):
        poses = init_pose
    else:
        try:
            stacked = np.asarray(init_pose, dtype=np.float64)
        except (TypeError, ValueError):
            stacked = None
        if stacked is not None and stacked.ndim == 3:  # one 4x4 per model, in models order (as a .npy file)
            if stacked.shape[0] != len(obj_ids):
                raise ValueError(f"init_pose: {stacked.shape[0]} poses for {len(obj_ids)} model(s); give one 4x4 "
                                 "per model in models order, or {id: 4x4}")
            poses = dict(zip(obj_ids, stacked))
        else:
            poses = {obj_ids[0]: init_pose}
    ids = {}
    for k in poses:
        try:
            ids[k] = int(k)
        except (TypeError, ValueError):
            raise ValueError(f"init_pose: keys are object ids (ints), got {k!r}; the models' ids are "
                             f"{list(obj_ids)}") from None
    unknown = sorted(set(ids.values()) - set(obj_ids))
    if unknown:
        raise ValueError(f"init_pose: no model for object id(s) {unknown} (the models are {list(obj_ids)}); "
                         "ids are 1, 2, ... in models order unless models is {id: path}")
    return InitPoseSource({ids[k]: check_rigid(v, f"init pose of object {k}") for k, v in poses.items()}, on_lost)


WARM_UP_K = np.array([[600.0, 0.0, 319.5], [0.0, 600.0, 239.5], [0.0, 0.0, 1.0]])
"""Intrinsics of ``warm_up``'s rendered frame when none are given (640 x 480)."""


def warm_up(models: Mapping[int, ObjectModel], updater, K: np.ndarray | None = None, size: tuple[int, int] = (640, 480),
            config: TrackerConfig | None = None, frames: int = 2) -> None:
    """Pay a process's one-time costs of tracking (the updater's compiled kernels, the renderer's
    GL context, the objects' surface grids) on a rendered frame of ``models`` side by side 0.6 m
    in front of the camera, so that a live source's first frames are tracked at the usual rate
    (``trackagent node`` calls it before it subscribes). Build the ``Tracker`` afterwards: its
    session resets the updater. ``size``: (width, height) of ``K``'s image."""
    K = WARM_UP_K if K is None else np.asarray(K, dtype=np.float64)
    w, h = size
    ids = sorted(models)
    poses = {oid: make_transform(np.eye(3), [0.15 * (k - (len(ids) - 1) / 2), 0.0, 0.6]) for k, oid in enumerate(ids)}
    with Renderer(w, h) as r:
        for oid in ids:
            r.add_mesh(oid, models[oid].vertices, models[oid].faces)
        depth = r.render(K, [(oid, poses[oid]) for oid in ids]).depth
    loop = TrackingLoop(dict(models), updater, parse_reinit_policy("none"), InitPoseSource(poses, "hold"), config)
    session = loop.start(ids)
    for k in range(frames):
        session.step(make_frame(k, depth, K))
    session.close()


class Tracker:
    """Tracks objects frame by frame. ``step(frame)`` returns every object's ``PoseEstimate``.

    ``init_pose``: the first frame's poses (a file ``read_init_poses`` reads, a (4, 4) array for
    one object, or ``{obj_id: (4, 4)}`` of some of the models' ids); ``init``: ``results:FILE``
    (a BOP results CSV, also used for reinits) instead; neither: objects wait for ``set_pose``.
    ``reinit``: a reinit policy (``trackagent.track.reinit``; None means the default,
    ``DEFAULT_REINIT``); ``on_lost``: ``hold`` (keep tracking from the current pose,
    record ``lost``) or ``init-pose`` (re-read the initial poses) when a trigger fires;
    ``detector``: the loss detector file of a ``learned`` policy (default: the shipped one of
    the updater's tracker).
    """

    def __init__(self, models: Iterable[ModelSpec] | Mapping[int, ModelSpec], updater, *,
                 init_pose=None, init: str | None = None, reinit: str | None = DEFAULT_REINIT, on_lost: str = "hold",
                 config: TrackerConfig | None = None, tracer: Tracer | None = None, model_units: str = "mm",
                 keep_records: bool = True, detector: str | Path | None = None, force: bool = False):
        if isinstance(updater, (str, os.PathLike)) or not callable(getattr(updater, "update", None)):
            raise TypeError(f"Tracker(models, updater): the second argument is a pose updater, got {updater!r}; "
                            f"for a tracker by name (or a checkpoint file) use Tracker.from_checkpoint(models, "
                            f"checkpoint, tracker=...)")
        self.models = load_models(models, model_units)
        self.obj_ids = sorted(self.models)
        self.source = _init_source(self.obj_ids, init_pose, init, on_lost)
        policy = parse_reinit_policy(DEFAULT_REINIT if reinit is None else reinit)
        problem = live_reinit_problem(policy, on_lost, has_results=init is not None)
        if problem:
            raise ValueError(f"reinit={problem} (or on_lost='init-pose', init='results:FILE')")
        self.loop = TrackingLoop(self.models, updater, policy, self.source, config,
                                 detector=load_detector(detector, updater.name) if policy.uses_detector else None)
        self._session = self.loop.start(self.obj_ids, tracer)
        self.keep_records = keep_records
        self._checked = False
        self._closed = False
        self._camera: tuple[tuple[int, int], np.ndarray] | None = None
        """The first tracked frame's (height, width) and K: every later frame must have both."""
        self.force = force
        """Skip the plausibility checks of the first frame's depth against the initial poses and
        of each frame's depth units (``trackagent.track.plausibility``)."""
        self.records: list[FrameRecord] = []
        """The light records of every frame so far (``keep_records``), for saving a run."""

    @classmethod
    def from_checkpoint(cls, models: Iterable[ModelSpec] | Mapping[int, ModelSpec],
                        checkpoint: str | Path | None = None, *, tracker: str = DEFAULT_TRACKER,
                        trace_iterations: bool = False, threads: int | None = DEFAULT_THREADS,
                        **kwargs) -> "Tracker":
        """A tracker with an agent checkpoint (default: the shipped one of ``tracker``'s fusion
        variant), ``tracker="gn"`` (no checkpoint needed) or ``tracker="icp"``; other arguments as ``Tracker``.
        ``threads``: torch CPU threads of this process (the CLI's default, 1: with any other
        CPU job running, more threads were up to 8x slower here; None leaves torch's setting)."""
        if threads is not None:
            set_threads(threads)

        return cls(models, make_updater(tracker, trace_iterations=trace_iterations, checkpoint=checkpoint), **kwargs)

    def set_pose(self, obj_id: int, cam_from_model: np.ndarray) -> None:
        """Reinitialise ``obj_id`` from a pose of your own estimator at the next ``step``."""

        if not isinstance(self.source, InitPoseSource):
            raise ValueError("set_pose needs a tracker made with init_pose (or neither init_pose nor init)")
        if isinstance(obj_id, bool) or not isinstance(obj_id, (int, np.integer)):
            raise ValueError(f"set_pose: object ids are ints, got {obj_id!r}; this tracker's objects are "
                             f"{self.obj_ids}")
        obj_id = int(obj_id)
        if obj_id not in self.models:
            raise ValueError(f"set_pose: no object {obj_id} in this tracker; its objects are {self.obj_ids}")
        T = check_rigid(cam_from_model, f"set_pose object {obj_id}")
        if not T[2, 3] > 0:
            raise ValueError(f"set_pose object {obj_id}: the pose puts it behind the camera (z = {T[2, 3]:.3g} m): "
                             "give camera-from-model in metres, OpenCV camera (x right, y down, z forward)")
        self.source.set_pose(obj_id, T)

    def step(self, frame: Frame) -> dict[int, PoseEstimate]:
        """Track one frame; every object's estimate by id. The first frame is checked first
        (``check_setup``: intrinsics, depth scale, initial poses): SourceError explains."""
        if self._closed:
            raise RuntimeError("this Tracker is closed (its sequence ended): make a new one to track again")
        if not isinstance(frame, Frame):
            raise TypeError(f"Tracker.step takes a trackagent Frame, got {type(frame).__name__}: make one with "
                            "trackagent.sources.make_frame(index, depth_m, K) or read a source "
                            "(trackagent.sources.open)")
        size = frame.depth.shape[:2]
        if self._camera is None:  # a Frame checks its K when made; this catches one edited since
            problem = intrinsics_problem(frame.K)
            if problem:
                raise SourceError(f"frame {frame.im_id}: {problem}")
        else:  # later frames: the first frame's checked camera, compared (not checked again)
            first_size, first_K = self._camera
            if size != first_size:
                raise SourceError(f"frame {frame.im_id}: a {size[1]}x{size[0]} depth image after {first_size[1]}x"
                                  f"{first_size[0]} ones; one stream keeps one image size and camera (make a new "
                                  "Tracker for another camera)")
            if not np.allclose(frame.K, first_K, rtol=1e-6, atol=1e-9):
                raise SourceError(f"frame {frame.im_id}: its intrinsics K differ from the first frame's; one stream "
                                  "keeps one camera (make a new Tracker for another camera)")
        if not self._checked:
            check_setup(frame, self.source.poses if isinstance(self.source, InitPoseSource) else None)
            if isinstance(self.source, ResultsSource):
                try:
                    self.source.check_covers(frame.scene_id, frame.im_id, self.obj_ids)
                except ValueError as exc:
                    raise SourceError(str(exc)) from None
            if not self.force:
                self._check_initial(frame)
            self._checked = True
            self._camera = (size, np.array(frame.K, dtype=np.float64))  # set once the first frame passed its checks
        elif not self.force:
            problem = check_frame_depth(frame.depth, frame.im_id)
            if problem:
                raise SourceError(problem + " (--force / force=True goes on)")
        rec = self._session.step(frame)
        if self.keep_records:
            self.records.append(light_record(rec))
        return {o.obj_id: PoseEstimate.of(frame, o) for o in rec.objects}

    @staticmethod
    def result_rows(poses: dict[int, PoseEstimate], seconds: float = -1.0) -> list[ResultRow]:
        """BOP results rows of one step's estimates (objects with a pose)."""
        return [ResultRow(p.scene_id, p.im_id, oid, 1.0, p.cam_from_model, seconds)
                for oid, p in poses.items() if np.isfinite(p.cam_from_model).all()]

    def resolved_config(self) -> dict:
        return self.loop.resolved_config()

    def _check_initial(self, frame: Frame) -> None:
        """SourceError naming the likely cause when the first frame's depth does not look like
        the models at their initial poses (``track.plausibility.diagnose``)."""
        if isinstance(self.source, InitPoseSource):
            poses = self.source.poses
        elif isinstance(self.source, ResultsSource):
            poses = {oid: self.source.pose(frame, oid) for oid in self.obj_ids}
        else:
            return
        for oid, agreement in self.loop.depth_agreement(frame, poses).items():
            problem = diagnose(oid, agreement)
            if problem:
                raise SourceError(problem + " (--force / force=True goes on)")

    def close(self) -> None:
        """End the sequence (the tracer finishes its recording); ``step`` refuses afterwards."""
        if not self._closed:
            self._session.close()
        self._closed = True

    def __enter__(self) -> "Tracker":
        return self

    def __exit__(self, *exc) -> None:
        self.close()
