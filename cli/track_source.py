"""``trackagent track --source SOURCE``: your own objects from a depth folder, a bag or a
RealSense, through the Python API (``trackagent.Tracker``)."""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path
from typing import List, Optional

import typer
from trackagent.cli.common import (
    EXIT_STDOUT_CLOSED,
    console,
    exit_if_nothing_tracked,
    interrupt_hook,
    progress_bar,
    report_health,
)
from trackagent.cli.signals import exit_code

STDOUT_CLOSED = "stdout closed"
"""The ``reason`` in config.json when the reader of ``--jsonl`` closed the pipe (``| head -1``)."""


def parse_models(specs: List[str]) -> dict[int, Path]:
    """``--model PATH`` / ``--model ID=PATH`` (repeatable) -> {obj_id: path}; ids 1, 2, ... in
    ``--model`` order unless given."""
    out: dict[int, Path] = {}
    for k, spec in enumerate(specs, start=1):
        head, sep, tail = spec.partition("=")
        if sep and head.strip().isdigit():
            oid, path = int(head), Path(tail)
        else:
            oid, path = k, Path(spec)
        if oid in out:
            raise typer.BadParameter(f"object id {oid} given twice; use --model ID=PATH with distinct ids",
                                     param_hint="--model")
        if oid < 1:
            raise typer.BadParameter(f"object ids must be >= 1, got {oid}", param_hint="--model")
        out[oid] = path
    return out


def _timing(step_s: list[float]) -> tuple[float, float]:
    """(the first frame's seconds, the mean ms of the frames after it; NaN with one frame)."""
    first = step_s[0] if step_s else float("nan")
    rest = step_s[1:]
    return first, (1000 * sum(rest) / len(rest) if rest else float("nan"))


