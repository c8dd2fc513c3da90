"""``trackagent track --source SOURCE``: your own objects from a depth folder, a bag or a
RealSense, through the Python API (``trackagent.Tracker``)."""

from __future__ import annotations

import contextlib
import json
import os
import sys
from pathlib import Path
from typing import List, Optional

import typer
from trackagent.cli.common import (
    EXIT_STDOUT_CLOSED,
    check_detector_use,
    console,
    exit_if_nothing_tracked,
    interrupt_hook,
    progress_bar,
    report_health,
)
from trackagent.cli.signals import exit_code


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


def track_source(source: str, *, models: List[str], model_units: str, force: bool, tracker: str,
                 checkpoint: Optional[Path], reinit: str, init: Optional[str], init_pose: Optional[Path], on_lost: str,
                 intrinsics: Optional[Path], depth_scale: Optional[float], depth_topic: Optional[str],
                 info_topic: Optional[str], max_frames: Optional[int], points: int, mask_scale: int,
                 seed: int, init_noise: tuple, detector: Optional[Path], viz: bool,
                 save: Optional[Path], viz_level: str, out: Optional[Path], overwrite: bool,
                 poses_out: Optional[Path], jsonl: bool, threads: int, serve_cfg, serve: Optional[bool],
                 serve_seconds: Optional[float], make_tracer) -> None:
    """The options checked, ``trackagent.run.source.track_source_to_dir`` tracks (everything
    checked before the first frame; ``config.json`` says ``status``); this draws the progress,
    writes ``--jsonl`` and prints."""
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
    from trackagent.track.policies import live_reinit_problem, parse_reinit_policy

    try:
        policy = parse_reinit_policy(reinit)
    except ValueError as exc:
        raise typer.BadParameter(str(exc), param_hint="--reinit")
    check_detector_use(detector, policy)
    problem = live_reinit_problem(policy, on_lost, has_results=init is not None)
    if problem:
        raise typer.BadParameter(f"{problem} (or --on-lost init-pose, --init results:FILE)", param_hint="--reinit")
    paths = parse_models(models)
    stop = interrupt_hook("frame")
    # the options are checked: now the library (numpy, the renderer; torch for the agent)
    from trackagent.api import Tracker
    from trackagent.data.sources import SourceOptionError
    from trackagent.run.source import STDOUT_CLOSED, SourceConfig, source_name, track_source_to_dir
    from trackagent.track.config import TrackerConfig

    name = source_name(source)

    @contextlib.contextmanager
    def progress(total):
        with progress_bar(console) as bar:
            task = bar.add_task(f"{tracker} {name}", total=total)

            def on_frame(done: int, poses: dict) -> None:
                bar.update(task, completed=done)
                if jsonl:
                    for p in poses.values():
                        sys.stdout.write(json.dumps(p.to_json()) + "\n")
                    sys.stdout.flush()
                stop(done)

            yield on_frame

    cfg = SourceConfig(source, paths, model_units=model_units, force=force, tracker=tracker, checkpoint=checkpoint,
                       trace_iterations=viz_level == "iteration" and (viz or save is not None), reinit=reinit,
                       init=init, init_pose=init_pose, on_lost=on_lost, intrinsics=intrinsics,
                       depth_scale=depth_scale, depth_topic=depth_topic, info_topic=info_topic,
                       max_frames=max_frames, detector=detector,
                       tracker_config=TrackerConfig(points_per_segment=points, mask_scale=mask_scale, seed=seed,
                                                    init_noise_deg=init_noise[0], init_noise_mm=init_noise[1]))
    try:
        run = track_source_to_dir(cfg, out, make_tracker=Tracker, overwrite=overwrite, save=save,
                                  poses_out=poses_out, threads=threads, progress=progress,
                                  make_tracer=lambda: make_tracer(viz, save, f"track_{name}", viz_level, serve_cfg))
    except SourceOptionError as exc:  # e.g. --depth-scale with a bag: a usage error
        raise typer.BadParameter(exc.reason, param_hint=exc.option) from None
    if run.reason == STDOUT_CLOSED:  # nothing more reaches the closed pipe (nor Python's flush at exit)
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
    n, first_s, ms, tracer = run.frames, run.first_frame_s, run.ms_per_frame, run.tracer
    later = f", then {ms:.1f} ms/frame" if n > 1 else ""
    console.print(f"{n} frames: the first {first_s:.2f} s (start-up: surface grids, first render){later}; "
                  f"run directory: {run.out}" + (f"; poses: {poses_out}" if poses_out else ""), highlight=False)
    problems = report_health({tracker: run.rows})
    if run.status == "interrupted":
        if tracer is not None:
            tracer.close()
        if run.reason == STDOUT_CLOSED:
            console.print(f"stopped after frame {n}: {STDOUT_CLOSED} by its reader; partial results in {run.out}",
                          highlight=False, soft_wrap=True)
            raise typer.Exit(EXIT_STDOUT_CLOSED)
        console.print(f"interrupted at frame {n}; partial results in {run.out}")
        raise typer.Exit(exit_code())
    if tracer is not None:
        tracer.finish(console, serve=serve, seconds=serve_seconds)
    exit_if_nothing_tracked(problems, force)
