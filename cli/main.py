"""The ``trackagent`` command line: parses options, builds a config, calls one library
function, prints. All work happens in ``trackagent``; drawing happens in ``trackagent.viewers``.
"""

from __future__ import annotations

import logging
import os
from pathlib import Path
from typing import List, Optional

import typer
from rich.console import Console
from . import load as load_cmds
from .common import console, friendly, progress_bar, threads_option
from .bench import bench_cmd
from .train import train_cmd

app = typer.Typer(add_completion=False, no_args_is_help=True, rich_markup_mode=None,
                  help="Depth-only 6D object pose tracking (TrackAgent toolkit).")
app.add_typer(load_cmds.app, name="load")
app.command("train")(train_cmd)
app.command("bench")(bench_cmd)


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


def _ensure_dataset(name: str) -> None:
    """Generate the embedded default dataset on first use."""
    from trackagent.evaluate import resolve_dataset

    if name == "ycbv-synth" and not resolve_dataset(name).exists():
        console.print("[cyan]first use: generating the embedded synthetic dataset ycbv-synth "
                      f"into {resolve_dataset(name)}[/]")
        load_cmds.generate_default()


_OPT_DATASET = typer.Option("ycbv-synth", "--dataset", metavar="NAME|DIR",
                            help="Dataset name (ycbv-synth, ycbv-replica, ycbv) or BOP root path.")
_OPT_MAX_FRAMES = typer.Option(None, "--max-frames", min=1, metavar="N", help="Track at most N frames per sequence.")
_OPT_TRACKER = typer.Option("trackagent", "--tracker", metavar="NAME",
                            help="Pose updater: trackagent (shipped checkpoint) | reg | ref | early | late | icp.")
_OPT_CHECKPOINT = typer.Option(None, "--checkpoint", metavar="FILE",
                               help="Agent checkpoint (default: the shipped one).")
_OPT_REINIT = typer.Option("every:30", "--reinit", metavar="POLICY",
                           help="none | every:N | visibility[:TAU_MM,MIN_FRACTION] | auto[:TAU_MM,MIN_FRACTION,WINDOW,STEP_MAX]")
_OPT_INIT = typer.Option("gt", "--init", metavar="SOURCE", help="Reinit source: gt | results:FILE (BOP results CSV).")
_OPT_FRAMES = typer.Option("keyframes", "--frames", metavar="keyframes|all",
                           help="Track the official keyframes (headline protocol) or every frame.")
_OPT_KEYS = typer.Option(None, "--keyframes", metavar="FILE", help="Keyframe list (YCB-V toolbox keyframe.txt).")
_OPT_NOISE = typer.Option(None, "--init-noise", metavar="DEG,MM", help="Perturb every (re)init by DEG,MM.")
_OPT_POINTS = typer.Option(1024, "--points", metavar="N", help="Observed points sampled per object (ICP; the agent "
                           "uses its checkpoint's size, recorded in config.json).")
_OPT_OVERWRITE = typer.Option(False, "--overwrite", help="Replace an earlier run in --out (its files are removed).")
_OPT_BIND = typer.Option("127.0.0.1", "--bind", metavar="ADDR",
                         help="Address the web viewer listens on (0.0.0.0 exposes it to the network).")
_OPT_SERVE = typer.Option(False, "--serve", help="With --viz: keep serving the web viewer after tracking, also "
                          "without a terminal, until Ctrl+C (or --serve-seconds).")
_OPT_SERVE_S = typer.Option(None, "--serve-seconds", min=0.0, metavar="S",
                            help="With --viz: keep serving for at most S seconds after tracking (implies --serve).")


def _serve_config(viz: bool, bind: str):
    """The viewer's ServeConfig, checked before any work (None without --viz)."""
    if not viz:
        return None
    from trackagent.viewers.serve import ServeConfig, check_serve, is_loopback

    cfg = ServeConfig.from_env(bind)
    if not is_loopback(bind):
        console.print(f"[yellow]warning:[/] the web viewer will listen on {bind}: anyone who can reach this "
                      "machine can watch it", highlight=False)
    if not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
        check_serve(cfg)
    return cfg


