"""The ``trackagent`` command line: parses options, builds a config, calls one library
function, prints. All work happens in ``trackagent``; drawing happens in ``trackagent.viewers``.
"""

from __future__ import annotations

import logging
from pathlib import Path
from typing import List, Optional

import typer
from rich.console import Console
from . import demo as demo_cmds
from . import load as load_cmds
from .common import console, friendly, progress_bar
from .bench import bench_cmd
from .train import train_cmd

app = typer.Typer(add_completion=False, no_args_is_help=True,
                  help="Depth-only 6D object pose tracking (TrackAgent toolkit).")
app.add_typer(load_cmds.app, name="load")
app.add_typer(demo_cmds.app, name="demo")
app.command("train")(train_cmd)
app.command("bench")(bench_cmd)


@app.callback()
def main(verbose: bool = typer.Option(False, "--verbose", "-v", help="Debug logging.")):
    logging.basicConfig(level=logging.DEBUG if verbose else logging.WARNING,
                        format="%(levelname)s %(name)s: %(message)s")


def _run_config(tracker, reinit, init, frames, max_frames, objects, keyframes, init_noise, points,
                checkpoint=None):
    from trackagent.evaluate import RunConfig, parse_ids
    from trackagent.tracker import TrackerConfig

    deg = mm = 0.0
    if init_noise:
        try:
            deg, mm = (float(x) for x in init_noise.split(","))
        except ValueError:
            raise typer.BadParameter("use DEG,MM, e.g. --init-noise 5,10", param_hint="--init-noise")
    from trackagent.reinit import parse_reinit_policy

    try:
        parse_reinit_policy(reinit)
    except ValueError as exc:
        raise typer.BadParameter(str(exc), param_hint="--reinit")
    tc = TrackerConfig(points_per_segment=points, init_noise_deg=deg, init_noise_mm=mm)
    return RunConfig(tracker=tracker, checkpoint=str(checkpoint) if checkpoint else None,
                     reinit=reinit, init=init, frames=frames,
                     max_frames=max_frames, objects=tuple(parse_ids(objects)) if objects else None,
                     keyframes_file=str(keyframes) if keyframes else None, tracker_config=tc)


def _ensure_dataset(name: str, scenes) -> None:
    """First use of a scene of the embedded dataset generates just that scene."""
    load_cmds.ensure_scenes(name, scenes)


_OPT_DATASET = typer.Option("ycbv-synth", "--dataset", help="Dataset name or BOP root path.")
_OPT_MAX_FRAMES = typer.Option(None, "--max-frames", min=1, help="Track at most N frames per sequence.")
_OPT_TRACKER = typer.Option("trackagent", "--tracker",
                            help="Pose updater: trackagent (shipped checkpoint) | reg | ref | early | late | icp.")
_OPT_CHECKPOINT = typer.Option(None, "--checkpoint", help="Agent checkpoint (default: the shipped one).")
_OPT_REINIT = typer.Option("every:30", "--reinit",
                           help="none | every:N | visibility[:TAU_MM,MIN_FRACTION] | auto[:TAU_MM,MIN_FRACTION,WINDOW,STEP_MAX]")
_OPT_INIT = typer.Option("gt", "--init", help="Reinit source: gt | results:FILE (BOP results CSV).")
_OPT_FRAMES = typer.Option("keyframes", "--frames", help="keyframes | all")
_OPT_KEYS = typer.Option(None, "--keyframes", help="Keyframe list (YCB-V toolbox keyframe.txt).")
_OPT_NOISE = typer.Option(None, "--init-noise", help="Perturb every (re)init by DEG,MM.")
_OPT_POINTS = typer.Option(1024, "--points", help="Observed points sampled per object (ICP; the agent "
                           "uses its checkpoint's size).")


_OPT_SOURCE_HELP = ("Track from your own depth source instead of a dataset sequence: a depth-image folder, "
                    "a .bag / .mcap / .db3 file or ROS 2 bag folder, or realsense[:SERIAL|FILE].")


