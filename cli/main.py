"""The ``trackagent`` command line: parses options, builds a config, calls one library
function, prints. All work happens in ``trackagent``; drawing happens in ``trackagent.viewers``.
"""

from __future__ import annotations

import contextlib
import logging
import math
import os
from pathlib import Path
from typing import List, Optional

import typer
from typer.core import TyperGroup
from trackagent.cli import demo as demo_cmds
from trackagent.cli import load as load_cmds
from trackagent.cli.bench import bench_cmd
from trackagent.cli.node import node_cmd, play_cmd
from trackagent.cli.common import (
    bind_option,
    check_checkpoint_taker,
    check_detector_use,
    check_trackers,
    console,
    exit_if_nothing_tracked,
    force_option,
    friendly,
    interrupt_hook,
    make_viz_tracer,
    progress_bar,
    refuse_unused,
    report_health,
    threads_option,
    viz_serve_config,
    warn_oversubscribed,
)
from trackagent.cli.options import MAX_POINTS, MODEL_UNITS, config_help, config_option, one_of
from trackagent.cli.train import calibrate_auto_cmd, train_cmd, train_detector_cmd
from trackagent.cli.view import view_cmd
from trackagent.run.config import DEFAULT_TRACKER, FRAMES, TRACKERS, RunConfig
from trackagent.track.policies import DEFAULT_LIVE

# Only typer and the standard-library config modules are imported above (not rich, numpy,
# torch, open3d, ...): `--version`, `--help` and usage errors answer at once. Each command
# imports the library after its options are checked (tests/test_startup.py).

class _Commands(TyperGroup):
    """The root command group: refuses an option given an empty value (``--out ''``, ``--model=``)
    before any command runs. No option of trackagent means anything by an empty string, and
    typer would turn an empty path into ``.``, the working directory. Arguments after
    ``--ros-args`` (rclpy's) or ``--`` are not looked at."""

    def parse_args(self, ctx, args):
        for flag, value in _option_values(args):
            if value == "":
                raise typer.BadParameter("an empty value: give one, or leave the option out for its default",
                                         param_hint=flag)
        return super().parse_args(ctx, args)


def _option_values(args: list[str]):
    """(flag, value) of each ``--flag=value`` and of each ``--flag`` followed by an empty word."""
    for i, arg in enumerate(args):
        if arg in ("--", "--ros-args"):
            return
        if arg.startswith("--") and "=" in arg:
            flag, value = arg.split("=", 1)
            yield flag, value
        elif arg.startswith("--") and i + 1 < len(args) and args[i + 1] == "":
            yield arg, ""


app = typer.Typer(add_completion=False, no_args_is_help=True, rich_markup_mode=None, cls=_Commands,
                  help="Depth-only 6D object pose tracking (TrackAgent toolkit).")
app.add_typer(load_cmds.app, name="load")
app.add_typer(demo_cmds.app, name="demo")
app.command("train")(train_cmd)
app.command("train-detector")(train_detector_cmd)
app.command("calibrate-auto")(calibrate_auto_cmd)
app.command("bench")(bench_cmd)
app.command("view")(view_cmd)
_EXTRA_ARGS = {"allow_extra_args": True, "ignore_unknown_options": True}  # --ros-args ... go to rclpy
app.command("node", context_settings=_EXTRA_ARGS)(friendly(node_cmd))
app.command("play", context_settings=_EXTRA_ARGS)(friendly(play_cmd))


def _version(value: bool) -> None:
    if value:
        from trackagent.runtime import git_revision, package_version

        print(f"trackagent {package_version()} (git {git_revision()})")
        raise typer.Exit()


@app.callback()
def main(verbose: bool = typer.Option(False, "--verbose", "-v", help="Debug logging."),
         version: bool = typer.Option(False, "--version", callback=_version, is_eager=True,
                                      help="Print the version and git revision, then exit.")):
    logging.basicConfig(level=logging.DEBUG if verbose else logging.WARNING,
                        format="%(levelname)s %(name)s: %(message)s")


def _init_noise(text: Optional[str]) -> tuple[float, float]:
    """``--init-noise DEG,MM`` as (degrees, mm); (0, 0) when not given; a usage error otherwise."""
    if not text:
        return 0.0, 0.0
    try:
        deg, mm = (float(x) for x in text.split(","))
    except ValueError:
        raise typer.BadParameter("use DEG,MM, e.g. --init-noise 5,10", param_hint="--init-noise")
    if not (math.isfinite(deg) and math.isfinite(mm) and deg >= 0 and mm >= 0):
        raise typer.BadParameter(f"{text!r}: the perturbation sizes must be finite and >= 0 (degrees, mm), "
                                 "e.g. --init-noise 5,10", param_hint="--init-noise")
    return deg, mm