@app.command()
@friendly
def track(
    seq: str = typer.Argument(..., metavar="SEQ", help="Sequence: 48, seq48 or 000048."),
    dataset: str = _OPT_DATASET,
    objects: Optional[str] = typer.Option(None, "--objects", metavar="IDS", help="Object ids, e.g. 1,6,14."),
    tracker: str = _OPT_TRACKER,
    checkpoint: Optional[Path] = _OPT_CHECKPOINT,
    reinit: str = _OPT_REINIT,
    init: str = _OPT_INIT,
    frames: str = _OPT_FRAMES,
    max_frames: Optional[int] = _OPT_MAX_FRAMES,
    keyframes: Optional[Path] = _OPT_KEYS,
    init_noise: Optional[str] = _OPT_NOISE,
    points: int = _OPT_POINTS,
    model: Optional[Path] = typer.Option(None, "--model", metavar="MESH",
                                         help="Mesh of a custom object (needs one --objects id)."),
    model_units: str = typer.Option("mm", "--model-units", metavar="mm|m", help="Units of --model: mm | m."),
    force: bool = typer.Option(False, "--force", help="Accept a --model outside 5 mm .. 3 m (units check)."),
    viz: bool = typer.Option(False, "--viz", help="Open the Rerun viewer (web viewer when headless)."),
    bind: str = _OPT_BIND,
    serve: bool = _OPT_SERVE,
    serve_seconds: Optional[float] = _OPT_SERVE_S,
    save: Optional[Path] = typer.Option(None, "--save", metavar="FILE.rrd", help="Write a Rerun recording (.rrd)."),
    viz_level: str = typer.Option("frame", "--viz-level", metavar="frame|iteration",
                                  help="Viewer detail: per frame, or every alignment iteration too."),
    out: Optional[Path] = typer.Option(None, "--out", metavar="DIR",
                                       help="Run directory (default runs/track_<seq>_<tracker>)."),
    overwrite: bool = _OPT_OVERWRITE,
    resume: bool = typer.Option(False, "--resume", help="Continue an interrupted run in --out after its last frame."),
    threads: int = threads_option(),
):
    """Track the objects of one sequence and print its ADD / ADI AUC."""
    from trackagent.evaluate import open_dataset, parse_scene, plan_sequence, table_markdown, track_to_dir
    from trackagent.objects import load_mesh_object
    from trackagent.rundir import check_output_file, check_run_dir, clear_run_dir
    from trackagent.runtime import provenance, set_threads

    scene_id = parse_scene(seq)
    cfg = _run_config(tracker, reinit, init, frames, max_frames, objects, keyframes, init_noise, points,
                      checkpoint)
    if viz_level not in ("frame", "iteration"):
        raise typer.BadParameter("use frame or iteration", param_hint="--viz-level")
    out = out or Path("runs") / f"track_{scene_id:06d}_{tracker}"
    check_run_dir(out, overwrite, resume)
    if save is not None:
        check_output_file(save, "--save", ".rrd")
    set_threads(threads)
    models = None
    if model is not None:
        if not cfg.objects or len(cfg.objects) != 1:
            raise typer.BadParameter("--model needs exactly one object id in --objects", param_hint="--model")
        models = {cfg.objects[0]: load_mesh_object(model, model_units, cfg.objects[0], force=force)}
    serve_cfg = _serve_config(viz, bind)
    _ensure_dataset(dataset)
    from trackagent.evaluate import make_updater

    updater = make_updater(tracker, trace_iterations=viz_level == "iteration" and (viz or save is not None),
                           checkpoint=checkpoint)
    plan = plan_sequence(open_dataset(dataset), scene_id, cfg, models=models, updater=updater)
    if not resume:
        clear_run_dir(out)
    extra = {"dataset_arg": dataset, "model": None if model is None else
             {"path": str(model.resolve()), "units": model_units, "force": force}}
    tracer = _make_viz_tracer(viz, save, f"track_{scene_id}", viz_level, serve_cfg)
    try:
        with progress_bar(console) as bar:
            task = bar.add_task(f"{tracker} scene {scene_id}", total=len(plan.frame_ids))
            from trackagent.tracing import FrameCounter, TracerList

            counter = FrameCounter(lambda n: bar.update(task, completed=n))
            summary = track_to_dir(plan, out, TracerList([counter] + ([tracer] if tracer else [])),
                                   resume=resume, extra=extra, provenance=provenance())
    except BaseException:
        if tracer is not None:
            tracer.close()
        raise
    if any(o["samples"] for o in summary["trackers"][tracker]["objects"].values()):
        print(table_markdown(summary))
    console.print(f"{summary['trackers'][tracker]['ms_per_frame']:.1f} ms/frame; run directory: {out}")
    if tracer is not None:
        tracer.finish(console, serve=True if (serve or serve_seconds) else None, seconds=serve_seconds)


