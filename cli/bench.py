"""``trackagent bench``: per-frame time of the agent's tracking loop vs objects tracked."""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import typer
from trackagent.cli.common import console, friendly, progress_bar, threads_option


@friendly
def bench_cmd(
    objects: str = typer.Option("1,2,4,8,12", "--objects", metavar="N,N,...", help="Object counts, e.g. 1,2,4,8,12."),
    json_out: Path = typer.Option(Path("runs/bench.json"), "--json", metavar="FILE.json",
                                  help="Write the medians here (JSON)."),
    plot: Optional[Path] = typer.Option(None, "--plot", metavar="FILE.png", help="Also write a stacked-bar plot (PNG)."),
    tracker: str = typer.Option("trackagent", "--tracker", metavar="NAME", help="Agent tracker to time."),
    checkpoint: Optional[Path] = typer.Option(None, "--checkpoint", metavar="FILE",
                                              help="Agent checkpoint (default: shipped)."),
    frames: int = typer.Option(40, "--frames", min=1, metavar="N", help="Timed frames per object count."),
    warmup: int = typer.Option(5, "--warmup", min=0, metavar="N", help="Untimed frames first."),
    threads: int = threads_option(),
    device: str = typer.Option("cpu", "--device", metavar="cpu|cuda", help="Torch device of the network."),
):
    """Time the tracking loop (preprocess, render, network) against the number of objects."""
    from trackagent.data.catalog import parse_ids
    from trackagent.eval.bench import BenchConfig, run_bench
    from trackagent.files import write_json
    from trackagent.run.registry import make_updater
    from trackagent.run.rundir import check_output_file
    from trackagent.runtime import set_threads

    from trackagent.data.objects import YCBV_IDS

    counts = tuple(parse_ids(objects))
    if not counts or not all(1 <= n <= len(YCBV_IDS) for n in counts):
        raise typer.BadParameter(f"object counts must be 1..{len(YCBV_IDS)} (the YCB-V objects), e.g. 1,2,4,8,12; "
                                 f"got {objects!r}", param_hint="--objects")
    check_output_file(json_out, "--json", ".json")
    if plot:
        check_output_file(plot, "--plot", ".png")
    set_threads(threads)
    cfg = BenchConfig(objects=counts, frames=frames, warmup=warmup, threads=threads, device=device)
    updater = make_updater(tracker, checkpoint=checkpoint, device=device)  # checked before the first frame
    make = lambda: updater  # noqa: E731
    with progress_bar() as bar:
        task = bar.add_task("bench frames", total=None)
        result = run_bench(cfg, make, lambda d, t: bar.update(task, completed=d, total=t))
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
