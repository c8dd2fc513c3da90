"""``trackagent track`` as library calls: a dataset sequence (``track_sequence_run``, around
``sequence.track_to_dir``) or your own objects from a depth source (``track_source_to_dir``)
into a run directory. Every output is checked before anything is loaded, one run writes into
a folder at a time (``rundir.RunLock``), ``config.json`` says ``status`` running / complete /
interrupted / failed, the records are streamed as frames are tracked.

What draws or prints comes in from the caller: the viewer's tracer (``make_tracer``), the
progress (``progress``), and for a source the API's ``Tracker`` (``make_tracker``: ``run`` sits
below ``trackagent.api``, so the caller passes it in).
"""

from __future__ import annotations

import contextlib
import shutil
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, ContextManager, Mapping

from trackagent.data.bop import ResultsCsvStream, write_results_csv
from trackagent.data.catalog import open_dataset
from trackagent.data.objects import ObjectModel, load_mesh_object
from trackagent.data.sources import open_source, read_init_poses
from trackagent.run.config import DEFAULT_TRACKER, RunConfig
from trackagent.run.registry import make_updater
from trackagent.run.rundir import (
    RecordsStream,
    RunLock,
    check_not_run_file,
    check_output_file,
    check_run_dir,
    prepare_run_dir,
    write_config,
)
from trackagent.run.sequence import plan_sequence, track_to_dir
from trackagent.runtime import provenance, set_threads
from trackagent.score.records import RecordRow, read_records
from trackagent.score.summary import result_rows
from trackagent.track.config import TrackerConfig
from trackagent.track.policies import DEFAULT_LIVE
from trackagent.track.tracing import TracerList

__all__ = ["STDOUT_CLOSED", "SourceConfig", "SourceRun", "SequenceRun", "source_name", "check_outputs",
           "track_source_to_dir", "track_sequence_run"]

STDOUT_CLOSED = "stdout closed"
"""The ``reason`` in config.json when the reader of a source run's poses closed the pipe
(``--jsonl | head -1``: the run's ``on_frame`` raised BrokenPipeError)."""


def source_name(source: str) -> str:
    """A source's short name (its file or folder stem): run directory and viewer names."""
    return Path(source.rstrip("/")).stem.replace(":", "_") or "source"


def check_outputs(out: Path, overwrite: bool, save: Path | None = None, poses_out: Path | None = None,
                  resume: bool = False, resumable: bool = True) -> None:
    """Before any work: the run directory ``out`` (``rundir.check_run_dir``), a recording
    ``save`` (``.rrd``) and a results CSV ``poses_out`` (not one of the run's own files);
    OutputError explains."""
    check_run_dir(out, overwrite, resume, resumable=resumable)
    if save is not None:
        check_output_file(save, "--save", ".rrd", overwrite)
    if poses_out is not None:
        check_output_file(poses_out, "--poses-out", ".csv", overwrite)
        check_not_run_file(poses_out, out, "--poses-out")


def _meshes(paths: Mapping[int, Path], units: str, force: bool) -> dict[int, ObjectModel]:
    return {oid: load_mesh_object(p, units, oid, force=force) for oid, p in paths.items()}


def _resolved(paths: Mapping[int, Path]) -> dict[int, str]:
    return {k: str(Path(v).resolve()) for k, v in paths.items()}


def _close(tracer) -> None:
    if tracer is not None and hasattr(tracer, "close"):
        tracer.close()


@dataclass
class SequenceRun:
    """A dataset sequence tracked into ``out``: its ``summary`` (``summarise``), the records'
    rows, and the viewer's tracer the caller made (to finish)."""

    out: Path
    summary: dict
    rows: list[RecordRow]
    tracer: object | None


