"""Run trackers over datasets: sequence selection, tracking runs, result files and tables.

Protocol (DESIGN.md, after PoseCNN / ICG on YCB-V): ADD and ADI AUC on (0, 0.1 m] for every
object; "All frames" pools every (frame, object) sample; (re)initialised from GT unless
stated; the keyframe protocol tracks only the official keyframes (gaps of 3-9 frames).
"""

from __future__ import annotations

import logging
import os
import re
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Callable, Sequence

import numpy as np

from .bop import BopDataset, BopError, ResultRow, read_keyframe_file, write_results_csv
from .metrics import ADDS_SYMMETRIC_IDS, EVAL_POINTS, add_s_errors, auc, vocap_auc
from .objects import ObjectModel, ycbv_object
from .reinit import parse_reinit_policy, parse_reinit_source
from .runs import RecordRow, rows_from_records, write_json, write_records
from .tracing import FrameCounter, NullTracer, TracerList
from .tracker import Tracker, TrackerConfig

__all__ = [
    "DATASET_NAMES", "data_root", "resolve_dataset", "parse_scene", "parse_ids",
    "make_updater", "TRACKERS", "AGENT_TRACKERS", "RunConfig", "TrackRun", "SequencePlan", "plan_sequence",
    "run_plan", "track_sequence", "save_run", "track_to_dir", "result_rows", "ms_per_frame", "EvalConfig",
    "evaluate", "check_evaluation", "write_evaluation", "summarise", "table_markdown", "EvalError",
    "plan_config", "tracker_settings", "run_config_from_dict", "eval_config_from_dict",
]

log = logging.getLogger("trackagent")

DATASET_NAMES = ("ycbv-synth", "ycbv-replica", "ycbv")
"""Dataset names resolved as folders of the data root; anything else is a path."""


class EvalError(RuntimeError):
    """Bad evaluation input (unknown sequence, object, tracker ...); message names the fix."""


def data_root() -> Path:
    """Where named datasets live: ``$TRACKAGENT_DATA`` or ``./data``."""
    return Path(os.environ.get("TRACKAGENT_DATA", "data"))


def resolve_dataset(name_or_path: str) -> Path:
    """A dataset name (``ycbv-synth``, ``ycbv-replica``, ``ycbv``) or a path -> its root."""
    if name_or_path in DATASET_NAMES:
        return data_root() / name_or_path
    return Path(name_or_path)


def parse_scene(text: str) -> int:
    """``48``, ``seq48``, ``000048`` -> 48."""
    m = re.fullmatch(r"(?:seq)?0*(\d+)", text.strip().lower())
    if not m:
        raise EvalError(f"bad sequence {text!r}: use e.g. 48, seq48 or 000048")
    return int(m.group(1))


def parse_ids(text: str) -> list[int]:
    """``48-53`` / ``1,5,7`` / ``48-50,52`` -> sorted ids."""
    out: set[int] = set()
    for part in text.split(","):
        part = part.strip()
        if not part:
            continue
        a, sep, b = part.partition("-")
        try:
            lo = parse_scene(a)
            hi = parse_scene(b) if sep else lo
        except EvalError:
            raise EvalError(f"bad id list {text!r}: use e.g. 48-59 or 1,5,7") from None
        if hi < lo:
            raise EvalError(f"bad id range {part!r}: the end is smaller than the start")
        out.update(range(lo, hi + 1))
    if not out:
        raise EvalError(f"empty id list {text!r}")
    return sorted(out)


AGENT_TRACKERS = {"trackagent": "hybrid", "reg": "reg", "ref": "ref", "early": "early", "late": "late"}
"""Agent trackers and their fusion variant (``trackagent`` is the paper's hybrid)."""
TRACKERS = (*AGENT_TRACKERS, "icp")