@app.command()
@friendly
def track(
    seq: Optional[str] = typer.Argument(None, help="Sequence: 48, seq48 or 000048 (omit with --source)."),
    dataset: str = _OPT_DATASET,
    objects: Optional[str] = typer.Option(None, "--objects", help="Object ids, e.g. 1,6,14."),
    tracker: str = _OPT_TRACKER,
    checkpoint: Optional[Path] = _OPT_CHECKPOINT,
    reinit: Optional[str] = typer.Option(None, "--reinit", help=_OPT_REINIT.help + " Default: every:30 on a "
                                         "dataset, auto with --source."),
    init: str = _OPT_INIT,
    frames: str = _OPT_FRAMES,
    max_frames: Optional[int] = _OPT_MAX_FRAMES,
    keyframes: Optional[Path] = _OPT_KEYS,
    init_noise: Optional[str] = _OPT_NOISE,
    points: int = _OPT_POINTS,
    model: Optional[List[str]] = typer.Option(
        None, "--model", help="Mesh of your object (PLY/OBJ/STL), or ID=PATH; repeat for several objects "
        "(ids 1, 2, ... in order). On a dataset: one --objects id."),
    model_units: str = typer.Option("mm", "--model-units", help="Units of --model: mm | m."),
    source: Optional[str] = typer.Option(None, "--source", help=_OPT_SOURCE_HELP),
    intrinsics: Optional[Path] = typer.Option(None, "--intrinsics", help="Camera intrinsics JSON (fx, fy, cx, cy "
                                              "or a 3x3 K, or a BOP scene_camera.json); needed for a folder."),
    depth_scale: Optional[float] = typer.Option(None, "--depth-scale", help="Folder images: mm per depth unit "
                                                "(default 1)."),
    depth_topic: Optional[str] = typer.Option(None, "--depth-topic", help="Bag: the depth Image topic "
                                              "(default: the first depth topic)."),
    info_topic: Optional[str] = typer.Option(None, "--info-topic", help="Bag: the CameraInfo topic "
                                             "(default: the depth topic's camera_info)."),
    init_pose: Optional[Path] = typer.Option(None, "--init-pose", help="First frame's camera-from-model pose, "
                                             "metres: JSON 4x4 or {\"ID\": 4x4}, .npy, or text."),
    on_lost: str = typer.Option("hold", "--on-lost", help="With --source, when a reinit trigger fires: hold "
                                "(keep tracking, record lost) | init-pose (re-read --init-pose)."),
    poses_out: Optional[Path] = typer.Option(None, "--poses-out", help="Write poses as a BOP results CSV, "
                                             "line by line (with --source: scene_id 0, im_id = frame index)."),
    jsonl: bool = typer.Option(False, "--jsonl", help="With --source: one JSON line per frame and object "
                               "on stdout (stamp, obj_id, 4x4, visibility, step size, events)."),
    viz: bool = typer.Option(False, "--viz", help="Open the Rerun viewer (web viewer when headless)."),
    save: Optional[Path] = typer.Option(None, "--save", help="Write a Rerun recording (.rrd)."),
    viz_level: str = typer.Option("frame", "--viz-level", help="Viewer detail: frame | iteration."),
    out: Optional[Path] = typer.Option(None, "--out", help="Run directory (default runs/track_<seq>_<tracker>)."),
):
    """Track the objects of one sequence and print its ADD / ADI AUC, or track your own
    objects from a depth source (--source, --model, --init-pose)."""
    if source is not None:
        if seq is not None:
            raise typer.BadParameter("give a sequence or --source, not both", param_hint="SEQ")
        from .track_source import track_source

        track_source(source, models=model or [], model_units=model_units, tracker=tracker, checkpoint=checkpoint,
                     reinit=reinit or "auto", init=None if init == "gt" else init, init_pose=init_pose,
                     on_lost=on_lost, intrinsics=intrinsics, depth_scale=depth_scale, depth_topic=depth_topic,
                     info_topic=info_topic, max_frames=max_frames, points=points, viz=viz, save=save,
                     viz_level=viz_level, out=out, poses_out=poses_out, jsonl=jsonl, make_tracer=_make_viz_tracer)
        return
    if seq is None:
        raise typer.BadParameter("give a sequence (e.g. 48) or --source SOURCE", param_hint="SEQ")
    if init_pose is not None or jsonl:
        raise typer.BadParameter("--init-pose and --jsonl are for --source; on a dataset use --init "
                                 "gt | results:FILE", param_hint="--init-pose" if init_pose else "--jsonl")
    from trackagent.evaluate import open_dataset, parse_scene, plan_sequence, run_plan, save_run, summarise, table_markdown
    from trackagent.tracing import FrameCounter, TracerList
    from trackagent.objects import load_mesh_object

    scene_id = parse_scene(seq)
    cfg = _run_config(tracker, reinit or "every:30", init, frames, max_frames, objects, keyframes, init_noise,
                      points, checkpoint)
    models = None
    if model:
        from .track_source import parse_models

        if len(model) != 1:
            raise typer.BadParameter("on a dataset, give one --model (with one --objects id)", param_hint="--model")
        paths = parse_models(model)
        if "=" not in model[0]:
            if not cfg.objects or len(cfg.objects) != 1:
                raise typer.BadParameter("--model needs exactly one object id in --objects", param_hint="--model")
            paths = {cfg.objects[0]: paths[1]}
        models = {oid: load_mesh_object(p, model_units, oid) for oid, p in paths.items()}
    _ensure_dataset(dataset, [scene_id])
    if viz_level not in ("frame", "iteration"):
        raise typer.BadParameter("use frame or iteration", param_hint="--viz-level")
    from trackagent.evaluate import make_updater

    updater = make_updater(tracker, trace_iterations=viz_level == "iteration" and (viz or save is not None),
                           checkpoint=checkpoint)
    plan = plan_sequence(open_dataset(dataset), scene_id, cfg, models=models, updater=updater)
    tracer = _make_viz_tracer(viz, save, f"track_{scene_id}", viz_level)
    out = out or Path("runs") / f"track_{scene_id:06d}_{tracker}"
    with progress_bar(console) as bar:
        task = bar.add_task(f"{tracker} scene {scene_id}", total=len(plan.frame_ids))
        counter = FrameCounter(lambda n: bar.update(task, completed=n))
        run = run_plan(plan, TracerList([counter] + ([tracer] if tracer else [])))
    save_run(run, out)
    if poses_out is not None:
        from trackagent.bop import write_results_csv
        from trackagent.evaluate import result_rows

        write_results_csv(poses_out, result_rows(run))
    summary = summarise({tracker: run.rows}, {tracker: run.ms_per_frame}, dataset, cfg)
    from trackagent.runs import write_json

    write_json(out / "summary.json", summary)
    if any(r.gt is not None for r in run.rows):
        print(table_markdown(summary))
    console.print(f"{len(run.records)} frames, {run.ms_per_frame:.1f} ms/frame; run directory: {out}")
    if tracer is not None:
        tracer.finish(console)