def track_sequence_run(dataset: str, scene_id: int, cfg: RunConfig, out: str | Path | None = None, *,
                       models: Mapping[int, Path] | None = None, model_units: str = "mm", force: bool = False,
                       trace_iterations: bool = False, overwrite: bool = False, resume: bool = False,
                       save: Path | None = None, poses_out: Path | None = None, threads: int | None = None,
                       prepare: Callable[[], None] | None = None, make_tracer: Callable[[], object] | None = None,
                       progress: Callable[[int], ContextManager[Callable[[int, int], None]]] | None = None,
                       ) -> SequenceRun:
    """Track scene ``scene_id`` of ``dataset`` (a name or a BOP root) with ``cfg`` into ``out``
    (default ``runs/track_<scene>_<tracker>``; ``sequence.track_to_dir``), then copy its
    ``results.csv`` to ``poses_out``. ``models``: mesh files by object id (``model_units``,
    ``force``: ``load_mesh_object``) in place of the dataset's. Outputs are checked first, then the
    meshes are loaded and ``prepare()`` is called (the CLI generates a missing scene there) before
    the dataset is opened and the sequence planned. Holding the run lock: ``make_tracer()`` (a
    tracer or None; closed when the run fails or is interrupted), and ``progress(frames)``
    entered around the tracking, its value ``track_to_dir``'s ``progress(done, total)``."""
    out = Path(out) if out is not None else Path("runs") / f"track_{scene_id:06d}_{cfg.tracker}"
    check_outputs(out, overwrite, save, poses_out, resume=resume)
    if threads is not None:
        set_threads(threads)
    objects = _meshes(models, model_units, force) if models else None
    if prepare is not None:
        prepare()
    updater = make_updater(cfg.tracker, trace_iterations=trace_iterations, checkpoint=cfg.checkpoint)
    plan = plan_sequence(open_dataset(dataset), scene_id, cfg, models=objects, updater=updater, check_depth=not force)
    with RunLock(out):  # one run per output folder
        prepare_run_dir(out, overwrite, resume)  # checked again holding the lock: a run may have ended there meanwhile
        extra = {"dataset_arg": dataset, "model": None if not objects else
                 {"paths": _resolved(models), "units": model_units, "force": force}}
        tracer = make_tracer() if make_tracer is not None else None
        try:
            with progress(len(plan.frame_ids)) if progress is not None else contextlib.nullcontext() as step:
                summary = track_to_dir(plan, out, tracer, resume=resume, extra=extra, provenance=provenance(),
                                       progress=step)
        except BaseException:
            _close(tracer)
            raise
    if poses_out is not None:
        shutil.copyfile(out / "results.csv", poses_out)
    return SequenceRun(out, summary, read_records(out / "records.csv"), tracer)


@dataclass
class SourceConfig:
    """What ``track_source_to_dir`` tracks, and how."""

    source: str
    """A depth-image folder, a .bag / .mcap / .db3 file or ROS 2 bag folder, or realsense[:SERIAL|FILE]."""
    models: dict[int, Path]
    """Mesh files by object id."""
    model_units: str = "mm"
    force: bool = False
    """Go on past the plausibility checks (mesh size, first frame's depth, depth units)."""
    tracker: str = DEFAULT_TRACKER
    checkpoint: Path | None = None
    trace_iterations: bool = False
    reinit: str = DEFAULT_LIVE
    init: str | None = None
    """``results:FILE`` (a BOP results CSV) instead of ``init_pose``."""
    init_pose: Path | None = None
    """The first frame's poses (``read_init_poses``)."""
    on_lost: str = "hold"
    intrinsics: Path | None = None
    depth_scale: float | None = None
    depth_topic: str | None = None
    info_topic: str | None = None
    max_frames: int | None = None
    detector: Path | None = None
    """The loss detector file of a ``learned`` reinit policy (None: the tracker's shipped one)."""
    tracker_config: TrackerConfig = field(default_factory=TrackerConfig)


@dataclass
class SourceRun:
    """A source tracked into ``out``: ``status`` complete or interrupted (``reason``
    ``STDOUT_CLOSED`` when the poses' reader went away), the frames tracked, the first frame's
    seconds and the mean ms of the frames after it (NaN with one frame), the records' rows, and
    the viewer's tracer the caller made (to finish or close)."""

    out: Path
    status: str
    reason: str | None
    frames: int
    first_frame_s: float
    ms_per_frame: float
    rows: list[RecordRow]
    tracer: object | None


def _timing(step_s: list[float]) -> tuple[float, float]:
    """(the first frame's seconds, the mean ms of the frames after it; NaN with one frame)."""
    first = step_s[0] if step_s else float("nan")
    rest = step_s[1:]
    return first, (1000 * sum(rest) / len(rest) if rest else float("nan"))