def make_updater(name: str, trace_iterations: bool = False, checkpoint: str | Path | None = None,
                 device: str = "cpu"):
    """The pose updater called ``name`` (see ``TRACKERS``); ``trace_iterations`` makes it
    record every alignment iteration (for the viewer's iteration level). Agent trackers load
    ``checkpoint`` (default: the shipped ``data/checkpoints/trackagent_<fusion>.pt``)."""
    if name == "icp":
        from .baselines import IcpConfig, IcpUpdater

        return IcpUpdater(IcpConfig(trace_iterations=trace_iterations))
    if name in AGENT_TRACKERS:
        from .agent.checkpoint import CheckpointError
        from .agent.updater import AgentUpdater, default_checkpoint

        fusion = AGENT_TRACKERS[name]
        path = Path(checkpoint) if checkpoint else default_checkpoint(fusion)
        if not checkpoint and not path.is_file():
            raise EvalError(f"tracker {name}: no checkpoint {path}; train one with `trackagent train --fusion "
                            f"{fusion} --export {path}` or pass --checkpoint PATH")
        try:
            updater = AgentUpdater.from_checkpoint(path, name=name, trace_iterations=trace_iterations,
                                                   device=device)
        except CheckpointError as exc:
            raise EvalError(str(exc)) from None
        if updater.config.fusion != fusion:
            raise EvalError(f"tracker {name} needs a {fusion} checkpoint; {path} holds a "
                            f"{updater.config.fusion} network (use --tracker {_tracker_of(updater.config.fusion)})")
        return updater
    raise EvalError(f"unknown tracker {name!r}: available trackers are {', '.join(TRACKERS)}")


def _tracker_of(fusion: str) -> str:
    return next(t for t, f in AGENT_TRACKERS.items() if f == fusion)


@dataclass(frozen=True)
class RunConfig:
    """What to track and how (shared by ``track`` and ``eval``)."""

    tracker: str = "trackagent"
    """Pose updater: trackagent (hybrid agent) | reg | ref | early | late | icp."""
    checkpoint: str | None = None
    """Agent checkpoint (None: the shipped one of the tracker's fusion variant)."""
    reinit: str = "every:30"
    """Reinit policy: none | every:N | visibility:TAU_MM,MIN_FRACTION |
    auto:TAU_MM,MIN_FRACTION,WINDOW,STEP_MAX."""
    init: str = "gt"
    """Reinit source: gt | results:FILE."""
    frames: str = "keyframes"
    """``keyframes`` (headline protocol) or ``all``."""
    max_frames: int | None = None
    """Track at most this many frames per sequence."""
    objects: tuple[int, ...] | None = None
    """Object ids to track (default: every annotated object of the sequence)."""
    keyframes_file: str | None = None
    """A keyframe list (YCB-V toolbox ``keyframe.txt`` or ``keyframes.json``) overriding the
    dataset's own."""
    tracker_config: TrackerConfig = field(default_factory=TrackerConfig)


@dataclass
class TrackRun:
    """The outcome of tracking one sequence."""

    scene_id: int
    tracker: str
    records: list
    rows: list[RecordRow]
    config: dict
    ms_per_frame: float


def _frame_ids(scene, cfg: RunConfig) -> list[int]:
    if cfg.frames not in ("keyframes", "all"):
        raise EvalError(f"bad --frames {cfg.frames!r}: use keyframes or all")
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
        ids = [i for i in keys if i in have]
        if not ids:
            raise EvalError(f"none of the keyframes of scene {scene.scene_id} exist in {scene.path}")
    if cfg.max_frames:
        ids = ids[: cfg.max_frames]
    return ids


def _models(obj_ids: Sequence[int], extra: dict[int, ObjectModel] | None) -> dict[int, ObjectModel]:
    extra = extra or {}
    return {oid: extra[oid] if oid in extra else ycbv_object(oid) for oid in obj_ids}


def open_dataset(name_or_path: str) -> BopDataset:
    """Open a dataset by name or path; EvalError / BopError explain a missing one."""
    root = resolve_dataset(name_or_path)
    if not root.exists():
        hint = {"ycbv-synth": "trackagent load ycbv-synth",
                "ycbv-replica": "trackagent load replica --poses ... --out data/ycbv-replica",
                "ycbv": "trackagent load ycbv"}.get(name_or_path, "check the path")
        raise EvalError(f"dataset not found: {root} ({hint})")
    return BopDataset(root)


@dataclass
class SequencePlan:
    """A validated tracking job: everything checked before the first frame is loaded."""

    dataset: BopDataset
    scene: object
    cfg: RunConfig
    frame_ids: list[int]
    obj_ids: list[int]
    tracker: Tracker