def _make_viz_tracer(viz: bool, save: Optional[Path], name: str, level: str = "frame"):
    if not viz and save is None:
        return None
    from trackagent.viewers.rerun_tracer import RerunTracer

    if save is not None:
        save.parent.mkdir(parents=True, exist_ok=True)
    tracer = RerunTracer(name, save=save, viz=viz, level=level)
    if tracer.url:
        console.print(f"Rerun web viewer (live): [bold]{tracer.url}[/]")
    return tracer


@app.command("eval")
@friendly
def eval_(
    dataset: str = _OPT_DATASET,
    scenes: str = typer.Option("48-59", "--scenes", help="Scene ids, e.g. 48-59 or 48,50."),
    trackers: str = typer.Option("trackagent", "--trackers",
                                 help="Comma-separated trackers: trackagent, reg, ref, early, late, icp."),
    checkpoint: Optional[List[str]] = typer.Option(
        None, "--checkpoint", help="TRACKER=PATH (repeatable), or PATH for the single agent tracker."),
    reinit: str = _OPT_REINIT,
    init: str = _OPT_INIT,
    frames: str = _OPT_FRAMES,
    max_frames: Optional[int] = _OPT_MAX_FRAMES,
    keyframes: Optional[Path] = _OPT_KEYS,
    init_noise: Optional[str] = _OPT_NOISE,
    points: int = _OPT_POINTS,
    out: Path = typer.Option(Path("runs/eval"), "--out", help="Output directory."),
    sweep: Optional[List[str]] = typer.Option(None, "--sweep", help="Sweep a reinit threshold: vis_min=A:B:N, vis_tau=A:B:N (mm), step_max=C:D:M; repeat for a grid."),
    references: str = typer.Option("30,90,120", "--references", help="With --sweep: fixed reinit intervals to compare against."),
    workers: Optional[int] = typer.Option(None, "--workers", min=1, help="Shorthand for --executor processes:N."),
    executor: Optional[str] = typer.Option(None, "--executor", help="Where the (tracker, reinit, scene) jobs run: "
                                           "serial (default) | processes:N | ray | ray:ADDRESS (docs/cluster.md)."),
    resume: bool = typer.Option(False, "--resume", help="Skip the jobs finished by an earlier run into --out."),
    worker_data: str = typer.Option("path", "--worker-data", help="How workers get the dataset: path (every "
                                    "worker sees it) | render (synthetic / replica scenes rendered on the worker)."),
):
    """Evaluate trackers over scenes: BOP results CSVs, summary.json and a Table-1-style table.

    With --sweep, evaluate every reinit setting of the grid instead and write the trade-off
    table and the reinits-vs-AUC plot (the paper's Fig. 3 analog).
    """
    from trackagent.evaluate import EvalConfig, evaluate, parse_ids
    from trackagent.executors import check_executor, executor_option

    spec = executor_option(executor, workers)
    check_executor(spec)
    names = tuple(t.strip() for t in trackers.split(",") if t.strip())
    cfg = EvalConfig(dataset=dataset, scenes=tuple(parse_ids(scenes)), trackers=names,
                     run=_run_config(names[0], reinit, init, frames, max_frames, None, keyframes,
                                     init_noise, points),
                     checkpoints=_checkpoints(checkpoint or [], names))
    _ensure_dataset(dataset, cfg.scenes)
    if sweep:
        _sweep(cfg, sweep, references, spec, resume, worker_data, out)
        return
    with progress_bar(console) as bar:
        task = bar.add_task(f"eval jobs on {spec.label}", total=None)

        def progress(label, done, total):
            bar.update(task, description=label, completed=done, total=total)

        summary = evaluate(cfg, out, progress, executor=spec, resume=resume, worker_data=worker_data)
    from trackagent.evaluate import table_markdown

    print(table_markdown(summary))
    console.print(f"wrote {out}/summary.json, {out}/table.md and results_<tracker>.csv")