def _make_viz_tracer(viz: bool, save: Optional[Path], name: str, level: str = "frame", serve_cfg=None):
    if not viz and save is None:
        return None
    from trackagent.viewers.rerun_tracer import RerunTracer

    if save is not None:
        save.parent.mkdir(parents=True, exist_ok=True)
    tracer = RerunTracer(name, save=save, viz=viz, level=level, serve=serve_cfg)
    if tracer.url:
        console.print(f"Rerun web viewer (live): [bold]{tracer.url}[/]", highlight=False)
    return tracer


@app.command("eval")
@friendly
def eval_(
    dataset: str = _OPT_DATASET,
    scenes: str = typer.Option("48-59", "--scenes", metavar="IDS", help="Scene ids, e.g. 48-59 or 48,50."),
    trackers: str = typer.Option("trackagent", "--trackers", metavar="NAMES",
                                 help="Comma-separated trackers: trackagent, reg, ref, early, late, icp."),
    checkpoint: Optional[List[str]] = typer.Option(
        None, "--checkpoint", metavar="[TRACKER=]FILE",
        help="TRACKER=FILE (repeatable), or FILE for the single agent tracker."),
    reinit: str = _OPT_REINIT,
    init: str = _OPT_INIT,
    frames: str = _OPT_FRAMES,
    max_frames: Optional[int] = _OPT_MAX_FRAMES,
    keyframes: Optional[Path] = _OPT_KEYS,
    init_noise: Optional[str] = _OPT_NOISE,
    points: int = _OPT_POINTS,
    out: Path = typer.Option(Path("runs/eval"), "--out", metavar="DIR", help="Output directory."),
    overwrite: bool = _OPT_OVERWRITE,
    resume: bool = typer.Option(False, "--resume", help="Continue an interrupted eval in --out: finished "
                                "tracker x scene pairs are kept, the rest re-run."),
    from_config: Optional[Path] = typer.Option(
        None, "--from", metavar="CONFIG.json",
        help="Re-run the evaluation recorded in an eval directory's config.json (other protocol options ignored)."),
    sweep: Optional[List[str]] = typer.Option(None, "--sweep", metavar="PARAM=A:B:N",
                                              help="Sweep a reinit threshold: vis_min=A:B:N, vis_tau=A:B:N (mm), "
                                                   "step_max=C:D:M; repeat for a grid."),
    references: str = typer.Option("30,90,120", "--references", metavar="N,N,...",
                                   help="With --sweep: fixed reinit intervals to compare against."),
    workers: int = typer.Option(1, "--workers", min=1, metavar="N",
                                help="With --sweep: settings run in parallel processes (workers x threads <= cores)."),
    threads: int = threads_option(),
):
    """Evaluate trackers over scenes: BOP results CSVs, summary.json and a Table-1-style table.

    With --sweep, evaluate every reinit setting of the grid instead and write the trade-off
    table and the reinits-vs-AUC plot (the paper's Fig. 3 analog).
    """
    from trackagent.evaluate import EvalConfig, eval_config_from_dict, evaluate, parse_ids
    from trackagent.rundir import check_run_dir, clear_run_dir
    from trackagent.runtime import check_parallelism, provenance, set_threads

    check_parallelism(workers if sweep else 1, threads)
    recorded = None
    if from_config is not None:
        recorded = _read_recorded_eval(from_config)
        cfg = eval_config_from_dict(recorded["eval"])
    else:
        names = tuple(t.strip() for t in trackers.split(",") if t.strip())
        cfg = EvalConfig(dataset=dataset, scenes=tuple(parse_ids(scenes)), trackers=names,
                         run=_run_config(names[0], reinit, init, frames, max_frames, None, keyframes,
                                         init_noise, points),
                         checkpoints=_checkpoints(checkpoint or [], names))
    previous = check_run_dir(out, overwrite, resume and not sweep)
    set_threads(threads)
    _ensure_dataset(cfg.dataset)
    if sweep:
        _sweep(cfg, sweep, references, workers, out)
        return
    if previous is not None and previous.get("status") == "complete":
        console.print(f"{out} is complete; recomputing its summary from the finished tables")
    bar = progress_bar(console)
    task = bar.add_task("eval", total=None)

    def progress(label, done, total):
        bar.start()  # on the first frame: no bar for a run refused during its checks
        bar.update(task, description=label, completed=done, total=total)

    try:
        summary = evaluate(cfg, out, progress, resume=previous, provenance=provenance(),
                           before_work=None if resume else lambda: clear_run_dir(out), expect=recorded)
    finally:
        bar.stop()
    from trackagent.evaluate import table_markdown

    print(table_markdown(summary))
    console.print(f"wrote {out}/summary.json, {out}/table.md and results_<tracker>.csv")


