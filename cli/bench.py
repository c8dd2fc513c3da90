"""``trackagent bench``: per-frame time of the agent's tracking loop vs objects tracked."""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import typer

from .common import console, friendly, progress_bar


@friendly
def bench_cmd(
    objects: str = typer.Option("1,2,4,8,12", "--objects", help="Object counts, e.g. 1,2,4,8,12."),
    json_out: Path = typer.Option(Path("runs/bench.json"), "--json", help="Write the medians here (JSON)."),
    plot: Optional[Path] = typer.Option(None, "--plot", help="Also write a stacked-bar plot (PNG)."),
    tracker: str = typer.Option("trackagent", "--tracker", help="Agent tracker to time."),
    checkpoint: Optional[Path] = typer.Option(None, "--checkpoint", help="Agent checkpoint (default: shipped)."),
    frames: int = typer.Option(40, "--frames", min=1, help="Timed frames per object count."),
    warmup: int = typer.Option(5, "--warmup", min=0, help="Untimed frames first."),
    threads: int = typer.Option(2, "--threads", min=1, help="Torch CPU threads."),
    device: str = typer.Option("cpu", "--device", help="cpu | cuda."),
):
    """Time the tracking loop (preprocess, render, network) against the number of objects."""
    from trackagent.bench import BenchConfig, run_bench
    from trackagent.evaluate import make_updater, parse_ids
    from trackagent.runs import write_json

    counts = tuple(parse_ids(objects))
    cfg = BenchConfig(objects=counts, frames=frames, warmup=warmup, threads=threads, device=device)
    make = lambda: make_updater(tracker, checkpoint=checkpoint, device=device)  # noqa: E731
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