def _checkpoints(specs: List[str], trackers) -> tuple:
    from trackagent.evaluate import AGENT_TRACKERS

    agents = [t for t in trackers if t in AGENT_TRACKERS]
    out = []
    for spec in specs:
        name, sep, path = spec.partition("=")
        if not sep:
            if len(agents) != 1:
                raise typer.BadParameter(f"{spec!r}: with {len(agents)} agent trackers, name one: TRACKER=PATH",
                                         param_hint="--checkpoint")
            name, path = agents[0], spec
        if name not in agents:
            raise typer.BadParameter(f"{name!r} is not an agent tracker of --trackers", param_hint="--checkpoint")
        out.append((name, path))
    return tuple(out)


@app.command()
@friendly
def inspect(
    run_dir: Path = typer.Argument(..., help="A run directory (`track --out`), an eval or a sweep directory."),
    threshold_mm: float = typer.Option(50.0, "--threshold-mm", help="ADD error that counts as a failure."),
    open_case: Optional[int] = typer.Option(None, "--open", help="Replay failure case K into Rerun."),
    margin: int = typer.Option(5, "--margin", help="Frames replayed before and after the case."),
    save: Optional[Path] = typer.Option(None, "--save", help="With --open: write the replay to an .rrd instead of viewing."),
    plot: bool = typer.Option(False, "--plot", help="Write per-object error / visibility plots (PNG)."),
):
    """List a run's failure cases (error windows, events, reinits); replay or plot them."""
    from rich.table import Table

    from trackagent.inspection import failure_cases, replay_window
    from trackagent.runs import find_records, read_records

    if (run_dir / "sweep.json").is_file():
        _replot_sweep(run_dir)
        return
    rows = read_records(find_records(run_dir))
    cases = failure_cases(rows, threshold_mm / 1000.0)
    table = Table(title=f"failure cases in {run_dir} (ADD > {threshold_mm:g} mm, events, reinits)")
    for col in ("#", "scene", "object", "kind", "frames (im_id)", "detail"):
        table.add_column(col)
    for k, c in enumerate(cases):
        table.add_row(str(k), str(c.scene_id), str(c.obj_id), c.kind, f"{c.start_im}-{c.end_im}", c.detail)
    Console().print(table)
    if not cases:
        console.print("no failure cases")
    if plot:
        from trackagent.viewers.plots import plot_run

        policy = _policy_of(run_dir)
        paths = plot_run(rows, run_dir / "plots", vis_threshold=policy and policy.visibility_threshold,
                         step_threshold=policy and policy.step_threshold)
        console.print(f"wrote {len(paths)} plot(s) to {run_dir / 'plots'}")
    if open_case is not None:
        if not 0 <= open_case < len(cases):
            raise typer.BadParameter(f"there are {len(cases)} failure cases (0..{len(cases) - 1})",
                                     param_hint="--open")
        case = cases[open_case]
        tracer = _make_viz_tracer(save is None, save, f"inspect_{case.scene_id}_{open_case}", "iteration")
        with progress_bar(console) as bar:
            task = bar.add_task(f"replay case {open_case}", total=None)
            from trackagent.tracing import FrameCounter, TracerList

            replay_window(run_dir, case, margin, TracerList([FrameCounter(lambda n: bar.update(task, completed=n)), tracer]))
        tracer.finish(console)


