"""``trackagent track --source SOURCE``: your own objects from a depth folder, a bag or a
RealSense, through the Python API (``trackagent.Tracker``)."""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path
from typing import List, Optional

import typer

from .common import console, progress_bar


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


def track_source(source: str, *, models: List[str], model_units: str, tracker: str, checkpoint: Optional[Path],
                 reinit: str, init: Optional[str], init_pose: Optional[Path], on_lost: str,
                 intrinsics: Optional[Path], depth_scale: Optional[float], depth_topic: Optional[str],
                 info_topic: Optional[str], max_frames: Optional[int], points: int, viz: bool,
                 save: Optional[Path], viz_level: str, out: Optional[Path], poses_out: Optional[Path],
                 jsonl: bool, make_tracer) -> None:
    """Everything is checked (source, models, poses, checkpoint) before the first frame; the
    results CSV and the records are written as frames are tracked."""
    from trackagent.api import Tracker, load_models
    from trackagent.reinit import parse_reinit_policy
    from trackagent.sources import read_init_poses
    from trackagent.bop import ResultsCsvStream
    from trackagent.evaluate import TrackRun, make_updater, save_run
    from trackagent.runs import rows_from_records, write_json
    from trackagent.sources import open_source
    from trackagent.tracker import TrackerConfig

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
    for opt, p in (("--poses-out", poses_out), ("--save", save)):
        if p is not None and p.is_dir():
            raise typer.BadParameter(f"{p} is a folder; give a file path", param_hint=opt)
    paths = parse_models(models)
    objects = load_models(paths, model_units)
    poses = read_init_poses(init_pose, sorted(objects)) if init_pose is not None else None
    try:
        parse_reinit_policy(reinit)
    except ValueError as exc:
        raise typer.BadParameter(str(exc), param_hint="--reinit")
    src = open_source(source, intrinsics=intrinsics, depth_scale=depth_scale, depth_topic=depth_topic,
                      info_topic=info_topic)
    updater = make_updater(tracker, trace_iterations=viz_level == "iteration" and (viz or save is not None),
                           checkpoint=checkpoint)
    name = Path(source.rstrip("/")).stem.replace(":", "_") or "source"
    out = out or Path("runs") / f"track_{name}_{tracker}"
    tracer = make_tracer(viz, save, f"track_{name}", viz_level)
    trk = Tracker(objects, updater, init_pose=poses, init=None if init_pose is not None else init,
                  reinit=reinit, on_lost=on_lost, config=TrackerConfig(points_per_segment=points), tracer=tracer)
    stream = ResultsCsvStream(poses_out) if poses_out is not None else None
    total = min(len(src), max_frames or len(src)) if hasattr(src, "__len__") else max_frames
    interrupted = False
    t0 = time.perf_counter()
    try:
        with progress_bar(console) as bar:
            task = bar.add_task(f"{tracker} {name}", total=total)
            for k, frame in enumerate(src):
                if max_frames is not None and k >= max_frames:
                    break
                t = time.perf_counter()
                poses = trk.step(frame)
                if stream is not None:
                    stream.write(trk.result_rows(poses, time.perf_counter() - t))
                if jsonl:
                    for p in poses.values():
                        sys.stdout.write(json.dumps(p.to_json()) + "\n")
                    sys.stdout.flush()
                bar.update(task, completed=k + 1)
    except KeyboardInterrupt:
        interrupted = True
    except BrokenPipeError:  # the program reading --jsonl went away: stop cleanly, keep the run
        import os

        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        console.print("stdout closed by its reader; stopping")
    finally:
        src.close()
        trk.close()
        if stream is not None:
            stream.close()
    records = trk.records
    rows = rows_from_records(records, trk.models)
    ms = 1000 * (time.perf_counter() - t0) / max(len(records), 1)
    config = {**trk.resolved_config(), "source": src.description, "objects": {k: str(v) for k, v in paths.items()},
              "model_units": model_units, "on_lost": on_lost, "frames_tracked": len(records),
              "status": "interrupted" if interrupted else "complete"}
    save_run(TrackRun(0, tracker, records, rows, config, ms), out)
    lost = sum(r.event == "lost" for r in rows)
    dropouts = sum(r.event == "no_depth" for r in rows)
    console.print(f"{len(records)} frames, {ms:.1f} ms/frame, {lost} lost object-frames, {dropouts} without depth; "
                  f"run directory: {out}" + (f"; poses: {poses_out}" if poses_out else ""))
    if tracer is not None:
        tracer.finish(console)
    if interrupted:
        console.print(f"interrupted at frame {len(records)}; partial results in {out}")
        raise typer.Exit(130)
