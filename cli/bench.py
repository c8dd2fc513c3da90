"""``trackagent bench``: per-frame time of the agent's tracking loop vs objects tracked."""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import typer
from trackagent.cli.common import console, device_option, friendly, progress_bar, threads_option, warn_oversubscribed
from trackagent.cli.options import config_option
from trackagent.track.config import TrackerConfig
from trackagent.run.config import DEFAULT_TRACKER


@friendly
def bench_cmd(
    n_objects: str = typer.Option("1,2,4,8,12", "--n-objects", metavar="N,N,...",
                                  help="Numbers of objects tracked together, e.g. 1,2,4,8,12."),
    json_out: Path = typer.Option(Path("runs/bench.json"), "--json", metavar="FILE.json",
                                  help="Write the medians here (JSON)."),
    plot: Optional[Path] = typer.Option(None, "--plot", metavar="FILE.png", help="Also write a stacked-bar plot (PNG); with --profile also FILE_vs_objects.png "
                                "(ms per frame against objects, idle and loaded)."),
    tracker: str = typer.Option(DEFAULT_TRACKER, "--trackers", metavar="NAMES",
                                help="Tracker to time (an agent tracker, gn, ...); with --profile one or more, comma-separated "
                                     "(e.g. trackagent,icp)."),
    checkpoint: Optional[Path] = typer.Option(None, "--checkpoint", metavar="FILE",
                                              help="Agent checkpoint (default: shipped)."),
    n_frames: int = typer.Option(40, "--n-frames", min=1, metavar="N", help="Timed frames per object count."),
    warmup: int = typer.Option(5, "--warmup", min=0, metavar="N", help="Untimed frames first."),
    threads: int = threads_option(),
    device: str = device_option(),
    profile: bool = typer.Option(False, "--profile",
                                 help="Per-stage profile of one frame (render, segment, sampling, grid lookups, "
                                      "Gauss-Newton, network layers, ...) for each of --trackers and --load."),
    load: Optional[str] = typer.Option(None, "--load", metavar="idle,loaded",
                                       help="With --profile: idle, and/or loaded (one CPU-bound busy loop started "
                                            "beside it); default idle,loaded."),
    mask_scale: int = config_option(TrackerConfig(), "mask_scale", "--mask-scale", min=1, metavar="N"),
    overwrite: bool = typer.Option(False, "--overwrite", help="Replace existing --json / --plot files."),
):
    """Time the tracking loop (preprocess, render, network) against the number of objects."""
    warn_oversubscribed(threads)
    if load is not None and not profile:
        raise typer.BadParameter("is a setting of --profile; the plain bench runs idle", param_hint="--load")
    if profile:
        import os

        # libkineto (torch.profiler) prints "USDT: ... profiler_start / profiler_stop" lines on stderr
        # unless its level is set before torch loads (KINETO_LOG_LEVEL, read at its initialisation)
        os.environ.setdefault("KINETO_LOG_LEVEL", "6")  # 5 still lets the USDT lines through (torch 2.13)
        return _profile(n_objects, json_out, plot, tracker, checkpoint,
                        n_frames, warmup, threads, load or "idle,loaded", mask_scale, overwrite)
    if "," in tracker:
        raise typer.BadParameter(f"{tracker!r}: the bench times one tracker (several with --profile)",
                                 param_hint="--trackers")
    from trackagent.data.catalog import parse_ids
    from trackagent.eval.bench import BenchConfig, run_bench
    from trackagent.files import write_json
    from trackagent.run.registry import make_updater
    from trackagent.run.rundir import check_output_file
    from trackagent.runtime import set_threads

    from trackagent.data.objects import YCBV_IDS

    objects = n_objects
    counts = tuple(parse_ids(objects))
    if not counts or not all(1 <= n <= len(YCBV_IDS) for n in counts):
        raise typer.BadParameter(f"object counts must be 1..{len(YCBV_IDS)} (the YCB-V objects), e.g. 1,2,4,8,12; "
                                 f"got {objects!r}", param_hint="--n-objects")
    check_output_file(json_out, "--json", ".json", overwrite)
    if plot:
        check_output_file(plot, "--plot", ".png", overwrite)
    set_threads(threads)
    cfg = BenchConfig(objects=counts, frames=n_frames, warmup=warmup, threads=threads, device=device,
                      mask_scale=mask_scale)
    updater = make_updater(tracker, checkpoint=checkpoint, device=device)  # checked before the first frame
    make = lambda: updater  # noqa: E731
    with progress_bar() as bar:
        task = bar.add_task("bench frames", total=None)
        result = run_bench(cfg, make, lambda d, t: bar.update(task, completed=d, total=t))
    result = {"tracker": tracker, "checkpoint": getattr(updater, "checkpoint", None), **result}  # which was timed
    json_out.parent.mkdir(parents=True, exist_ok=True)
    write_json(json_out, result)
    print(f"device: {result['device']}, threads {result['threads']}, {result['iterations']} iterations/frame")
    print("| objects | ms/frame | preprocess | render | network |")
    print("|---:|---:|---:|---:|---:|")
    for n, r in result["objects"].items():
        print(f"| {n} | {r['ms_per_frame']:.1f} | {r['preprocess_ms']:.1f} | {r['render_ms']:.1f} | "
              f"{r['network_ms']:.1f} |")
    if plot:
        from trackagent.viewers.plots import plot_bench

        console.print(f"wrote {plot_bench(result, plot)}")
    console.print(f"wrote {json_out}")