def _run_config(tracker, reinit, init, frames, max_frames, objects, keyframes, init_noise, points,
                checkpoint=None, detector=None, mask_scale=1, seed=0):
    """The RunConfig of track / eval; a malformed option is a usage error, raised before any
    dataset is generated or heavy module imported."""
    from trackagent.data.ids import parse_ids
    from trackagent.track.config import TrackerConfig
    from trackagent.track.policies import parse_reinit_policy

    deg, mm = _init_noise(init_noise)
    if keyframes is not None and frames != "keyframes":
        raise typer.BadParameter(f"a keyframe list is read with --frames keyframes; --frames {frames} tracks every frame",
                                 param_hint="--keyframes")
    try:
        policy = parse_reinit_policy(reinit)  # parsed once, here at the edge; RunConfig keeps the object
    except ValueError as exc:
        raise typer.BadParameter(str(exc), param_hint="--reinit")
    check_detector_use(detector, policy)
    tc = TrackerConfig(points_per_segment=points, init_noise_deg=deg, init_noise_mm=mm, mask_scale=mask_scale,
                       seed=seed)
    return RunConfig(tracker=tracker, checkpoint=str(checkpoint) if checkpoint else None,
                     reinit=policy, detector=str(detector) if detector else None, init=init, frames=frames,
                     max_frames=max_frames, objects=tuple(parse_ids(objects)) if objects else None,
                     keyframes_file=str(keyframes) if keyframes else None, tracker_config=tc)


def _warn_detector_tracker(detector: Optional[Path], trackers) -> None:
    """A warning line when a --detector file was fitted on another tracker's rollouts than one of
    ``trackers`` (its probabilities are calibrated on that tracker's signals); unreadable files
    are left to the run's own check."""
    if detector is None:
        return
    from trackagent.errors import EvalError
    from trackagent.track.detector import LossDetector

    try:
        fitted = LossDetector.load(detector).tracker
    except EvalError:
        return
    other = [t for t in trackers if fitted and t != fitted]
    if other:
        console.print(f"warning: --detector {detector} was fitted on {fitted} rollouts, and is used here for "
                      f"{', '.join(other)}: its loss probabilities are calibrated on {fitted}'s signals "
                      f"(`trackagent train-detector --tracker {other[0]}` fits one)", highlight=False, soft_wrap=True,
                      markup=False)


def _ensure_dataset(name: str, scenes) -> None:
    """First use of a scene of the embedded dataset generates just that scene; a dataset given
    by path with meshes of its own gets a note that they are not read."""
    load_cmds.ensure_scenes(name, scenes)
    from trackagent.data.catalog import DATASET_NAMES, own_meshes_note

    note = own_meshes_note(name) if name not in DATASET_NAMES else None
    if note:
        console.print(note, highlight=False, soft_wrap=True, markup=False)


DEFAULT_DATASET = "ycbv-synth"
_DATASET_HELP = ("Dataset name (ycbv-synth, ycbv-replica, ycbv: folders of $TRACKAGENT_DATA, "
                 "else $XDG_CACHE_HOME/trackagent, else ~/.cache/trackagent) or a BOP root path.")
_OPT_DATASET = typer.Option(DEFAULT_DATASET, "--dataset", metavar="NAME|DIR", help=_DATASET_HELP)
_OPT_TRACK_DATASET = typer.Option(None, "--dataset", metavar="NAME|DIR",
                                  help=_DATASET_HELP + f" (Default: {DEFAULT_DATASET}; a dataset sequence only.)")
# The tracking options of track and eval: defaults and help are RunConfig's (and its
# TrackerConfig's), the configs they fill in.
_RUN = RunConfig()
_OPT_MAX_FRAMES = config_option(_RUN, "max_frames", "--max-frames", min=1, metavar="N")
_OPT_TRACKER = config_option(_RUN, "tracker", "--tracker", metavar="NAME")
_OPT_CHECKPOINT = config_option(_RUN, "checkpoint", "--checkpoint", metavar="FILE")
_OPT_REINIT = config_option(_RUN, "reinit", "--reinit", metavar="POLICY", default=None,
                            help=f"(Default: {_RUN.reinit}; a --sweep evaluates its grid and --references instead.)")
_OPT_DETECTOR = config_option(_RUN, "detector", "--detector", metavar="FILE")
_OPT_INIT = config_option(_RUN, "init", "--init", metavar="SOURCE")
_OPT_FRAMES = config_option(_RUN, "frames", "--frames", metavar="keyframes|all", callback=one_of(FRAMES))
_OPT_TRACK_FRAMES = config_option(_RUN, "frames", "--frames", metavar="keyframes|all", callback=one_of(FRAMES),
                                  default=None, help=f"(Default: {_RUN.frames}; a dataset sequence only.)")
_OPT_KEYS = config_option(_RUN, "keyframes_file", "--keyframes", metavar="FILE")
_OPT_NOISE = typer.Option(None, "--init-noise", metavar="DEG,MM",
                          help=f"Perturb every (re)init by DEG,MM: {config_help(_RUN, 'tracker_config.init_noise_deg')} "
                               f"{config_help(_RUN, 'tracker_config.init_noise_mm')}")
_OPT_POINTS = config_option(_RUN, "tracker_config.points_per_segment", "--points", min=1, max=MAX_POINTS, metavar="N",
                            help="(The agent's size is recorded in config.json.)")
_OPT_MASK_SCALE = config_option(_RUN, "tracker_config.mask_scale", "--mask-scale", min=1, metavar="N")
_OPT_OVERWRITE = typer.Option(False, "--overwrite", help="Replace an earlier run in --out (its files are removed) and an existing --save / --poses-out file.")
_OPT_BIND = bind_option()
_OPT_SERVE = typer.Option(False, "--serve", help="With --viz: keep serving the web viewer after tracking, also "
                          "without a terminal, until Ctrl+C (or --serve-seconds).")
_OPT_SERVE_S = typer.Option(None, "--serve-seconds", min=0.0, metavar="S",
                            help="With --viz: keep serving for at most S seconds after tracking (implies --serve).")