def track_source_to_dir(cfg: SourceConfig, out: str | Path | None = None, *, make_tracker: Callable,
                        overwrite: bool = False, save: Path | None = None, poses_out: Path | None = None,
                        threads: int | None = None, make_tracer: Callable[[], object] | None = None,
                        progress: Callable[[int | None], ContextManager[Callable[[int, dict], None]]] | None = None,
                        ) -> SourceRun:
    """Track ``cfg.source`` into ``out`` (default ``runs/track_<source>_<tracker>``): everything
    is checked (outputs, meshes, poses, source, checkpoint) before the first frame; the records
    (``records.csv``) and ``poses_out`` (a BOP results CSV) are written as frames are tracked,
    ``results.csv`` at the end (also after a failure: the frames tracked before it).

    ``make_tracker``: ``trackagent.api.Tracker`` (called like it). Holding the run lock:
    ``make_tracer()`` (a tracer or None), then ``progress(frames or None)`` entered around the
    frame loop, its value called after every frame with (frames done, that frame's
    ``PoseEstimate`` by object id). Ctrl-C, or a BrokenPipeError from that call, ends the run
    ``interrupted`` (returned, not raised); any other error sets ``failed`` and propagates.
    ``SourceOptionError``: an option that does not apply to the source (``open_source``)."""
    out = Path(out) if out is not None else Path("runs") / f"track_{source_name(cfg.source)}_{cfg.tracker}"
    check_outputs(out, overwrite, save, poses_out, resumable=False)
    if threads is not None:
        set_threads(threads)
    objects = _meshes(cfg.models, cfg.model_units, cfg.force)
    poses = read_init_poses(cfg.init_pose, sorted(objects)) if cfg.init_pose is not None else None
    src = open_source(cfg.source, intrinsics=cfg.intrinsics, depth_scale=cfg.depth_scale,
                      depth_topic=cfg.depth_topic, info_topic=cfg.info_topic)
    updater = make_updater(cfg.tracker, trace_iterations=cfg.trace_iterations, checkpoint=cfg.checkpoint)
    max_frames = cfg.max_frames
    with RunLock(out):  # one run per output folder
        prepare_run_dir(out, overwrite, resume=False, resumable=False)  # again holding the lock: a run may have ended there
        tracer = make_tracer() if make_tracer is not None else None
        records = RecordsStream(out / "records.csv")
        trk = make_tracker(objects, updater, init_pose=poses, init=None if cfg.init_pose is not None else cfg.init,
                           force=cfg.force, reinit=cfg.reinit, on_lost=cfg.on_lost, config=cfg.tracker_config,
                           detector=cfg.detector,
                           tracer=TracerList([records] + ([tracer] if tracer else [])), keep_records=False)
        config = {"kind": "track", **trk.resolved_config(), "source": src.description,
                  "source_arg": cfg.source, "objects": _resolved(cfg.models),
                  "model_units": cfg.model_units, "on_lost": cfg.on_lost, "provenance": provenance()}
        write_config(out, config, "running")
        stream = ResultsCsvStream(poses_out) if poses_out is not None else None
        total = min(len(src), max_frames or len(src)) if hasattr(src, "__len__") else max_frames
        status, reason = "complete", None
        step_s: list[float] = []  # each frame's Tracker.step: the first carries the start-up
        try:
            with progress(total) if progress is not None else contextlib.nullcontext() as on_frame:
                for k, frame in enumerate(src):
                    if max_frames is not None and k >= max_frames:
                        break
                    t = time.perf_counter()
                    estimates = trk.step(frame)
                    step_s.append(time.perf_counter() - t)
                    if stream is not None:
                        stream.write(trk.result_rows(estimates, time.perf_counter() - t))
                    if on_frame is not None:
                        on_frame(k + 1, estimates)
        except KeyboardInterrupt:
            status = "interrupted"
        except BrokenPipeError:  # the reader of the poses went away (`--jsonl | head -1`): stop, keep the run
            status, reason = "interrupted", STDOUT_CLOSED
        except BaseException as exc:
            write_config(out, {**config, "error": str(exc)}, "failed")
            records.close()
            try:  # keep the poses of the frames tracked before the failure (e.g. a damaged image)
                write_results_csv(out / "results.csv", result_rows(read_records(out / "records.csv")))
            except Exception:  # noqa: BLE001 - the original error is the one to report
                pass
            raise
        finally:
            src.close()
            trk.close()
            if stream is not None:
                stream.close()
        rows = read_records(out / "records.csv")
        n = len({r.index for r in rows})
        first_s, ms = _timing(step_s)
        write_results_csv(out / "results.csv", result_rows(rows))
        extra = {"interrupted_at": f"frame {n} of {src.description}"} if status == "interrupted" else {}
        if reason:
            extra["reason"] = reason
        write_config(out, {**config, "frames_tracked": n, "ms_per_frame": ms if n > 1 else None,
                           "first_frame_s": first_s if n else None, **extra}, status)
    return SourceRun(out, status, reason, n, first_s, ms, rows, tracer)