def _profile(objects, json_out, plot, tracker, checkpoint, frames, warmup, threads, load, mask_scale, overwrite):
    from trackagent.data.catalog import parse_ids
    from trackagent.eval.profile import ProfileConfig, run_profile
    from trackagent.files import write_json
    from trackagent.run.registry import make_updater
    from trackagent.run.rundir import check_output_file
    from trackagent.runtime import set_threads

    check_output_file(json_out, "--json", ".json", overwrite)
    if plot:
        check_output_file(plot, "--plot", ".png", overwrite)
        check_output_file(plot.with_name(plot.stem + "_vs_objects.png"), "--plot (its _vs_objects.png)", ".png", overwrite)
    set_threads(threads)
    try:
        cfg = ProfileConfig(trackers=tuple(t.strip() for t in tracker.split(",") if t.strip()),
                            objects=tuple(parse_ids(objects)), loads=tuple(x.strip() for x in load.split(",")),
                            frames=frames, warmup=warmup, threads=threads, mask_scale=mask_scale)
    except ValueError as exc:
        raise typer.BadParameter(str(exc), param_hint="--load") from None
    from trackagent.run.config import ICP_TRACKERS

    updaters = {t: make_updater(t, checkpoint=None if t in ICP_TRACKERS else checkpoint) for t in cfg.trackers}
    with progress_bar() as bar:
        task = bar.add_task("profile runs", total=None)
        result = run_profile(cfg, updaters.__getitem__, lambda d, t: bar.update(task, completed=d, total=t))
    json_out.parent.mkdir(parents=True, exist_ok=True)
    write_json(json_out, result)
    print(f"device: {result['device']}, threads {result['threads']} (ms per frame, mean over "
          f"{cfg.frames} frames; self time of each stage)")
    for r in result["runs"]:
        stages = ", ".join(f"{k} {v:.1f}" for k, v in r["stages_mean_ms"].items() if v >= 0.05)
        print(f"{r['tracker']} x{r['objects']} {r['load']} (load avg {r['loadavg_before'][0]:.2f}): "
              f"{r['ms_per_frame_mean']:.1f} ms/frame (median {r['ms_per_frame']:.1f}) = {stages}")
        ops = r.get("torch_ops")
        if ops:
            print(f"  torch ops per frame {ops['ops']}, {ops['ops_ms']:.1f} ms inside them of "
                  f"{ops['update_ms_profiled']:.1f} ms update (under torch.profiler)")
    if plot:
        from trackagent.viewers.plots import plot_profile, plot_runtime

        console.print(f"wrote {plot_profile(result, plot)}")
        console.print(f"wrote {plot_runtime(result, plot.with_name(plot.stem + '_vs_objects.png'))}")
    console.print(f"wrote {json_out}")
