"""Runs made apart, compared as if they were one evaluation: ``trackagent compare RUN_DIR...``.

Each run directory (``track --out``, ``eval --out``, a sweep's setting directory) gives one
entry per tracker it holds. The runs must share what makes their samples the same samples —
dataset, scenes, frames, objects, initialisation and its noise, and the seeds — or the
comparison is refused with the setting that differs; trackers, checkpoints, reinit policies
and points may differ (they are what is compared). The summary is ``summarise``'s over the
entries, so its intervals and paired differences are the ones an evaluation of the same jobs
prints (the same rows give the same bootstrap).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from types import SimpleNamespace
from typing import Sequence

from trackagent.errors import EvalError
from trackagent.run.rundir import read_config
from trackagent.score.records import RecordRow, read_records
from trackagent.score.summary import ms_per_frame, summarise

__all__ = ["RunEntry", "read_run_entries", "compare_runs", "PROTOCOL_KEYS"]

PROTOCOL_KEYS = ("dataset", "scenes", "frames", "max_frames", "objects", "meshes", "keyframes_file", "init",
                 "init_noise_deg", "init_noise_mm", "seeds")
"""What two runs must share to be compared sample for sample (``meshes``: a ``track --model``
run's own mesh files by object id and their units; None: the YCB-V meshes)."""


@dataclass(frozen=True)
class RunEntry:
    """One tracker's rows of one run directory, with the protocol they were made under."""

    run_dir: Path
    tracker: str
    reinit: str
    checkpoint: str | None
    protocol: dict
    rows: list[RecordRow]


def _entries_of(run_dir: Path) -> list[RunEntry]:
    conf = read_config(run_dir)
    if conf and conf.get("source_arg"):
        raise EvalError(f"{run_dir}: a `track --source` run (of {conf['source_arg']}): it has no ground truth, so "
                        "there is no ADD to compare; compare runs on a dataset with ground truth")
    if not conf or not isinstance(conf.get("run"), dict):
        raise EvalError(f"{run_dir}: not a run directory of `trackagent track`, `eval` or a sweep setting "
                        "(no config.json with the run's settings)")
    run = conf["run"]
    tc = run.get("tracker_config", {})
    if conf.get("kind") == "track":
        scenes, trackers = [conf["scene_id"]], [run["tracker"]]
        files = {run["tracker"]: run_dir / "records.csv"}
    else:
        scenes, trackers = list(conf.get("scenes", [])), list(conf.get("trackers", []))
        files = {t: run_dir / f"records_{t}.csv" for t in trackers}
    ckpts = {t: c for t, c in conf.get("eval", {}).get("checkpoints", [])}
    if conf.get("kind") == "track":
        ckpts[run["tracker"]] = run.get("checkpoint")
    out = []
    for t in trackers:
        rows = read_records(files[t])
        protocol = {"dataset": str(conf.get("dataset")), "scenes": sorted(scenes), "frames": run.get("frames"),
                    "max_frames": run.get("max_frames"),
                    "objects": sorted({r.obj_id for r in rows}),  # what was tracked (None in a config: all of them)
                    "meshes": conf.get("model"),
                    "keyframes_file": run.get("keyframes_file"), "init": run.get("init"),
                    "init_noise_deg": tc.get("init_noise_deg"), "init_noise_mm": tc.get("init_noise_mm"),
                    "seeds": sorted({r.seed for r in rows})}
        out.append(RunEntry(run_dir, t, str(run.get("reinit")), ckpts.get(t), protocol, rows))
    return out


def read_run_entries(run_dirs: Sequence[str | Path], trackers: Sequence[str] | None = None) -> list[RunEntry]:
    """Every (run directory, tracker) entry of ``run_dirs`` (only ``trackers``' when given);
    EvalError names the directory that is not a run and the setting two runs differ in."""
    entries = []
    for d in run_dirs:
        entries += _entries_of(Path(d))
    if trackers:
        entries = [e for e in entries if e.tracker in trackers]
    if len(entries) < 2:
        raise EvalError(f"compare needs at least two trackers' runs; found {len(entries)} in "
                        f"{', '.join(map(str, run_dirs))}")
    first = entries[0]
    for e in entries[1:]:
        diff = [k for k in PROTOCOL_KEYS if e.protocol[k] != first.protocol[k]]
        if diff:
            said = "; ".join(f"{k}: {first.protocol[k]!r} in {first.run_dir} against {e.protocol[k]!r} in "
                             f"{e.run_dir}" for k in diff)
            raise EvalError(f"these runs are not paired samples of one protocol ({said}); compare runs of the "
                            "same dataset, scenes, frames, objects, initialisation and seeds")
    return entries


def _labels(entries: Sequence[RunEntry]) -> list[str]:
    """The tracker names; a name that repeats is told apart by its reinit policy where those
    differ, else by its checkpoint's file name, else by its run directory's name (its path if
    the names repeat too)."""
    labels = []
    for e in entries:
        same = [o for o in entries if o.tracker == e.tracker]
        if len(same) == 1:
            labels.append(e.tracker)
        elif len({o.reinit for o in same}) == len(same):
            labels.append(f"{e.tracker} {e.reinit}")
        elif len({_stem(o.checkpoint) for o in same}) == len(same):
            labels.append(f"{e.tracker} [{_stem(e.checkpoint)}]")
        elif len({o.run_dir.name for o in same}) == len(same):
            labels.append(f"{e.tracker} ({e.run_dir.name})")
        else:
            labels.append(f"{e.tracker} ({e.run_dir})")
    if len(set(labels)) != len(labels):
        raise EvalError("the same run is named twice: give each run directory once")
    return labels


def _stem(checkpoint: str | None) -> str:
    return Path(checkpoint).stem if checkpoint else "shipped"


def compare_runs(run_dirs: Sequence[str | Path], trackers: Sequence[str] | None = None) -> dict:
    """The summary (``summarise``'s shape, with ``comparisons``) of the runs' entries as one
    evaluation, plus ``"runs"``: each entry's directory, tracker, reinit and checkpoint."""
    entries = read_run_entries(run_dirs, trackers)
    labels = _labels(entries)
    rows_by = {lbl: e.rows for lbl, e in zip(labels, entries)}
    reinits = sorted({e.reinit for e in entries})
    protocol = SimpleNamespace(frames=entries[0].protocol["frames"], init=entries[0].protocol["init"],
                               reinit=" | ".join(reinits))
    summary = summarise(rows_by, {lbl: ms_per_frame(r) for lbl, r in rows_by.items()},
                        entries[0].protocol["dataset"], protocol)
    summary["runs"] = {lbl: {"run_dir": str(e.run_dir), "tracker": e.tracker, "reinit": e.reinit,
                             "checkpoint": e.checkpoint} for lbl, e in zip(labels, entries)}
    summary["protocol"] = {**summary["protocol"], **{k: entries[0].protocol[k] for k in PROTOCOL_KEYS}}
    return summary