def _read_recorded_eval(path: Path) -> dict:
    """An eval directory's config.json (given the file or the directory)."""
    import json

    from trackagent.runs import RunError

    path = path / "config.json" if path.is_dir() else path
    try:
        conf = json.loads(path.read_text())
        conf["eval"]["run"]
        return conf
    except OSError:
        raise RunError(f"--from {path}: no such file; give an eval directory's config.json") from None
    except (ValueError, KeyError, TypeError):
        raise RunError(f"--from {path}: not the config.json of a `trackagent eval` run") from None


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
    run_dir: Path = typer.Argument(..., metavar="DIR",
                                   help="A run directory (`track --out`), an eval or a sweep directory."),
    tracker: Optional[str] = typer.Option(None, "--tracker", metavar="NAME",
                                          help="In an eval directory: the tracker whose records to inspect."),
    threshold_mm: float = typer.Option(50.0, "--threshold-mm", metavar="MM", help="ADD error that counts as a failure."),
    open_case: Optional[int] = typer.Option(None, "--open", metavar="K", help="Replay failure case K into Rerun."),
    margin: int = typer.Option(5, "--margin", metavar="N", help="Frames replayed before and after the case."),
    save: Optional[Path] = typer.Option(None, "--save", metavar="FILE.rrd",
                                        help="With --open: write the replay to an .rrd instead of viewing."),
    bind: str = _OPT_BIND,
    plot: bool = typer.Option(False, "--plot", help="Write per-object error / visibility plots (PNG)."),
):
    """List a run's failure cases (error windows, events, reinits); replay or plot them."""
    from rich.table import Table

    from trackagent.inspection import failure_cases, replay_window
    from trackagent.rundir import check_output_file, check_output_dir
    from trackagent.runs import find_records, read_records

    if (run_dir / "sweep.json").is_file():
        _replot_sweep(run_dir)
        return
    records = find_records(run_dir, tracker)
    base = records.parent
    plots = base / "plots"
    if records.name.startswith("records_"):  # an eval directory: one plot folder per tracker
        plots = plots / records.stem[len("records_"):]
    if save is not None:
        check_output_file(save, "--save", ".rrd")
    if plot:
        check_output_dir(plots, "--plot into")
    rows = read_records(records)
    cases = failure_cases(rows, threshold_mm / 1000.0)
    table = Table(title=f"failure cases in {records} (ADD > {threshold_mm:g} mm, events, reinits)")
    for col in ("#", "scene", "object", "kind", "frames (im_id)", "detail"):
        table.add_column(col)
    for k, c in enumerate(cases):
        table.add_row(str(k), str(c.scene_id), str(c.obj_id), c.kind, f"{c.start_im}-{c.end_im}", c.detail)
    Console(emoji=False).print(table)
    if not cases:
        console.print("no failure cases")
    if open_case is not None:
        if not 0 <= open_case < len(cases):
            raise typer.BadParameter(f"there are {len(cases)} failure cases (0..{len(cases) - 1})",
                                     param_hint="--open")
        case = cases[open_case]
        serve_cfg = _serve_config(save is None, bind)
        replay = replay_window(records if tracker else run_dir, case, margin, tracker=tracker, plan_only=True)
    if plot:
        from trackagent.viewers.plots import plot_run

        policy = _policy_of(base, tracker)
        paths = plot_run(rows, plots, vis_threshold=policy and policy.visibility_threshold,
                         step_threshold=policy and policy.step_threshold)
        console.print(f"wrote {len(paths)} plot(s) to {plots}")
    if open_case is not None:
        from trackagent.tracing import FrameCounter, TracerList

        tracer = _make_viz_tracer(save is None, save, f"inspect_{case.scene_id}_{open_case}", "iteration", serve_cfg)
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