_OPT_SOURCE_HELP = ("Track from your own depth source instead of a dataset sequence: a depth-image folder, "
                    "a .bag / .mcap / .db3 file or ROS 2 bag folder, or realsense[:SERIAL|FILE].")


@app.command()
@friendly
def track(
    seq: Optional[str] = typer.Argument(None, metavar="[SEQ]", help="Sequence: 48, seq48 or 000048 (omit with --source)."),
    dataset: Optional[str] = _OPT_TRACK_DATASET,
    objects: Optional[str] = config_option(_RUN, "objects", "--objects", metavar="IDS", help="E.g. 1,6,14."),
    tracker: str = _OPT_TRACKER,
    checkpoint: Optional[Path] = _OPT_CHECKPOINT,
    reinit: Optional[str] = config_option(_RUN, "reinit", "--reinit", metavar="POLICY", default=None,
                                          help=f"Default: {_RUN.reinit} on a dataset, {DEFAULT_LIVE} with --source."),
    detector: Optional[Path] = _OPT_DETECTOR,
    init: Optional[str] = config_option(_RUN, "init", "--init", metavar="SOURCE", default=None,
                                        help=f"(Default: {_RUN.init} on a dataset; with --source: results:FILE, "
                                             "else --init-pose.)"),
    frames: Optional[str] = _OPT_TRACK_FRAMES,
    max_frames: Optional[int] = _OPT_MAX_FRAMES,
    keyframes: Optional[Path] = _OPT_KEYS,
    init_noise: Optional[str] = _OPT_NOISE,
    points: int = _OPT_POINTS,
    mask_scale: int = _OPT_MASK_SCALE,
    seed: int = config_option(_RUN, "tracker_config.seed", "--seed", min=0, metavar="N",
                              help="(Several seeds of one sequence: `trackagent eval --scenes S --seeds 0-9`.)"),
    model: Optional[List[str]] = typer.Option(
        None, "--model", metavar="MESH|ID=MESH", help="Mesh of your object (PLY/OBJ/STL), or ID=PATH; repeat for "
        "several objects (ids 1, 2, ... in order). On a dataset: one, with one --objects id."),
    model_units: str = typer.Option("mm", "--model-units", metavar="mm|cm|in|m", callback=one_of(MODEL_UNITS),
                                    help="Units of the --model mesh files' coordinates: mm | cm | in (inches) | m."),
    force: bool = force_option("a --model outside 5 mm .. 3 m (units check), a run that tracked nothing "
                               "(exit 0, not 3)"),
    source: Optional[str] = typer.Option(None, "--source", metavar="SOURCE", help=_OPT_SOURCE_HELP),
    intrinsics: Optional[Path] = typer.Option(None, "--intrinsics", metavar="FILE", help="Camera intrinsics JSON "
                                              "(fx, fy, cx, cy or a 3x3 K, or a BOP scene_camera.json); a folder's own intrinsics.json "
                                              "or scene_camera.json is used without it."),
    depth_scale: Optional[float] = typer.Option(None, "--depth-scale", metavar="MM", help="Folder images: mm per "
                                                "depth unit (default 1); a bag's encoding gives its own units."),
    depth_topic: Optional[str] = typer.Option(None, "--depth-topic", metavar="TOPIC", help="Bag: the depth Image "
                                              "topic (default: the first depth topic)."),
    info_topic: Optional[str] = typer.Option(None, "--info-topic", metavar="TOPIC", help="Bag: the CameraInfo "
                                             "topic (default: the depth topic's camera_info)."),
    init_pose: Optional[Path] = typer.Option(None, "--init-pose", metavar="FILE", help="With --source: the first "
                                             "frame's camera-from-model pose, metres: JSON 4x4 or {\"ID\": 4x4}, .npy, or text."),
    on_lost: Optional[str] = typer.Option(None, "--on-lost", metavar="hold|init-pose", help="With --source, when a "
                                          "reinit trigger fires: hold (keep tracking, record lost; the default) or "
                                          "init-pose (re-read --init-pose)."),
    poses_out: Optional[Path] = typer.Option(None, "--poses-out", metavar="FILE.csv", help="Write poses as a BOP "
                                             "results CSV, line by line (with --source: scene_id 0, im_id = frame index)."),
    jsonl: bool = typer.Option(False, "--jsonl", help="With --source: one JSON line per frame and object on stdout "
                               "(stamp, obj_id, 4x4, visibility, step size, events)."),
    viz: bool = typer.Option(False, "--viz", help="Open the Rerun viewer (web viewer when headless)."),
    bind: str = _OPT_BIND,
    serve: bool = _OPT_SERVE,
    serve_seconds: Optional[float] = _OPT_SERVE_S,
    save: Optional[Path] = typer.Option(None, "--save", metavar="FILE.rrd", help="Write a Rerun recording (.rrd)."),
    viz_level: Optional[str] = typer.Option(None, "--viz-level", metavar="frame|iteration",
                                            help="With --viz / --save: per frame (the default), or every alignment "
                                                 "iteration too."),
    out: Optional[Path] = typer.Option(None, "--out", metavar="DIR",
                                       help="Run directory (default runs/track_<seq>_<tracker>)."),
    overwrite: bool = _OPT_OVERWRITE,
    resume: bool = typer.Option(False, "--resume", help="Continue an interrupted run in --out after its last frame "
                                "(dataset sequences)."),
    threads: int = threads_option(),
):
    """Track the objects of one sequence and print its ADD / ADI AUC, or track your own
    objects from a depth source (--source, --model, --init-pose)."""
    if viz_level is not None and viz_level not in ("frame", "iteration"):
        raise typer.BadParameter("use frame or iteration", param_hint="--viz-level")
    if viz_level is not None and not (viz or save is not None):
        raise typer.BadParameter("sets the detail of --viz / --save; give one of them", param_hint="--viz-level")
    viz_level = viz_level or "frame"
    if not viz:
        refuse_unused({"--serve": serve, "--serve-seconds": serve_seconds is not None, "--bind": bind is not None},
                      "--viz")
    warn_oversubscribed(threads)
    check_trackers([tracker], "--tracker")
    check_checkpoint_taker(tracker, checkpoint)
    _warn_detector_tracker(detector, [tracker])
    if poses_out is not None and init and init.startswith("results:") and \
            Path(init[len("results:"):]).resolve() == poses_out.resolve():
        raise typer.BadParameter("is the --init results file this run reads its poses from: give another file",
                                 param_hint="--poses-out")
    if source is not None:
        if not source.strip():
            raise typer.BadParameter("give a depth-image folder, a bag / .mcap / .db3 file or realsense", param_hint="--source")
        if seq is not None:
            raise typer.BadParameter("give a sequence or --source, not both", param_hint="SEQ")
        if resume:
            raise typer.BadParameter("--resume continues a dataset sequence; a source is tracked afresh "
                                     "(--overwrite replaces the run)", param_hint="--resume")
        for given, name, why in ((objects, "--objects", "its objects are the --model meshes (ID=MESH for an id)"),
                                 (keyframes, "--keyframes", "every frame of a source is tracked (--max-frames N: the first N)"),
                                 (frames, "--frames", "every frame of a source is tracked (--max-frames N: the first N)"),
                                 (dataset, "--dataset", "the frames come from --source")):
            if given is not None:
                raise typer.BadParameter(f"is for dataset sequences, not --source: {why}", param_hint=name)
        if init is not None and not init.startswith("results:"):
            raise typer.BadParameter(f"{init!r}: a source has no ground truth; give --init results:FILE or "
                                     "--init-pose FILE", param_hint="--init")
        deg, mm = _init_noise(init_noise)
        from trackagent.cli.track_source import track_source

        track_source(source, models=model or [], model_units=model_units, force=force, tracker=tracker,
                     checkpoint=checkpoint, reinit=reinit or DEFAULT_LIVE, init=init,
                     init_pose=init_pose, on_lost=on_lost or "hold", intrinsics=intrinsics, depth_scale=depth_scale,
                     depth_topic=depth_topic, info_topic=info_topic, max_frames=max_frames, points=points,
                     mask_scale=mask_scale, seed=seed, init_noise=(deg, mm), detector=detector,
                     viz=viz, save=save, viz_level=viz_level, out=out, overwrite=overwrite, poses_out=poses_out,
                     jsonl=jsonl, threads=threads, serve_cfg=viz_serve_config(viz, bind) if viz else None,
                     serve=True if (serve or serve_seconds) else None, serve_seconds=serve_seconds,
                     make_tracer=make_viz_tracer)
        return
    if seq is None:
        raise typer.BadParameter("give a sequence (e.g. 48) or --source SOURCE", param_hint="SEQ")
    if init_pose is not None or jsonl or on_lost is not None:
        raise typer.BadParameter("--init-pose, --on-lost and --jsonl are for --source; on a dataset use --init "
                                 "gt | results:FILE", param_hint="--init-pose" if init_pose else "--jsonl" if jsonl
                                 else "--on-lost")
    dataset = dataset or DEFAULT_DATASET
    frames = frames or _RUN.frames
    from trackagent.data.ids import parse_scene

    scene_id = parse_scene(seq)
    cfg = _run_config(tracker, reinit or _RUN.reinit, init or _RUN.init, frames, max_frames, objects, keyframes, init_noise,
                      points, checkpoint, detector, mask_scale, seed)
    paths = _dataset_models(model, cfg.objects) if model else None
    serve_cfg = viz_serve_config(viz, bind)
    stop = interrupt_hook("frame")
    # the options are checked: now the library (numpy, the renderer; torch for the agent)
    from trackagent.run.source import track_sequence_run
    from trackagent.score.summary import table_markdown

    @contextlib.contextmanager
    def progress(total: int):
        with progress_bar(console) as bar:
            task = bar.add_task(f"{tracker} scene {scene_id}", total=total)
            first: list[int] = []  # frames done before this run (a resumed run's)

            def update(done: int, total: int) -> None:
                first[:] = first or [done]
                bar.update(task, completed=done, total=total)
                if done > first[0]:
                    stop(done - first[0])  # the interrupt hook counts this run's frames

            yield update

    run = track_sequence_run(dataset, scene_id, cfg, out, models=paths, model_units=model_units, force=force,
                             trace_iterations=viz_level == "iteration" and (viz or save is not None),
                             overwrite=overwrite, resume=resume, save=save, poses_out=poses_out, threads=threads,
                             prepare=lambda: _ensure_dataset(dataset, [scene_id]), progress=progress,
                             make_tracer=lambda: make_viz_tracer(viz, save, f"track_{scene_id}", viz_level, serve_cfg))
    summary, tracer = run.summary, run.tracer
    if any(o["samples"] for o in summary["trackers"][tracker]["objects"].values()):
        print(table_markdown(summary))
    t = summary["trackers"][tracker]
    console.print(f"{t['ms_per_frame']:.1f} ms/frame after the first (the first {t['first_frame_ms'] / 1000:.2f} s: "
                  f"start-up); run directory: {run.out}", highlight=False)
    problems = report_health({tracker: run.rows})
    if tracer is not None:
        tracer.log_summary(summary)
        tracer.finish(console, serve=True if (serve or serve_seconds) else None, seconds=serve_seconds)
    exit_if_nothing_tracked(problems, force)


