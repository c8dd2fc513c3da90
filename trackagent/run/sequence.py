"""One sequence of a dataset: the run configuration, a checked plan, tracking it, and
tracking it into a run directory (streamed records, results, summary; resumable)."""

from __future__ import annotations

import json
import logging
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Callable, Sequence

import numpy as np

from trackagent.data.bop import (
    BopDataset,
    BopError,
    read_keyframe_file,
    write_results_csv,
)
from trackagent.data.objects import ObjectModel, ycbv_object
from trackagent.errors import EvalError
from trackagent.files import json_finite, json_default, write_json
from trackagent.run.config import FRAMES, RunConfig
from trackagent.run.registry import make_updater
from trackagent.run.rundir import (
    RecordsStream,
    read_config,
    recording_status,
    write_config,
)
from trackagent.runtime import file_sha256
from trackagent.score.records import (
    RecordRow,
    read_records,
    since_last_reinit,
    write_records,
)
from trackagent.score.summary import ms_per_frame, result_rows, summarise
from trackagent.track.detector import load_detector
from trackagent.track.loop import TrackerConfig, TrackingLoop
from trackagent.track.reinit import ResultsSource, parse_reinit_source
from trackagent.track.plausibility import DepthJumps, diagnose
from trackagent.track.tracing import (
    FrameCounter,
    NullTracer,
    TracerList,
    rows_from_records,
)

log = logging.getLogger("trackagent")


@dataclass
class TrackRun:
    """The outcome of tracking one sequence."""

    scene_id: int
    tracker: str
    records: list
    rows: list[RecordRow]
    config: dict
    ms_per_frame: float


def run_frame_ids(scene, cfg: RunConfig) -> list[int]:
    if cfg.frames not in FRAMES:
        raise EvalError(f"bad --frames {cfg.frames!r}: use {' or '.join(FRAMES)}")
    ids = scene.im_ids
    if cfg.frames == "keyframes":
        keys = None
        if cfg.keyframes_file:
            table = read_keyframe_file(cfg.keyframes_file)
            keys = table.get(scene.scene_id, table.get(-1))
            if keys is None:
                raise EvalError(f"{cfg.keyframes_file} lists no keyframes of scene {scene.scene_id}")
        else:
            keys = scene.keyframes
        if keys is None:
            raise EvalError(f"scene {scene.scene_id} of {scene.path.parent.parent} has no keyframes.json: "
                            "pass --frames all, or --keyframes FILE (the YCB-V toolbox keyframe list)")
        have = set(ids)
        missing = [i for i in keys if i not in have]
        if cfg.keyframes_file and missing:  # a list for another length of the scene: not a silent subset
            raise EvalError(f"{cfg.keyframes_file} lists {len(missing)} keyframe(s) of scene {scene.scene_id} that are "
                            f"not images of it ({', '.join(map(str, missing[:5]))}{', ...' if len(missing) > 5 else ''}; "
                            f"its images are {min(ids)}..{max(ids)}): give the keyframes of this scene")
        ids = [i for i in keys if i in have]
        if not ids:
            raise EvalError(f"none of the keyframes of scene {scene.scene_id} exist in {scene.path}")
    if cfg.max_frames:
        ids = ids[: cfg.max_frames]
    return ids


def _models(obj_ids: Sequence[int], extra: dict[int, ObjectModel] | None) -> dict[int, ObjectModel]:
    extra = extra or {}
    return {oid: extra[oid] if oid in extra else ycbv_object(oid) for oid in obj_ids}


@dataclass
class SequencePlan:
    """A validated tracking job: everything checked before the first frame is loaded."""

    dataset: BopDataset
    scene: object
    cfg: RunConfig
    frame_ids: list[int]
    obj_ids: list[int]
    tracker: TrackingLoop
    check_depth: bool = True
    """Check each frame's depth units against the frames before it (``DepthJumps``)."""