def _sweep(cfg, specs, references, executor, resume, worker_data, out) -> None:
    from trackagent.sweep import SweepConfig, parse_sweep, run_sweep, sweep_markdown
    from trackagent.viewers.plots import plot_sweep

    try:
        refs = tuple(int(x) for x in references.split(",") if x.strip())
    except ValueError:
        raise typer.BadParameter("use whole numbers, e.g. 30,90,120", param_hint="--references")
    scfg = SweepConfig(base=cfg, sweeps=tuple(parse_sweep(s) for s in specs), references=refs,
                       executor=executor, worker_data=worker_data)
    with progress_bar(console) as bar:
        task = bar.add_task("sweep jobs", total=None)

        def progress(done, total):
            bar.update(task, description=f"sweep: {total} jobs on {executor.label}", completed=done, total=total)

        rows = run_sweep(scfg, out, progress=progress, resume=resume)
    path = plot_sweep(rows, out / "fig3_reinits_vs_auc.png")
    print(sweep_markdown(rows))
    console.print(f"wrote {out}/sweep.json, {out}/sweep.md and {path}")


def _policy_of(run_dir: Path):
    """The reinit policy a run directory was made with (None when unknown)."""
    import json

    from trackagent.reinit import parse_reinit_policy

    cfg = run_dir / "config.json"
    if not cfg.is_file():
        return None
    conf = json.loads(cfg.read_text())
    reinit = conf.get("reinit") or conf.get("run", {}).get("reinit", "none")
    try:
        return parse_reinit_policy(reinit)
    except ValueError:
        return None


def _replot_sweep(sweep_dir: Path) -> None:
    from trackagent.sweep import read_sweep
    from trackagent.viewers.plots import plot_sweep

    _, rows = read_sweep(sweep_dir)
    path = plot_sweep(rows, sweep_dir / "fig3_reinits_vs_auc.png")
    print((sweep_dir / "sweep.md").read_text() if (sweep_dir / "sweep.md").is_file() else "")
    console.print(f"wrote {path}")


if __name__ == "__main__":  # pragma: no cover
    app()