def _dataset_models(model: List[str], objects) -> dict:
    """``--model`` on a dataset: one mesh, its id given (``ID=PATH``) or the one ``--objects`` id."""
    from trackagent.cli.track_source import parse_models

    if len(model) != 1:
        raise typer.BadParameter("on a dataset, give one --model (with one --objects id)", param_hint="--model")
    paths = parse_models(model)
    if "=" not in model[0]:
        if not objects or len(objects) != 1:
            raise typer.BadParameter("--model needs exactly one object id in --objects", param_hint="--model")
        paths = {objects[0]: paths[1]}
    return paths


@app.command("eval")
@friendly
def eval_(
    dataset: str = _OPT_DATASET,
    scenes: str = typer.Option("48-59", "--scenes", metavar="IDS", help="Scene ids, e.g. 48-59 or 48,50."),
    trackers: str = typer.Option(DEFAULT_TRACKER, "--trackers", metavar="NAMES",
                                 help=f"Comma-separated trackers: {', '.join(TRACKERS)}."),
    checkpoint: Optional[List[str]] = typer.Option(
        None, "--checkpoint", metavar="[TRACKER=]FILE",
        help="TRACKER=FILE (repeatable), or FILE for the single agent tracker; gn=FILE takes the points, "
             "grid and iterations of FILE's network."),
    reinit: Optional[str] = _OPT_REINIT,
    detector: Optional[Path] = _OPT_DETECTOR,
    init: str = _OPT_INIT,
    frames: str = _OPT_FRAMES,
    max_frames: Optional[int] = _OPT_MAX_FRAMES,
    keyframes: Optional[Path] = _OPT_KEYS,
    init_noise: Optional[str] = _OPT_NOISE,
    points: int = _OPT_POINTS,
    mask_scale: int = _OPT_MASK_SCALE,
    seeds: Optional[str] = typer.Option(
        None, "--seeds", metavar="IDS",
        help="Tracker seeds (init perturbation, sampled points), e.g. 0-9: every job runs once per seed and the "
             "table gives mean ± sd over seeds, 95 % intervals and paired differences. Default: seed 0 only."),
    out: Path = typer.Option(Path("runs/eval"), "--out", metavar="DIR", help="Output directory."),
    overwrite: bool = _OPT_OVERWRITE,
    resume: bool = typer.Option(False, "--resume", help="Continue an interrupted eval or sweep in --out: finished "
                                "jobs (tracker x reinit setting x scene) are kept, the rest re-run."),
    from_config: Optional[Path] = typer.Option(
        None, "--from", metavar="CONFIG.json",
        help="Re-run the evaluation recorded in an eval directory's config.json (other protocol options ignored)."),
    sweep: Optional[List[str]] = typer.Option(None, "--sweep", metavar="PARAM=A:B:N",
                                              help="Sweep a reinit threshold: vis_min=A:B:N, vis_tau=A:B:N (mm), "
                                                   "step_max=C:D:M; repeat for a grid."),
    references: Optional[str] = typer.Option(None, "--references", metavar="N,N,...",
                                             help="With --sweep: fixed reinit intervals to compare against (default "
                                                  "30,90,120)."),
    workers: Optional[int] = typer.Option(None, "--workers", min=1, metavar="N",
                                          help="Shorthand for --executor processes:N (workers x threads <= cores)."),
    executor: Optional[str] = typer.Option(None, "--executor", metavar="EXECUTOR",
                                           help="Where the (tracker, reinit, scene) jobs run: serial (default) | "
                                                "processes:N | ray | ray:ADDRESS (docs/cluster.md)."),
    worker_data: str = typer.Option("path", "--worker-data", metavar="path|render",
                                    help="How workers get the dataset: path (every worker sees it) | render "
                                         "(synthetic / replica scenes rendered on the worker)."),
    force: bool = force_option("a tracker that tracked nothing (exit 0, not 3)"),
    threads: int = threads_option(),
):
    """Evaluate trackers over scenes: BOP results CSVs, summary.json and a Table-1-style table.

    With --sweep, evaluate every reinit setting of the grid instead and write the trade-off
    table and the reinits-vs-AUC plot (the paper's Fig. 3 analog).
    """
    if sweep and reinit is not None:
        raise typer.BadParameter("a sweep evaluates the policies of its grid (--sweep) and its --references "
                                 "(every:N), not --reinit: drop --reinit", param_hint="--reinit")
    if from_config is None:  # the protocol options, checked before anything is loaded
        from trackagent.data.ids import parse_ids

        names = tuple(t.strip() for t in trackers.split(",") if t.strip())
        if not names:
            raise typer.BadParameter("name at least one tracker, e.g. --trackers trackagent,icp",
                                     param_hint="--trackers")
        check_trackers(names, "--trackers")
        _warn_detector_tracker(detector, names)
        protocol = dict(dataset=dataset, scenes=tuple(parse_ids(scenes)), trackers=names,
                        run=_run_config(names[0], reinit or _RUN.reinit, init, frames, max_frames, None, keyframes,
                                        init_noise, points, detector=detector, mask_scale=mask_scale),
                        checkpoints=_checkpoints(checkpoint or [], names), seeds=_seeds(seeds))
    from trackagent.eval.evaluate import EvalConfig, eval_config_from_dict, evaluate
    from trackagent.eval.executors import check_executor, executor_option
    from trackagent.run.rundir import RunLock, check_run_dir, prepare_run_dir
    from trackagent.runtime import check_parallelism, provenance, set_threads

    if references is not None and not sweep:
        raise typer.BadParameter("the fixed intervals a --sweep is compared against; give a --sweep", param_hint="--references")
    spec = executor_option(executor, workers)
    check_parallelism(spec.workers if spec.kind == "processes" else 1, threads)
    check_executor(spec)
    recorded = None
    if from_config is not None:
        recorded = _read_recorded_eval(from_config)
        cfg = eval_config_from_dict(recorded["eval"])
    else:
        cfg = EvalConfig(**protocol)
    previous = None if (sweep and resume) else check_run_dir(out, overwrite, resume)
    set_threads(threads)
    _ensure_dataset(cfg.dataset, cfg.scenes)
    if sweep:
        with RunLock(out):
            _sweep(cfg, sweep, references, spec, resume, worker_data, out, overwrite)
        return
    bar = progress_bar(console)
    task = bar.add_task(f"eval jobs on {spec.label}", total=None)
    stop = interrupt_hook("job")

    def progress(label, done, total):
        bar.start()  # on the first frame: no bar for a run refused during its checks
        bar.update(task, description=label, completed=done, total=total)
        stop(done)

    try:
        with RunLock(out):  # one run per output folder
            summary = evaluate(cfg, out, progress, executor=spec, resume=previous, worker_data=worker_data,
                               provenance=provenance(), before_work=None if resume else lambda: prepare_run_dir(out, overwrite),
                               expect=recorded)
    finally:
        bar.stop()
    if previous is not None and previous.get("status") == "complete":
        console.print(f"{out} was complete: with the same settings nothing was re-run (its summary is recomputed)")
    from trackagent.score.summary import table_markdown

    print(table_markdown(summary))
    console.print(f"wrote {out}/summary.json, {out}/table.md and results_<tracker>.csv")
    from trackagent.score.records import read_records

    problems = report_health({name: read_records(out / f"records_{name}.csv") for name in cfg.trackers
                              if (out / f"records_{name}.csv").exists()})
    exit_if_nothing_tracked(problems, force)