def plan_sequence(dataset: BopDataset, scene_id: int, cfg: RunConfig,
                  models: dict[int, ObjectModel] | None = None, updater=None,
                  renderer=None) -> SequencePlan:
    """Check the sequence, frames, objects and policies of a run; EvalError explains."""
    try:
        scene = dataset.scene(scene_id)
    except BopError as exc:
        raise EvalError(str(exc)) from None
    ids = _frame_ids(scene, cfg)
    annotated = scene.obj_ids()
    obj_ids = list(cfg.objects) if cfg.objects else annotated
    unknown = [o for o in obj_ids if o not in annotated and not (models and o in models)]
    if unknown:
        raise EvalError(f"object id(s) {unknown} are not in scene {scene_id}; its objects are {annotated}")
    try:
        policy = parse_reinit_policy(cfg.reinit)
        source = parse_reinit_source(cfg.init)
    except (ValueError, BopError) as exc:
        raise EvalError(str(exc)) from None
    models = _models(obj_ids, models)
    tracker = Tracker(models, updater or make_updater(cfg.tracker, checkpoint=cfg.checkpoint), policy, source,
                      cfg.tracker_config, renderer=renderer)
    return SequencePlan(dataset, scene, cfg, ids, obj_ids, tracker)


def run_plan(plan: SequencePlan, tracer=None, resume=None, start_index: int = 0) -> TrackRun:
    """Track a planned sequence; returns records, rows and timing. ``resume`` and
    ``start_index``: see ``Tracker.track``."""
    frames = (plan.scene.frame(i) for i in plan.frame_ids)
    records = plan.tracker.track(frames, plan.obj_ids, tracer or NullTracer(), resume=resume,
                                 start_index=start_index)
    rows = rows_from_records(records, plan.tracker.models)
    ms = float(np.mean([r.timings_ms["total"] for r in records])) if records else float("nan")
    return TrackRun(plan.scene.scene_id, plan.cfg.tracker, records, rows, plan_config(plan), ms)


def tracker_settings(tracker: Tracker) -> dict:
    """A tracker's resolved settings (points actually sampled, iterations, the checkpoint
    path and its SHA-256), as recorded in ``config.json``."""
    from .runtime import file_sha256

    conf = tracker.resolved_config()
    ckpt = conf.get("updater", {}).get("checkpoint")
    if ckpt:
        conf["updater"] = {**conf["updater"], "checkpoint": str(Path(ckpt).resolve()),
                           "checkpoint_sha256": file_sha256(ckpt)}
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


def save_run(run: TrackRun, out_dir: str | Path) -> Path:
    """Write ``records.csv``, ``config.json`` and ``results.csv`` (BOP) of one run."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    write_records(out / "records.csv", run.rows)
    write_json(out / "config.json", run.config)
    write_results_csv(out / "results.csv", result_rows(run))
    return out


def result_rows(run: TrackRun | Sequence[RecordRow]) -> list[ResultRow]:
    """The BOP results rows of a run (or of its records rows): the finite estimates, each
    with its frame's time in seconds."""
    rows = run.rows if isinstance(run, TrackRun) else run
    return [ResultRow(r.scene_id, r.im_id, r.obj_id, 1.0, r.pose, r.total_ms / 1000.0)
            for r in rows if np.isfinite(r.pose).all()]


def ms_per_frame(rows: Sequence[RecordRow]) -> float:
    """Mean total time per tracked frame (every object of a frame shares its time)."""
    per_frame = {(r.scene_id, r.index): r.total_ms for r in rows}
    return float(np.mean(list(per_frame.values()))) if per_frame else float("nan")


# ----------------------------------------------------------------------------- evaluation

@dataclass(frozen=True)
class EvalConfig:
    """An evaluation: trackers x scenes under one protocol."""

    dataset: str = "ycbv-synth"
    scenes: tuple[int, ...] = tuple(range(48, 60))
    trackers: tuple[str, ...] = ("trackagent",)
    run: RunConfig = field(default_factory=RunConfig)
    checkpoints: tuple[tuple[str, str], ...] = ()
    """(tracker, checkpoint path) pairs overriding the shipped checkpoints."""


def summarise(rows_by_tracker: dict[str, list[RecordRow]], ms_by_tracker: dict[str, float],
              dataset: str, run_cfg: RunConfig) -> dict:
    """The ``summary.json`` dict (AUC in percent). Shape documented in the README."""
    from .objects import ycbv_table

    names = {k: v["name"] for k, v in ycbv_table().items()}
    out = {"dataset": dataset,
           "protocol": {"frames": run_cfg.frames, "reinit": run_cfg.reinit, "init": run_cfg.init},
           "metrics": METRICS_NOTE,
           "trackers": {}}
    for name, rows in rows_by_tracker.items():
        scored = [r for r in rows if not np.isnan(r.add_mm)]
        objs = {}
        for oid in sorted({r.obj_id for r in scored}):
            mine = [r for r in scored if r.obj_id == oid]
            objs[str(oid)] = {"name": names.get(oid, f"obj_{oid:06d}"), **_aucs(mine),
                              "samples": len(mine),
                              "reinits": _reinits(r for r in rows if r.obj_id == oid)}
        out["trackers"][name] = {
            "all": {**_aucs(scored), "samples": len(scored)},
            "objects": objs,
            "reinits": _reinits(rows),
            "ms_per_frame": ms_by_tracker[name]}
    return out