def track_source(source: str, *, models: List[str], model_units: str, force: bool, tracker: str,
                 checkpoint: Optional[Path], reinit: str, init: Optional[str], init_pose: Optional[Path], on_lost: str,
                 intrinsics: Optional[Path], depth_scale: Optional[float], depth_topic: Optional[str],
                 info_topic: Optional[str], max_frames: Optional[int], points: int, mask_scale: int, viz: bool,
                 save: Optional[Path], viz_level: str, out: Optional[Path], overwrite: bool,
                 poses_out: Optional[Path], jsonl: bool, threads: int, serve_cfg, serve: Optional[bool],
                 serve_seconds: Optional[float], make_tracer) -> None:
    """Everything is checked (outputs, source, models, poses, checkpoint) before the first
    frame; the records (``records.csv``) and the results CSV are written as frames are tracked,
    ``config.json`` says ``status`` running / complete / interrupted / failed."""
    if not models:
        raise typer.BadParameter("--source needs the object's mesh: --model mesh.ply (repeat for several objects)",
                                 param_hint="--model")
    if init_pose is None and (init is None or init == "gt"):
        raise typer.BadParameter("a source has no ground truth: give the first frame's pose with --init-pose FILE "
                                 "(4x4, metres) or --init results:FILE (a BOP results CSV)", param_hint="--init-pose")
    if init_pose is not None and init not in (None, "gt"):
        raise typer.BadParameter("give --init-pose or --init results:FILE, not both", param_hint="--init-pose")
    if on_lost not in ("hold", "init-pose"):
        raise typer.BadParameter("use hold or init-pose", param_hint="--on-lost")
    if viz_level not in ("frame", "iteration"):
        raise typer.BadParameter("use frame or iteration", param_hint="--viz-level")
    from trackagent.track.policies import parse_reinit_policy

    try:
        parse_reinit_policy(reinit)
    except ValueError as exc:
        raise typer.BadParameter(str(exc), param_hint="--reinit")
    # the options are checked: now the library (numpy, the renderer; torch for the agent)
    from trackagent.api import Tracker
    from trackagent.data.bop import ResultsCsvStream, write_results_csv
    from trackagent.data.objects import load_mesh_object
    from trackagent.data.sources import SourceOptionError, open_source, read_init_poses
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
    from trackagent.runtime import provenance, set_threads
    from trackagent.score.records import read_records
    from trackagent.score.summary import result_rows
    from trackagent.track.loop import TrackerConfig
    from trackagent.track.tracing import TracerList

    name = Path(source.rstrip("/")).stem.replace(":", "_") or "source"
    out = out or Path("runs") / f"track_{name}_{tracker}"
    check_run_dir(out, overwrite, resumable=False)
    if save is not None:
        check_output_file(save, "--save", ".rrd", overwrite)
    if poses_out is not None:
        check_output_file(poses_out, "--poses-out", ".csv", overwrite)
        check_not_run_file(poses_out, out, "--poses-out")
    stop = interrupt_hook("frame")
    set_threads(threads)
    paths = parse_models(models)
    objects = {oid: load_mesh_object(p, model_units, oid, force=force) for oid, p in paths.items()}
    poses = read_init_poses(init_pose, sorted(objects)) if init_pose is not None else None
    try:
        src = open_source(source, intrinsics=intrinsics, depth_scale=depth_scale, depth_topic=depth_topic,
                          info_topic=info_topic)
    except SourceOptionError as exc:  # e.g. --depth-scale with a bag: a usage error
        raise typer.BadParameter(exc.reason, param_hint=exc.option) from None
    updater = make_updater(tracker, trace_iterations=viz_level == "iteration" and (viz or save is not None),
                           checkpoint=checkpoint)
    with RunLock(out):  # one run per output folder
        prepare_run_dir(out, overwrite, resumable=False)  # again holding the lock: a run may have ended there
        tracer = make_tracer(viz, save, f"track_{name}", viz_level, serve_cfg)
        records = RecordsStream(out / "records.csv")
        trk = Tracker(objects, updater, init_pose=poses, init=None if init_pose is not None else init, force=force,
                      reinit=reinit, on_lost=on_lost, config=TrackerConfig(points_per_segment=points, mask_scale=mask_scale),
                      tracer=TracerList([records] + ([tracer] if tracer else [])), keep_records=False)
        config = {"kind": "track", **trk.resolved_config(), "source": src.description,
                  "source_arg": source, "objects": {k: str(Path(v).resolve()) for k, v in paths.items()},
                  "model_units": model_units, "on_lost": on_lost, "provenance": provenance()}
        write_config(out, config, "running")
        stream = ResultsCsvStream(poses_out) if poses_out is not None else None
        total = min(len(src), max_frames or len(src)) if hasattr(src, "__len__") else max_frames
        status, reason = "complete", None
        step_s: list[float] = []  # each frame's Tracker.step: the first carries the start-up
        try:
            with progress_bar(console) as bar:
                task = bar.add_task(f"{tracker} {name}", total=total)
                for k, frame in enumerate(src):
                    if max_frames is not None and k >= max_frames:
                        break
                    t = time.perf_counter()
                    poses = trk.step(frame)
                    step_s.append(time.perf_counter() - t)
                    if stream is not None:
                        stream.write(trk.result_rows(poses, time.perf_counter() - t))
                    bar.update(task, completed=k + 1)
                    if jsonl:
                        for p in poses.values():
                            sys.stdout.write(json.dumps(p.to_json()) + "\n")
                        sys.stdout.flush()
                    stop(k + 1)
        except KeyboardInterrupt:
            status = "interrupted"
        except BrokenPipeError:  # the program reading --jsonl went away (`| head -1`): stop, keep the run
            import os

            os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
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
                                 "first_frame_s": first_s if n else None, **extra},
                     status)
    later = f", then {ms:.1f} ms/frame" if n > 1 else ""
    console.print(f"{n} frames: the first {first_s:.2f} s (start-up: surface grids, first render){later}; "
                  f"run directory: {out}" + (f"; poses: {poses_out}" if poses_out else ""), highlight=False)
    problems = report_health({tracker: rows})
    if status == "interrupted":
        if tracer is not None:
            tracer.close()
        if reason == STDOUT_CLOSED:
            console.print(f"stopped after frame {n}: {STDOUT_CLOSED} by its reader; partial results in {out}",
                          highlight=False, soft_wrap=True)
            raise typer.Exit(EXIT_STDOUT_CLOSED)
        console.print(f"interrupted at frame {n}; partial results in {out}")
        raise typer.Exit(exit_code())
    if tracer is not None:
        tracer.finish(console, serve=serve, seconds=serve_seconds)
    exit_if_nothing_tracked(problems, force)