def _read_recorded_eval(path: Path) -> dict:
    """An eval directory's config.json (given the file or the directory)."""
    import json

    from trackagent.score.records import RunError

    path = path / "config.json" if path.is_dir() else path
    try:
        conf = json.loads(path.read_text())
        conf["eval"]["run"]
        return conf
    except OSError:
        raise RunError(f"--from {path}: no such file; give an eval directory's config.json") from None
    except (ValueError, KeyError, TypeError):
        raise RunError(f"--from {path}: not the config.json of a `trackagent eval` run") from None


def _seeds(text: Optional[str]) -> tuple:
    """``--seeds 0-9`` / ``0,3,5`` as a tuple of distinct seeds (empty: the default seed)."""
    from trackagent.data.ids import parse_ids
    from trackagent.errors import EvalError

    if text is None:
        return ()
    try:
        return tuple(parse_ids(text))  # refuses a seed named twice
    except EvalError as exc:
        raise typer.BadParameter(f"{exc}; e.g. --seeds 0-9", param_hint="--seeds")


def _checkpoints(specs: List[str], trackers) -> tuple:
    """``--checkpoint [TRACKER=]FILE`` pairs: an agent tracker's network, or (named) a gn
    tracker's points, grid and iterations (its weights unused)."""
    from trackagent.run.config import AGENT_TRACKERS, GN_TRACKERS

    agents = [t for t in trackers if t in AGENT_TRACKERS]
    takers = agents + [t for t in trackers if t in GN_TRACKERS]
    out = []
    for spec in specs:
        name, sep, path = spec.partition("=")
        if not sep:
            if len(agents) != 1:
                raise typer.BadParameter(f"{spec!r}: with {len(agents)} agent trackers, name one: TRACKER=PATH",
                                         param_hint="--checkpoint")
            name, path = agents[0], spec
        if name not in takers:
            raise typer.BadParameter(f"{name!r} is not an agent or gn tracker of --trackers", param_hint="--checkpoint")
        if name in dict(out):
            raise typer.BadParameter(f"{name!r} is given two checkpoints", param_hint="--checkpoint")
        out.append((name, path))
    return tuple(out)