METRICS_NOTE = {"auc": "exact area under accuracy vs threshold on (0, 0.1 m], %",
                "vocap": "the YCB-Video toolbox's VOCap on the same errors, %",
                "add_s": f"ADI for objects {sorted(ADDS_SYMMETRIC_IDS)}, ADD otherwise",
                "points": EVAL_POINTS}
"""How the ``summary.json`` numbers are defined (``docs/metrics.md``)."""


def _aucs(rows) -> dict:
    """ADD / ADI / ADD(-S) AUCs of rows with GT: exact area, and the toolbox's VOCap beside."""
    add = [r.add_mm / 1000 for r in rows]
    adi = [r.adi_mm / 1000 for r in rows]
    add_s = add_s_errors([r.obj_id for r in rows], add, adi)
    return {"add_auc": auc(add), "adi_auc": auc(adi), "adds_auc": auc(add_s),
            "add_vocap": vocap_auc(add), "adi_vocap": vocap_auc(adi), "adds_vocap": vocap_auc(add_s)}


def _reinits(rows) -> int:
    """Re-initialisations after the first one (rows with or without GT)."""
    return sum(r.reinit and r.reinit_reason != "init" for r in rows)


def table_markdown(summary: dict) -> str:
    """A Table-1-style Markdown table: per object ADD / ADI / ADD(-S) AUC (exact area) per
    tracker, the All Frames row, the same row as the YCB-Video toolbox's VOCap, reinits and
    ms/frame."""
    trackers = list(summary["trackers"])
    p = summary["protocol"]
    head = "| object | " + " | ".join(f"{t} ADD | {t} ADI | {t} ADD(-S)" for t in trackers) + " |"
    sep = "|---|" + "---:|---:|---:|" * len(trackers)
    lines = [f"Dataset `{summary['dataset']}`; frames: {p['frames']}; reinit: {p['reinit']}; "
             f"init: {p['init']}. AUC of ADD / ADI / ADD(-S) on (0, 0.1 m], %: exact area "
             f"(the VOCap row: the YCB-Video toolbox's AUC); {EVAL_POINTS} model points; ADD(-S) "
             f"uses ADI for objects {', '.join(map(str, sorted(ADDS_SYMMETRIC_IDS)))}.", "", head, sep]
    oids = sorted({int(o) for t in trackers for o in summary["trackers"][t]["objects"]})
    for oid in oids:
        cells = []
        name = ""
        for t in trackers:
            o = summary["trackers"][t]["objects"].get(str(oid))
            name = o["name"] if o else name
            cells += [f"{o[k]:.1f}" for k in ("add_auc", "adi_auc", "adds_auc")] if o else ["-"] * 3
        lines.append(f"| {oid:02d} {name} | " + " | ".join(cells) + " |")
    for label, keys in (("**All Frames**", ("add_auc", "adi_auc", "adds_auc")),
                        ("All Frames, VOCap", ("add_vocap", "adi_vocap", "adds_vocap"))):
        bold = "**" if label.startswith("**") else ""
        cells = [f"{bold}{summary['trackers'][t]['all'][k]:.1f}{bold}" for t in trackers for k in keys]
        lines.append(f"| {label} | " + " | ".join(cells) + " |")
    lines.append("| reinits | " + " | ".join(
        f"{summary['trackers'][t]['reinits']} |  | " for t in trackers) + " |")
    lines.append("| ms/frame | " + " | ".join(
        f"{summary['trackers'][t]['ms_per_frame']:.1f} |  | " for t in trackers) + " |")
    samples = ", ".join(f"{t}: {summary['trackers'][t]['all']['samples']}" for t in trackers)
    lines += ["", f"Samples (frame, object): {samples}."]
    return "\n".join(lines) + "\n"


def run_config_from_dict(d: dict) -> RunConfig:
    """The ``RunConfig`` recorded (``asdict``) in a ``config.json``."""
    d = dict(d)
    tc = TrackerConfig(**d.pop("tracker_config", {}))
    if d.get("objects") is not None:
        d["objects"] = tuple(d["objects"])
    return RunConfig(**d, tracker_config=tc)


