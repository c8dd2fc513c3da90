"""Eval jobs: one (tracker, reinit setting, scene) tracking run, the unit every executor runs.

``evaluate`` and ``run_sweep`` plan jobs, ``run_eval_jobs`` hands them to an executor
(``trackagent.eval.executors``) and stores every finished job's rows in ``OUT/jobs/<key>.json``
(exact floats), so that ``resume=True`` skips the jobs already done and the summaries are
the same whichever executor ran which job. A worker keeps one pose updater per (tracker,
checkpoint) across its jobs, reset at every sequence, so a job's rows depend on the job only.
"""

from __future__ import annotations

import hashlib
import json
import logging
import re
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Callable, Sequence

import numpy as np

from trackagent.errors import EvalError
from trackagent.eval.executors import ExecutorSpec, JobFailure, run_jobs
from trackagent.eval.worker_data import DatasetRef, dataset_ref, open_ref, worker_cache
from trackagent.files import write_text_atomic
from trackagent.run.registry import checkpoint_stamp, load_updater
from trackagent.run.sequence import track_sequence
from trackagent.score.records import RecordRow

__all__ = ["EvalJob", "JobsFailed", "plan_jobs", "run_eval_job", "run_eval_jobs", "JOBS_DIR"]

log = logging.getLogger("trackagent")

JOBS_DIR = "jobs"


@dataclass(frozen=True)
class EvalJob:
    """Track one scene with one tracker under one reinit setting."""

    data: DatasetRef
    scene_id: int
    run: object
    """The ``RunConfig`` (tracker, checkpoint, reinit policy, protocol)."""

    @property
    def name(self) -> str:
        """How progress and failure reports name the job."""
        return f"{self.run.tracker} {self.run.reinit} seed {self.run.tracker_config.seed} scene {self.scene_id}"

    @property
    def key(self) -> str:
        """File name of the job's stored result: readable, plus a hash of everything that
        determines the rows (a changed setting is a different job)."""
        spec = json.dumps(self.spec(), sort_keys=True, default=str)
        slug = re.sub(r"[^0-9a-zA-Z.+-]+", "_", self.name)
        return f"{slug}-{hashlib.sha256(spec.encode()).hexdigest()[:10]}"

    def spec(self) -> dict:
        return {"dataset": self.data.path, "data_mode": self.data.mode, "scene_id": self.scene_id,
                "run": asdict(self.run), "checkpoint_stamp": checkpoint_stamp(self.run.checkpoint)}


class JobsFailed(RuntimeError):
    """Some jobs failed twice; the others' results are stored (message names the failed ones)."""

    def __init__(self, failures: list[JobFailure], total: int, jobs_dir: Path, results: list | None = None):
        self.failures = failures
        self.results = results or []
        """Every job's rows in job order; None for the failed ones."""
        names = "; ".join(f"{f.name} ({f.error})" for f in failures)
        super().__init__(f"{len(failures)} of {total} jobs failed twice: {names}. The other results are kept in "
                         f"{jobs_dir}; fix the cause and rerun with --resume to run only the failed jobs")


def plan_jobs(cfg, root: str | Path, worker_data: str = "path", policies: Sequence[str] | None = None
              ) -> list[EvalJob]:
    """The jobs of an ``EvalConfig``: reinit policy (default ``cfg.run.reinit``) x tracker x
    seed (``cfg.seed_list``) x scene, in that order."""

    try:
        refs = {s: dataset_ref(root, worker_data, s) for s in cfg.scenes}
    except ValueError as exc:
        raise EvalError(str(exc)) from None
    if worker_data == "render":
        worker_cache()  # $TRACKAGENT_WORKER_DATA checked here, not first by a worker
    ckpts = dict(cfg.checkpoints)
    tc = cfg.run.tracker_config
    return [EvalJob(refs[s], s, replace(cfg.run, tracker=t, checkpoint=ckpts.get(t), reinit=p,
                                        tracker_config=replace(tc, seed=k)))
            for p in (policies or (cfg.run.reinit,)) for t in cfg.trackers for k in cfg.seed_list
            for s in cfg.scenes]


def run_eval_job(job: EvalJob) -> list[RecordRow]:
    """Run one job (on a worker): its (frame, object) rows."""

    dataset = open_ref(job.data)
    return track_sequence(dataset, job.scene_id, job.run, updater=load_updater(job.run.tracker, job.run.checkpoint)).rows


def _row_dict(r: RecordRow) -> dict:
    d = asdict(r)
    d["pose"] = r.pose.tolist()
    d["gt"] = None if r.gt is None else r.gt.tolist()
    return d


def _row_of(d: dict) -> RecordRow:
    d = dict(d)
    d["pose"] = np.asarray(d["pose"], dtype=float)
    d["gt"] = None if d["gt"] is None else np.asarray(d["gt"], dtype=float)
    return RecordRow(**d)


def _store(path: Path, job: EvalJob, rows: list[RecordRow]) -> None:
    # Python's JSON keeps NaN / inf and round-trips floats exactly: a resumed summary is identical.
    write_text_atomic(path, json.dumps({"job": job.spec(), "rows": [_row_dict(r) for r in rows]}, default=str))


def _load(path: Path, job: EvalJob) -> list[RecordRow] | None:
    try:
        data = json.loads(path.read_text())
        if data["job"] != json.loads(json.dumps(job.spec(), default=str)):
            return None
        return [_row_of(d) for d in data["rows"]]
    except (OSError, ValueError, KeyError, TypeError):
        return None


def run_eval_jobs(jobs: Sequence[EvalJob], out_dir: str | Path, executor: ExecutorSpec | None = None,
                  resume: bool = False, progress: Callable[[str, int, int], None] | None = None
                  ) -> list[list[RecordRow]]:
    """Run ``jobs`` on ``executor`` (default serial); return each job's rows in job order.

    Finished jobs are stored in ``out_dir/jobs``; with ``resume`` the stored ones are not run
    again. ``progress(label, done, total)`` counts jobs (stored ones count as done). Raises
    JobsFailed after all jobs ran when some failed twice, ExecutorError before any started
    when the executor is unusable.
    """
    executor = executor or ExecutorSpec()
    store = Path(out_dir) / JOBS_DIR
    store.mkdir(parents=True, exist_ok=True)
    out: list[list[RecordRow] | None] = [None] * len(jobs)
    if resume:
        for i, job in enumerate(jobs):
            out[i] = _load(store / f"{job.key}.json", job)
    todo = [i for i, r in enumerate(out) if r is None]
    skipped = len(jobs) - len(todo)
    if skipped:
        log.info("resume: %d of %d jobs already done", skipped, len(jobs))
    label = f"{len(jobs)} jobs on {executor.label}" + (f" ({skipped} done before)" if skipped else "")

    def on_result(k: int, rows: list[RecordRow]) -> None:
        i = todo[k]
        _store(store / f"{jobs[i].key}.json", jobs[i], rows)
        out[i] = rows

    failures = run_jobs(executor, run_eval_job, [(jobs[i].name, (jobs[i],)) for i in todo], on_result,
                        progress=(lambda d, t: progress(label, skipped + d, len(jobs))) if progress else None)
    if failures:
        raise JobsFailed(failures, len(jobs), store, out)
    return out