@app.command()
@friendly
def compare(
    run_dirs: List[Path] = typer.Argument(..., metavar="RUN_DIR...",
                                          help="Run directories of `track --out` or `eval --out` (or sweep settings)."),
    trackers: Optional[str] = typer.Option(None, "--trackers", metavar="NAMES",
                                           help="Compare only these trackers of the runs (comma-separated)."),
    json_out: Optional[Path] = typer.Option(None, "--json", metavar="FILE.json",
                                            help="Also write the comparison (summary.json's shape) here."),
    overwrite: bool = typer.Option(False, "--overwrite", help="Replace an existing --json file."),
):
    """Compare runs made apart as one evaluation: each tracker's AUC with its 95 % interval and
    every pair's paired difference and verdict. Refuses runs of different datasets, scenes,
    frames, objects, initialisation or seeds."""
    from trackagent.eval.compare import compare_runs
    from trackagent.files import write_json
    from trackagent.run.rundir import check_output_file
    from trackagent.score.summary import table_markdown

    names = tuple(t.strip() for t in trackers.split(",") if t.strip()) if trackers else None
    if json_out is not None:
        check_output_file(json_out, "--json", ".json", overwrite)
    summary = compare_runs(run_dirs, names)
    print(table_markdown(summary))
    if json_out is not None:
        json_out.parent.mkdir(parents=True, exist_ok=True)  # as bench / train-detector do
        write_json(json_out, summary)
        console.print(f"wrote {json_out}")