def eval_config_from_dict(d: dict) -> EvalConfig:
    """The ``EvalConfig`` recorded under ``"eval"`` in an eval directory's ``config.json``."""
    return EvalConfig(dataset=d["dataset"], scenes=tuple(d["scenes"]), trackers=tuple(d["trackers"]),
                      run=run_config_from_dict(d["run"]),
                      checkpoints=tuple((a, b) for a, b in d.get("checkpoints", ())))


def _as_json(obj):
    """``obj`` as it reads back from a JSON file (tuples -> lists, NaN -> None ...)."""
    import json

    from .runs import _finite, _json_default

    return json.loads(json.dumps(_finite(obj), default=_json_default))


def _changed(prev: dict, conf: dict, keys: Sequence[str]) -> list[str]:
    """The ``keys`` whose recorded value in ``prev`` differs from ``conf``'s."""
    return [k for k in keys if prev.get(k) != _as_json(conf.get(k))]


def _check_resumable(prev: dict, conf: dict, out: Path) -> None:
    keys = _changed(prev, conf, ("eval", "resolved"))
    if keys:
        raise EvalError(f"--resume: the run in {out} was made with other settings ({', '.join(keys)} differ); "
                        "repeat its command, or pass --overwrite to start afresh")


def evaluate(cfg: EvalConfig, out_dir: str | Path,
             progress: Callable[[str, int, int], None] | None = None, executor=None,
             resume: dict | None = None, worker_data: str = "path", provenance: dict | None = None,
             before_work: Callable[[], object] | None = None, expect: dict | None = None) -> dict:
    """Run every tracker over every scene; write ``results_<tracker>.csv`` (BOP),
    ``records_<tracker>.csv``, ``summary.json``, ``table.md`` and ``config.json`` into
    ``out_dir``; return the summary.

    Everything is checked first (executor, dataset, scenes, every tracker's checkpoint and
    plan). Every (tracker, scene) is one job (``trackagent.jobs``) run by ``executor`` (an
    ``ExecutorSpec``; default serial) and stored in ``out_dir/jobs`` once finished;
    ``config.json`` says ``status`` running / complete / interrupted / failed. ``resume`` (the
    earlier ``config.json``, from ``prepare_run_dir``) skips the stored jobs after checking
    that the settings are the same; the summary is computed from the stored rows, so a resumed
    evaluation gives the same results as one uninterrupted run. ``worker_data``: how workers
    get the dataset (``path`` | ``render``, see ``trackagent.worker_data``). Ctrl-C raises
    ``RunInterrupted``; JobsFailed names the jobs that failed twice (the others stay stored).
    ``progress(label, done_jobs, total_jobs)`` after every job; ``before_work()`` runs once
    everything is checked, before anything is written (the CLI clears an earlier run there);
    ``expect``: a recorded ``config.json`` whose resolved settings must match (``--from``).
    """
    from .jobs import load_updater, plan_jobs, run_eval_jobs
    from .rundir import recording_status, write_config

    dataset = check_evaluation(cfg, executor)
    ckpts = dict(cfg.checkpoints)
    resolved = {name: tracker_settings(plan_sequence(
        dataset, cfg.scenes[0], replace(cfg.run, tracker=name, checkpoint=ckpts.get(name)),
        updater=load_updater(name, ckpts.get(name))).tracker) for name in cfg.trackers}
    out = Path(out_dir)
    conf = {"kind": "eval", "dataset": str(dataset.root.resolve()), "scenes": list(cfg.scenes),
            "trackers": list(cfg.trackers), "run": asdict(cfg.run), "eval": asdict(cfg),
            "resolved": resolved, "provenance": provenance or {}}
    if resume is not None:
        _check_resumable(resume, conf, out)
    if expect is not None:
        diff = [n for n in cfg.trackers if expect.get("resolved", {}).get(n) != _as_json(conf["resolved"][n])]
        if diff:
            raise EvalError(f"the recorded run's settings of {', '.join(diff)} differ from what would run now "
                            "(a changed checkpoint or default?): compare config.json's \"resolved\" entries")
    jobs = plan_jobs(cfg, dataset.root, worker_data)
    if before_work is not None:
        before_work()
    out.mkdir(parents=True, exist_ok=True)
    write_config(out, conf, "running")
    done = [0]
    if progress:  # everything is checked: the bar can start
        progress(f"{len(jobs)} jobs", 0, len(jobs))

    def tick(label, d, total):
        done[0] = d
        if progress:
            progress(label, d, total)

    with recording_status(out, lambda: f"job {done[0] + 1} of {len(jobs)}"):
        results = run_eval_jobs(jobs, out, executor, resume is not None, tick)
    rows_by: dict[str, list[RecordRow]] = {t: [] for t in cfg.trackers}
    for job, rows in zip(jobs, results):
        rows_by[job.run.tracker] += rows
    summary = write_evaluation(cfg, out, rows_by)
    write_config(out, conf, "complete")
    return summary