def plan_sequence(dataset: BopDataset, scene_id: int, cfg: RunConfig,
                  models: dict[int, ObjectModel] | None = None, updater=None,
                  renderer=None, check_depth: bool = True) -> SequencePlan:
    """Check the sequence, frames, objects and policies of a run; EvalError explains.
    ``check_depth``: the first frame's depth against the models rendered at its ground truth
    (``track.plausibility``: the dataset's depth_scale, its intrinsics, a --model's units)."""
    try:
        scene = dataset.scene(scene_id)
    except BopError as exc:
        raise EvalError(str(exc)) from None
    ids = run_frame_ids(scene, cfg)
    annotated = scene.obj_ids()
    obj_ids = list(cfg.objects) if cfg.objects else annotated
    unknown = [o for o in obj_ids if o not in annotated and not (models and o in models)]
    if unknown:
        raise EvalError(f"object id(s) {unknown} are not in scene {scene_id}; its objects are {annotated}")
    try:
        policy = cfg.policy
        source = parse_reinit_source(cfg.init)
        if isinstance(source, ResultsSource) and ids:  # a results CSV that matches nothing is refused
            source.check_covers(scene_id, ids[0], obj_ids)
    except (ValueError, BopError) as exc:
        raise EvalError(str(exc)) from None
    models = _models(obj_ids, models)
    detector = load_detector(cfg.detector, cfg.tracker) if policy.uses_detector else None
    tracker = TrackingLoop(models, updater or make_updater(cfg.tracker, checkpoint=cfg.checkpoint), policy, source,
                           cfg.tracker_config, renderer=renderer, detector=detector)
    if check_depth and ids:
        _check_first_frame(scene, ids[0], obj_ids, tracker)
    return SequencePlan(dataset, scene, cfg, ids, obj_ids, tracker, check_depth)


def _checked_frames(plan: SequencePlan):
    """The plan's frames, each checked for a jump of its depth units (EvalError)."""
    jumps = DepthJumps() if plan.check_depth else None
    for i in plan.frame_ids:
        frame = plan.scene.frame(i)
        problem = jumps and jumps.check(frame.depth, f"scene {plan.scene.scene_id} image {i}")
        if problem:
            raise EvalError(f"{problem}; `track --force` goes on")
        yield frame


def _check_first_frame(scene, im_id: int, obj_ids, tracker: TrackingLoop) -> None:
    """EvalError naming the likely cause when the first frame's depth does not look like the
    models rendered at its ground-truth poses (no ground truth: nothing to check)."""
    try:
        frame = scene.frame(im_id)
    except BopError as exc:
        raise EvalError(str(exc)) from None
    poses = {a.obj_id: a.cam_from_model for a in frame.gt if a.obj_id in obj_ids}
    for oid, agreement in tracker.depth_agreement(frame, poses).items():
        problem = diagnose(oid, agreement)
        if problem:
            raise EvalError(f"scene {scene.scene_id} image {im_id}, at the ground truth: {problem} (for a dataset: its "
                            "scene_camera.json depth_scale and cam_K; `track --force` goes on)")


def run_plan(plan: SequencePlan, tracer=None, resume=None, start_index: int = 0) -> TrackRun:
    """Track a planned sequence; returns records, rows and timing. ``resume`` and
    ``start_index``: see ``TrackingLoop.track``."""
    frames = _checked_frames(plan)
    records = plan.tracker.track(frames, plan.obj_ids, tracer or NullTracer(), resume=resume,
                                 start_index=start_index)
    rows = rows_from_records(records)
    ms = float(np.mean([r.timings_ms["total"] for r in records])) if records else float("nan")
    return TrackRun(plan.scene.scene_id, plan.cfg.tracker, records, rows, plan_config(plan), ms)


def tracker_settings(tracker: TrackingLoop) -> dict:
    """A tracker's resolved settings (points actually sampled, iterations, the checkpoint
    path and its SHA-256), as recorded in ``config.json``."""

    conf = tracker.resolved_config()
    ckpt = conf.get("updater", {}).get("checkpoint")
    if ckpt:
        conf["updater"] = {**conf["updater"], "checkpoint": str(Path(ckpt).resolve()),
                           "checkpoint_sha256": file_sha256(ckpt)}
    if conf.get("detector"):
        conf["detector_sha256"] = file_sha256(conf["detector"])
        conf["detector"] = str(Path(conf["detector"]).resolve())
    return conf


def plan_config(plan: SequencePlan) -> dict:
    """The resolved configuration of one planned sequence (``config.json`` of ``track``)."""
    return {**tracker_settings(plan.tracker), "dataset": str(plan.dataset.root.resolve()),
            "scene_id": plan.scene.scene_id, "frames": plan.cfg.frames,
            "max_frames": plan.cfg.max_frames, "objects": plan.obj_ids}


def track_sequence(dataset: BopDataset, scene_id: int, cfg: RunConfig, tracer=None,
                   models: dict[int, ObjectModel] | None = None, updater=None,
                   renderer=None) -> TrackRun:
    """Plan and track one sequence of a dataset with ``cfg``."""
    return run_plan(plan_sequence(dataset, scene_id, cfg, models, updater, renderer), tracer)


def run_config_from_dict(d: dict) -> RunConfig:
    """The ``RunConfig`` recorded (``asdict``) in a ``config.json``."""
    d = dict(d)
    tc = TrackerConfig(**d.pop("tracker_config", {}))
    if d.get("objects") is not None:
        d["objects"] = tuple(d["objects"])
    return RunConfig(**d, tracker_config=tc)