@app.command()
@friendly
def inspect(
    run_dir: Path = typer.Argument(..., metavar="DIR",
                                   help="A run directory (`track --out`), an eval or a sweep directory."),
    tracker: Optional[str] = typer.Option(None, "--tracker", metavar="NAME",
                                          help="In an eval directory: the tracker whose records to inspect."),
    threshold_mm: Optional[float] = typer.Option(None, "--threshold-mm", min=0.0, metavar="MM",
                                                 help="ADD error that counts as a failure (default 50)."),
    open_case: Optional[int] = typer.Option(None, "--open", metavar="K", help="Replay failure case K into Rerun."),
    margin: Optional[int] = typer.Option(None, "--margin", min=0, metavar="N",
                                         help="With --open: frames replayed before and after the case (default 5)."),
    save: Optional[Path] = typer.Option(None, "--save", metavar="FILE.rrd",
                                        help="With --open: write the replay to an .rrd instead of viewing."),
    bind: str = _OPT_BIND,
    plot: bool = typer.Option(False, "--plots", help="Write per-object error / visibility plots (PNG) into the run's plots/."),
    overwrite: bool = typer.Option(False, "--overwrite", help="Replace an existing --save file."),
):
    """List a run's failure cases (error windows, events, reinits); replay or plot them."""
    from rich.console import Console
    from rich.table import Table

    from trackagent.run.inspection import failure_cases, replay_window
    from trackagent.run.rundir import check_output_dir, check_output_file
    from trackagent.score.records import TrackerNotInRun, find_records, read_records

    if open_case is None:
        refuse_unused({"--margin": margin is not None, "--save": save is not None, "--bind": bind is not None},
                      "--open K")
    elif save is not None and bind is not None:
        raise typer.BadParameter("with --save the replay is written to the file, not served: leave --bind out",
                                 param_hint="--bind")
    if (run_dir / "sweep.json").is_file():
        for flag, given in (("--tracker", tracker is not None), ("--threshold-mm", threshold_mm is not None),
                            ("--open", open_case is not None), ("--plots", plot)):
            if given:
                raise typer.BadParameter(f"{run_dir} is a sweep: inspect replots its table only; inspect one setting's "
                                         f"run, {run_dir}/runs/<setting>, with {flag}", param_hint=flag)
        _replot_sweep(run_dir)
        return
    try:
        records = find_records(run_dir, tracker)
    except TrackerNotInRun as exc:
        raise typer.BadParameter(str(exc), param_hint="--tracker") from None
    base = records.parent
    plots = base / "plots"
    if records.name.startswith("records_"):  # an eval directory: one plot folder per tracker
        plots = plots / records.stem[len("records_"):]
    if save is not None:
        check_output_file(save, "--save", ".rrd", overwrite)
    elif overwrite:
        raise typer.BadParameter("replaces an existing --save file; give --save FILE.rrd, or leave it out",
                                 param_hint="--overwrite")
    rows = read_records(records)
    if not rows:
        raise typer.BadParameter(f"{records} holds no rows (a run stopped before its first frame?)", param_hint="DIR")
    if plot:
        check_output_dir(plots, "--plots into")
        from trackagent.run.rundir import foreign_files
        from trackagent.viewers.plots import run_plot_name

        mine = foreign_files(base, [plots / run_plot_name(o, s) for s, o in {(r.scene_id, r.obj_id) for r in rows}])
        if mine:
            raise typer.BadParameter(f"{mine[0]} exists and trackagent did not write it: move it, or plot into "
                                     "another run's folder", param_hint="--plots")
    threshold_mm = 50.0 if threshold_mm is None else threshold_mm
    cases = failure_cases(rows, threshold_mm / 1000.0)
    table = Table(title=f"failure cases in {records} (ADD > {threshold_mm:g} mm, events, reinits)")
    for col in ("#", "scene", "object", "kind", "frames (im_id)", "detail"):
        table.add_column(col)
    for k, c in enumerate(cases):
        table.add_row(str(k), str(c.scene_id), str(c.obj_id), c.kind, f"{c.start_im}-{c.end_im}", c.detail)
    Console(emoji=False).print(table)
    if rows and not any(math.isfinite(r.add_mm) for r in rows):
        console.print("note: this run has no ground truth (a --source run): its ADD is unknown, so its failure cases "
                      "are its events and reinits only; its health line's 'judged lost' is the estimate without ground "
                      "truth", highlight=False)
    if not cases:
        console.print("no failure cases")
    _print_object_intervals(base, records)
    if open_case is not None:
        from trackagent.run.rundir import read_config

        conf = read_config(base) or {}
        if conf.get("source_arg"):
            raise typer.BadParameter(f"{base} tracked a source ({conf['source_arg']}), not a dataset sequence: a replay "
                                     "re-tracks from the dataset; run `trackagent track --source ... --viz` over the "
                                     "frames instead", param_hint="--open")
        if not cases:
            raise typer.BadParameter("there are no failure cases to open", param_hint="--open")
        if not 0 <= open_case < len(cases):
            raise typer.BadParameter(f"there are {len(cases)} failure cases (0..{len(cases) - 1})",
                                     param_hint="--open")
        case = cases[open_case]
        serve_cfg = viz_serve_config(save is None, bind)
        replay = replay_window(records if tracker else run_dir, case, 5 if margin is None else margin, tracker=tracker,
                               plan_only=True)
    if plot:
        from trackagent.viewers.plots import plot_run

        policy = _policy_of(base, tracker)
        paths = plot_run(rows, plots, vis_threshold=policy and policy.visibility_threshold,
                         step_threshold=policy and policy.step_threshold)
        from trackagent.run.rundir import note_files

        note_files(base, paths)  # --overwrite of the run removes them, and only them
        console.print(f"wrote {len(paths)} plot(s) to {plots}")
    if open_case is not None:
        from trackagent.track.tracing import FrameCounter, TracerList

        tracer = make_viz_tracer(save is None, save, f"inspect_{case.scene_id}_{open_case}", "iteration", serve_cfg)
        try:
            with progress_bar(console) as bar:
                task = bar.add_task(f"replay case {open_case}", total=None)
                replay(TracerList([FrameCounter(lambda n: bar.update(task, completed=n)), tracer]))
        except BaseException:
            tracer.close()
            if save is not None:
                save.unlink(missing_ok=True)
            raise
        tracer.finish(console)