def check_evaluation(cfg: EvalConfig, executor=None) -> BopDataset:
    """Everything that can be checked before a job starts: executor, dataset, scenes,
    frames, policies, trackers and checkpoints. Returns the opened dataset."""
    from .executors import check_executor
    from .jobs import load_updater

    if executor is not None:
        check_executor(executor)
    dataset = open_dataset(cfg.dataset)
    missing = [s for s in cfg.scenes if s not in dataset.scene_ids()]
    if missing:
        raise EvalError(f"scene(s) {missing} not in {dataset.root} (it has {dataset.scene_ids()})")
    for s in cfg.scenes:
        _frame_ids(dataset.scene(s), cfg.run)
    try:
        parse_reinit_policy(cfg.run.reinit)
        parse_reinit_source(cfg.run.init)
    except (ValueError, BopError) as exc:
        raise EvalError(str(exc)) from None
    for name in cfg.trackers:
        load_updater(name, dict(cfg.checkpoints).get(name))
    return dataset


def write_evaluation(cfg: EvalConfig, out_dir: str | Path, rows_by_tracker: dict[str, list[RecordRow]],
                     root: str | Path | None = None) -> dict:
    """Write the result files of an evaluation from its rows (``results_`` / ``records_<tracker>.csv``,
    ``summary.json``, ``table.md``; with ``root``, the dataset root, a ``config.json`` of the
    protocol too: a sweep's setting directories); return the summary."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    ms_by = {}
    for name, rows in rows_by_tracker.items():
        write_results_csv(out / f"results_{name}.csv", result_rows(rows))
        write_records(out / f"records_{name}.csv", rows)
        ms_by[name] = ms_per_frame(rows)
    summary = summarise(rows_by_tracker, ms_by, cfg.dataset, cfg.run)
    write_json(out / "summary.json", summary)
    tmp = out / "table.md.tmp"
    tmp.write_text(table_markdown(summary))
    tmp.replace(out / "table.md")
    if root is not None:
        write_json(out / "config.json", {"dataset": str(root), "scenes": list(cfg.scenes),
                                         "trackers": list(cfg.trackers), "run": asdict(cfg.run), "status": "complete"})
    return summary


def _resume_state(rows: Sequence[RecordRow], obj_ids: Sequence[int]):
    """Complete frames of an interrupted run and each object's state after the last one."""
    from .inspection import since_last_reinit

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
                 extra: dict | None = None, provenance: dict | None = None) -> dict:
    """Track a planned sequence into a run directory: ``records.csv`` (streamed, flushed
    every frame), then ``results.csv`` (BOP) and ``summary.json``; ``config.json`` holds the
    resolved settings and ``status`` (running / complete / interrupted / failed).

    ``resume`` continues an interrupted run after its last whole frame, every object from its
    recorded pose (the frames already tracked are kept as they are). Ctrl-C raises
    ``RunInterrupted``. Returns the summary (``summarise``), with ``ms_per_frame``.
    """
    from .rundir import RecordsStream, read_config, recording_status, write_config
    from .runs import read_records

    out = Path(out_dir)
    conf = {"kind": "track", **plan_config(plan), "run": asdict(plan.cfg), **(extra or {}),
            "provenance": provenance or {}}
    state, start = None, 0
    path = out / "records.csv"
    if resume:
        prev = read_config(out) or {}
        keys = _changed(prev, conf, ("run", "updater", "dataset", "scene_id", "objects"))
        if keys:
            raise EvalError(f"--resume: the run in {out} was made with other settings ({', '.join(keys)} differ); "
                            "repeat its command, or pass --overwrite to start afresh")
        kept, state = _resume_state(read_records(path) if path.is_file() else [], plan.obj_ids)
        write_records(path, kept)
        start = len({r.index for r in kept})
        plan = replace(plan, frame_ids=plan.frame_ids[start:])
    out.mkdir(parents=True, exist_ok=True)
    write_config(out, conf, "running")
    stream = RecordsStream(path, append=start > 0)
    counter = FrameCounter(lambda n: None)
    n_total = start + len(plan.frame_ids)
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