def settings_json(obj):
    """``obj`` as it reads back from a JSON file (tuples -> lists, NaN -> None ...)."""


    return json.loads(json.dumps(json_finite(obj), default=json_default))


def changed_settings(prev: dict, conf: dict, keys: Sequence[str]) -> list[str]:
    """Each setting under ``keys`` whose recorded value in ``prev`` differs from ``conf``'s, as a
    dotted path with both values (``eval.run.max_frames: 3 -> 4``)."""
    out: list[str] = []

    def walk(a, b, path: str) -> None:
        if isinstance(a, dict) and isinstance(b, dict):
            for k in sorted(set(a) | set(b), key=str):
                walk(a.get(k), b.get(k), f"{path}.{k}")
        elif a != b:
            out.append(f"{path}: {json.dumps(a)} -> {json.dumps(b)}")

    for k in keys:
        walk(prev.get(k), settings_json(conf.get(k)), k)
    return out


def _resume_state(rows: Sequence[RecordRow], obj_ids: Sequence[int]):
    """Complete frames of an interrupted run and each object's state after the last one."""

    by_index: dict[int, list[RecordRow]] = {}
    for r in rows:
        by_index.setdefault(r.index, []).append(r)
    done = [i for i in sorted(by_index) if len(by_index[i]) == len(obj_ids)]
    done = [i for k, i in enumerate(done) if i == k]  # a prefix of whole frames
    if not done:
        return [], None
    kept = [r for i in done for r in by_index[i]]
    state = {}
    for oid in obj_ids:
        mine = sorted((r for r in kept if r.obj_id == oid), key=lambda r: r.index)
        state[oid] = (mine[-1].pose, since_last_reinit(mine, done[-1]))
    return kept, state


def track_to_dir(plan: SequencePlan, out_dir: str | Path, tracer=None, resume: bool = False,
                 extra: dict | None = None, provenance: dict | None = None,
                 progress: Callable[[int, int], None] | None = None) -> dict:
    """Track a planned sequence into a run directory: ``records.csv`` (streamed, flushed
    every frame), then ``results.csv`` (BOP) and ``summary.json``; ``config.json`` holds the
    resolved settings and ``status`` (running / complete / interrupted / failed).

    ``resume`` continues an interrupted run after its last whole frame, every object from its
    recorded pose (the frames already tracked are kept as they are). ``progress(done,
    total)`` is called before the first frame (``done``: the frames a resumed run already
    has) and after every frame. Ctrl-C raises ``RunInterrupted``. Returns the summary
    (``summarise``), with ``ms_per_frame``.
    """

    out = Path(out_dir)
    conf = {"kind": "track", **plan_config(plan), "run": asdict(plan.cfg), **(extra or {}),
            "provenance": provenance or {}}
    state, start = None, 0
    path = out / "records.csv"
    if resume:
        prev = read_config(out) or {}
        keys = changed_settings(prev, conf, ("run", "updater", "dataset", "scene_id", "objects"))
        if keys:
            raise EvalError(f"--resume: the run in {out} was made with other settings ({'; '.join(keys[:4])}"
                            f"{f'; {len(keys) - 4} more' if len(keys) > 4 else ''}); "
                            "repeat its command, or pass --overwrite to start afresh")
        kept, state = _resume_state(read_records(path) if path.is_file() else [], plan.obj_ids)
        write_records(path, kept)
        start = len({r.index for r in kept})
        plan = replace(plan, frame_ids=plan.frame_ids[start:])
    out.mkdir(parents=True, exist_ok=True)
    write_config(out, conf, "running")
    stream = RecordsStream(path, append=start > 0)
    n_total = start + len(plan.frame_ids)
    counter = FrameCounter(lambda n: progress(start + n, n_total) if progress else None)
    if progress:
        progress(start, n_total)
    with recording_status(out, lambda: f"frame {start + counter.n}/{n_total} of scene {plan.scene.scene_id}"):
        try:
            run_plan(plan, TracerList([stream, counter] + ([tracer] if tracer else [])), resume=state,
                     start_index=start)
        finally:
            stream.close()
    rows = read_records(path)
    write_results_csv(out / "results.csv", result_rows(rows))
    name = plan.cfg.tracker
    summary = summarise({name: rows}, {name: ms_per_frame(rows)}, conf.get("dataset_arg", conf["dataset"]),
                        plan.cfg)
    write_json(out / "summary.json", summary)
    write_config(out, conf, "complete")
    return summary
