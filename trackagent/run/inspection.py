"""Failure cases of a run: windows with large error, recorded events, reinits."""

from __future__ import annotations

import json
from dataclasses import dataclass, fields, replace
from pathlib import Path
from typing import Sequence

from trackagent.data.catalog import open_dataset
from trackagent.run.registry import make_updater
from trackagent.run.sequence import RunConfig, plan_sequence, run_plan
from trackagent.score.records import (
    RecordRow,
    RunError,
    record_windows,
    find_records,
    read_records,
    since_last_reinit,
)
from trackagent.track.loop import TrackerConfig

__all__ = ["FailureCase", "failure_cases", "replay_window"]


@dataclass(frozen=True)
class FailureCase:
    """A contiguous window of one object's track worth looking at."""

    obj_id: int
    scene_id: int
    kind: str
    """``error`` (ADD above threshold), an event name (``empty_segment`` ...) or ``reinit``."""
    start_index: int
    end_index: int
    start_im: int
    end_im: int
    detail: str


def failure_cases(rows: Sequence[RecordRow], add_threshold: float = 0.05) -> list[FailureCase]:
    """Failure cases sorted by object and start frame. ``add_threshold`` in metres."""
    cases: list[FailureCase] = []
    by_obj: dict[tuple[int, int], list[RecordRow]] = {}
    for r in rows:
        by_obj.setdefault((r.obj_id, r.scene_id), []).append(r)
    thr_mm = add_threshold * 1000
    for (oid, scene), mine in sorted(by_obj.items()):
        mine.sort(key=lambda r: r.index)
        for w in record_windows(mine, lambda r: r.add_mm > thr_mm):
            worst = max(r.add_mm for r in w)
            cases.append(FailureCase(oid, scene, "error", w[0].index, w[-1].index, w[0].im_id, w[-1].im_id,
                                     f"{len(w)} frames, max ADD {worst:.1f} mm"))
        for w in record_windows(mine, lambda r: r.event or ""):
            cases.append(FailureCase(oid, scene, w[0].event, w[0].index, w[-1].index, w[0].im_id,
                                     w[-1].im_id, f"{len(w)} frames"))
        for r in mine:
            if r.reinit and r.reinit_reason != "init":
                cases.append(FailureCase(oid, scene, "reinit", r.index, r.index, r.im_id, r.im_id,
                                         f"trigger {r.reinit_reason}, visibility {r.visibility:.2f}"))
    cases.sort(key=lambda c: (c.obj_id, c.scene_id, c.start_index, c.kind))
    return cases


def replay_spec(conf: dict, tracker: str | None = None) -> dict:
    """The settings of one tracker of a run's ``config.json`` (``track`` or ``eval``) as a
    flat dict: tracker, reinit, init, the TrackerConfig fields, updater (with checkpoint),
    dataset. RunError when ``tracker`` is not in the run."""

    if conf.get("kind") == "eval" or "resolved" in conf:
        resolved = conf.get("resolved", {})
        if not resolved:
            raise RunError("this eval directory predates recorded tracker settings; re-run the eval to replay it")
        name = tracker or (next(iter(resolved)) if len(resolved) == 1 else None)
        if name not in resolved:
            raise RunError(f"pass --tracker NAME, one of {', '.join(resolved)}")
        return {**resolved[name], "dataset": conf["dataset"], "objects": None}
    if tracker and tracker != conf.get("tracker"):
        raise RunError(f"this run tracked with {conf.get('tracker')}, not {tracker}")
    return conf


def replay_window(run_dir, case: FailureCase, margin: int = 5, tracer=None, trace_iterations=True,
                  tracker: str | None = None, plan_only: bool = False):
    """Re-run the tracker of a ``track`` or ``eval`` run over one failure window.

    The window is widened by ``margin`` frames each side; every object resumes from its
    saved estimate of the frame before the window (with its frames-since-reinit count), so
    the replay sees what the original run saw. Returns the new frame records; with
    ``plan_only``, a function that runs the (already validated) replay with a tracer, so a
    caller can check everything before opening a recording.
    """


    run_dir = Path(run_dir)
    base = run_dir.parent if run_dir.is_file() else run_dir
    cfg_path = base / "config.json"
    if not cfg_path.is_file():
        raise RunError(f"{cfg_path} is missing: --open replays runs written by `trackagent track --out` "
                       "or `trackagent eval --out`")
    try:
        conf = replay_spec(json.loads(cfg_path.read_text()), tracker)
    except ValueError as exc:
        raise RunError(f"{cfg_path} is not valid JSON ({exc})") from None
    rows = [r for r in read_records(find_records(run_dir, tracker)) if r.scene_id == case.scene_id]
    objects = tuple(conf["objects"]) if conf.get("objects") else tuple(sorted({r.obj_id for r in rows}))
    tc = TrackerConfig(**{f.name: conf[f.name] for f in fields(TrackerConfig) if f.name in conf})
    run_cfg = RunConfig(tracker=conf["tracker"], reinit=conf["reinit"], init=conf["init"],
                        frames="all", objects=objects, tracker_config=tc)
    first = max(0, case.start_index - margin)
    last = case.end_index + margin
    by_index = {}
    for r in rows:
        by_index.setdefault(r.index, r.im_id)
    window = [by_index[i] for i in sorted(by_index) if first <= i <= last]
    resume = {}
    if first > 0:
        for oid in run_cfg.objects:
            mine = sorted((r for r in rows if r.obj_id == oid), key=lambda r: r.index)
            prev = [r for r in mine if r.index == first - 1]
            if prev:
                resume[oid] = (prev[0].pose, since_last_reinit(mine, first - 1))
    checkpoint = (conf.get("updater") or {}).get("checkpoint")
    plan = plan_sequence(open_dataset(conf["dataset"]), case.scene_id, run_cfg,
                         updater=make_updater(conf["tracker"], trace_iterations=trace_iterations,
                                              checkpoint=checkpoint))
    have = set(plan.scene.im_ids)
    plan = replace(plan, frame_ids=[i for i in window if i in have])
    if plan_only:
        return lambda tr: run_plan(plan, tr, resume=resume).records
    return run_plan(plan, tracer, resume=resume).records