def _print_object_intervals(base: Path, records: Path) -> None:
    """The run's objects and scenes with their intervals, worst first (from summary.json)."""
    import json

    from trackagent.score.records import tracker_of
    from trackagent.score.summary import objects_markdown

    try:
        summary = json.loads((base / "summary.json").read_text())
    except (OSError, ValueError):
        return
    name = tracker_of(records)
    if name in summary.get("trackers", {}):
        print(objects_markdown(summary, name))


def _sweep(cfg, specs, references, executor, resume, worker_data, out, overwrite) -> None:
    from trackagent.viewers.plots import plot_sweep

    from trackagent.eval.sweep import (
        SweepConfig,
        check_sweep_resume,
        parse_sweep,
        run_sweep,
        sweep_markdown,
    )
    from trackagent.run.rundir import prepare_run_dir

    try:
        refs = tuple(int(x) for x in (references or "30,90,120").split(",") if x.strip())
    except ValueError:
        raise typer.BadParameter("use whole numbers, e.g. 30,90,120", param_hint="--references")
    scfg = SweepConfig(base=cfg, sweeps=tuple(parse_sweep(s) for s in specs), references=refs,
                       executor=executor, worker_data=worker_data)
    if resume:
        check_sweep_resume(out, scfg)
    else:
        prepare_run_dir(out, overwrite)  # --overwrite removes the earlier run's files, an eval's too
    with progress_bar(console) as bar:
        task = bar.add_task("sweep jobs", total=None)

        def progress(done, total):
            bar.update(task, description=f"sweep: {total} jobs on {executor.label}", completed=done, total=total)

        rows = run_sweep(scfg, out, progress=progress, resume=resume)
    from trackagent.run.rundir import SWEEP_FIGURE

    path = plot_sweep(rows, out / SWEEP_FIGURE)
    print(sweep_markdown(rows))
    console.print(f"wrote {out}/sweep.json, {out}/sweep.md and {path}")


def _policy_of(run_dir: Path, tracker: Optional[str] = None):
    """The reinit policy a run or eval directory was made with (None when unknown)."""
    import json

    from trackagent.track.reinit import parse_reinit_policy

    cfg = run_dir / "config.json"
    try:
        conf = json.loads(cfg.read_text())
    except (OSError, ValueError):
        return None
    reinit = conf.get("reinit") or conf.get("run", {}).get("reinit", "none")
    try:
        return parse_reinit_policy(reinit)
    except ValueError:
        return None


def _replot_sweep(sweep_dir: Path) -> None:
    from trackagent.viewers.plots import plot_sweep

    from trackagent.eval.sweep import read_sweep

    _, rows = read_sweep(sweep_dir)
    from trackagent.run.rundir import SWEEP_FIGURE

    path = plot_sweep(rows, sweep_dir / SWEEP_FIGURE)
    print((sweep_dir / "sweep.md").read_text() if (sweep_dir / "sweep.md").is_file() else "")
    console.print(f"wrote {path}")


def run() -> None:
    """The console script: ``app()``, but after Ctrl-C (everything written and closed by
    then) leave at once instead of tearing down torch / EGL / open3d (1-2 s on 2 busy cores).
    SIGTERM is handled like Ctrl-C (exit 143), and SIGINT also when inherited as ignored."""
    from trackagent.cli import signals

    signals.install()
    try:
        app()
    except SystemExit as exc:
        signals.quiet_teardown()  # the work is done: a signal from here on ends the process, no traceback
        if exc.code in signals.INTERRUPT_CODES:
            import sys

            sys.stdout.flush()
            sys.stderr.flush()
            os._exit(exc.code)
        raise


if __name__ == "__main__":  # pragma: no cover
    run()
