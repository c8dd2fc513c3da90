"""Evaluations: trackers x scenes under one protocol, run as jobs, into result files and tables.

Protocol (DESIGN.md, after PoseCNN / ICG on YCB-V): ADD and ADI AUC on (0, 0.1 m] for every
object; "All frames" pools every (frame, object) sample; (re)initialised from GT unless
stated; the keyframe protocol tracks only the official keyframes (gaps of 3-9 frames).
"""

from __future__ import annotations

import logging
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Callable

from trackagent.data.bop import BopDataset, BopError, write_results_csv
from trackagent.data.catalog import open_dataset
from trackagent.errors import EvalError
from trackagent.eval.executors import check_executor
from trackagent.eval.jobs import plan_jobs, run_eval_jobs
from trackagent.files import write_json, write_text_atomic
from trackagent.run.config import DEFAULT_TRACKER
from trackagent.run.registry import load_updater
from trackagent.run.rundir import recording_status, write_config
from trackagent.run.sequence import (
    RunConfig,
    settings_json,
    changed_settings,
    run_frame_ids,
    plan_sequence,
    run_config_from_dict,
    tracker_settings,
)
from trackagent.score.records import RecordRow, write_records
from trackagent.score.summary import (
    ms_per_frame,
    result_rows,
    summarise,
    table_markdown,
)
from trackagent.track.detector import load_detector
from trackagent.track.reinit import parse_reinit_source

__all__ = [ "EvalConfig",
    "evaluate", "check_evaluation", "write_evaluation", "eval_config_from_dict",
]

log = logging.getLogger("trackagent")


# ----------------------------------------------------------------------------- evaluation

@dataclass(frozen=True)
class EvalConfig:
    """An evaluation: trackers x scenes under one protocol."""

    dataset: str = "ycbv-synth"
    scenes: tuple[int, ...] = tuple(range(48, 60))
    trackers: tuple[str, ...] = (DEFAULT_TRACKER,)
    run: RunConfig = field(default_factory=RunConfig)
    checkpoints: tuple[tuple[str, str], ...] = ()
    """(tracker, checkpoint path) pairs overriding the shipped checkpoints."""
    seeds: tuple[int, ...] = ()
    """Tracker seeds (``TrackerConfig.seed``: the init perturbation and the sampled points):
    every (tracker, reinit, scene) job runs once per seed. Empty: the one seed of
    ``run.tracker_config``."""

    def __post_init__(self):
        if len(set(self.seeds)) != len(self.seeds):
            raise EvalError(f"seeds {list(self.seeds)}: each seed once")
        if len(set(self.trackers)) != len(self.trackers):
            raise EvalError(f"trackers {', '.join(self.trackers)}: each tracker once")

    @property
    def seed_list(self) -> tuple[int, ...]:
        """The seeds the jobs run with (``seeds``, or the run's own one)."""
        return self.seeds or (self.run.tracker_config.seed,)


def eval_config_from_dict(d: dict) -> EvalConfig:
    """The ``EvalConfig`` recorded under ``"eval"`` in an eval directory's ``config.json``."""
    return EvalConfig(dataset=d["dataset"], scenes=tuple(d["scenes"]), trackers=tuple(d["trackers"]),
                      run=run_config_from_dict(d["run"]),
                      checkpoints=tuple((a, b) for a, b in d.get("checkpoints", ())),
                      seeds=tuple(d.get("seeds", ())))


def _check_resumable(prev: dict, conf: dict, out: Path) -> None:
    if prev.get("kind", "eval") != "eval":
        raise EvalError(f"--resume: {out} holds a {prev.get('kind')} run, not an eval (--overwrite would delete it): "
                        "give the eval's own --out, or another one")
    keys = changed_settings(prev, conf, ("eval", "resolved"))
    if keys:
        raise EvalError(f"--resume: the run in {out} was made with other settings ({'; '.join(keys[:4])}"
                        f"{f'; {len(keys) - 4} more' if len(keys) > 4 else ''}); "
                        "repeat its command, or pass --overwrite to start afresh")


def evaluate(cfg: EvalConfig, out_dir: str | Path,
             progress: Callable[[str, int, int], None] | None = None, executor=None,
             resume: dict | None = None, worker_data: str = "path", provenance: dict | None = None,
             before_work: Callable[[], object] | None = None, expect: dict | None = None) -> dict:
    """Run every tracker over every scene; write ``results_<tracker>.csv`` (BOP),
    ``records_<tracker>.csv``, ``summary.json``, ``table.md`` and ``config.json`` into
    ``out_dir``; return the summary.

    Everything is checked first (executor, dataset, scenes, every tracker's checkpoint and
    plan). Every (tracker, scene) is one job (``trackagent.eval.jobs``) run by ``executor`` (an
    ``ExecutorSpec``; default serial) and stored in ``out_dir/jobs`` once finished;
    ``config.json`` says ``status`` running / complete / interrupted / failed. ``resume`` (the
    earlier ``config.json``, from ``prepare_run_dir``) skips the stored jobs after checking
    that the settings are the same; the summary is computed from the stored rows, so a resumed
    evaluation gives the same results as one uninterrupted run. ``worker_data``: how workers
    get the dataset (``path`` | ``render``, see ``trackagent.eval.worker_data``). Ctrl-C raises
    ``RunInterrupted``; JobsFailed names the jobs that failed twice (the others stay stored).
    ``progress(label, done_jobs, total_jobs)`` after every job; ``before_work()`` runs once
    everything is checked, before anything is written (the CLI clears an earlier run there);
    ``expect``: a recorded ``config.json`` whose resolved settings must match (``--from``).
    """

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
        diff = [n for n in cfg.trackers if expect.get("resolved", {}).get(n) != settings_json(conf["resolved"][n])]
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

    if executor is not None:
        check_executor(executor)
    dataset = open_dataset(cfg.dataset)
    missing = [s for s in cfg.scenes if s not in dataset.scene_ids()]
    if missing:
        raise EvalError(f"scene(s) {missing} not in {dataset.root} (it has {dataset.scene_ids()})")
    for s in cfg.scenes:
        run_frame_ids(dataset.scene(s), cfg.run)
    try:
        parse_reinit_source(cfg.run.init)
    except (ValueError, BopError) as exc:
        raise EvalError(str(exc)) from None
    for name in cfg.trackers:
        load_updater(name, dict(cfg.checkpoints).get(name))
        if cfg.run.policy.uses_detector:
            load_detector(cfg.run.detector, name)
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
    write_text_atomic(out / "table.md", table_markdown(summary))
    if root is not None:
        write_json(out / "config.json", {"dataset": str(Path(root).resolve()), "scenes": list(cfg.scenes),
                                         "trackers": list(cfg.trackers), "run": asdict(cfg.run), "status": "complete"})
    return summary