def _sweep(cfg, specs, references, workers, out) -> None:
    from trackagent.sweep import SweepConfig, parse_sweep, run_sweep, sweep_markdown
    from trackagent.viewers.plots import plot_sweep

    try:
        refs = tuple(int(x) for x in references.split(",") if x.strip())
    except ValueError:
        raise typer.BadParameter("use whole numbers, e.g. 30,90,120", param_hint="--references")
    scfg = SweepConfig(base=cfg, sweeps=tuple(parse_sweep(s) for s in specs), references=refs,
                       workers=workers)
    with progress_bar(console) as bar:
        task = bar.add_task("sweep settings", total=None)
        rows = run_sweep(scfg, out, progress=lambda d, t: bar.update(task, completed=d, total=t))
    path = plot_sweep(rows, out / "fig3_reinits_vs_auc.png")
    print(sweep_markdown(rows))
    console.print(f"wrote {out}/sweep.json, {out}/sweep.md and {path}")


def _policy_of(run_dir: Path, tracker: Optional[str] = None):
    """The reinit policy a run or eval directory was made with (None when unknown)."""
    import json

    from trackagent.reinit import parse_reinit_policy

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
    from trackagent.sweep import read_sweep
    from trackagent.viewers.plots import plot_sweep

    _, rows = read_sweep(sweep_dir)
    path = plot_sweep(rows, sweep_dir / "fig3_reinits_vs_auc.png")
    print((sweep_dir / "sweep.md").read_text() if (sweep_dir / "sweep.md").is_file() else "")
    console.print(f"wrote {path}")


def run() -> None:
    """The console script: ``app()``, but after Ctrl-C (everything written and closed by
    then) leave at once instead of tearing down torch / EGL / open3d (1-2 s on 2 busy cores)."""
    from .common import EXIT_INTERRUPTED

    try:
        app()
    except SystemExit as exc:
        if exc.code == EXIT_INTERRUPTED:
            import sys

            sys.stdout.flush()
            sys.stderr.flush()
            os._exit(EXIT_INTERRUPTED)
        raise


if __name__ == "__main__":  # pragma: no cover
    run()
