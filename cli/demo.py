"""``trackagent demo ...``: examples that need nothing external."""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import typer
from trackagent.cli.common import console, friendly, progress_bar, threads_option, warn_oversubscribed
from trackagent.run.config import DEFAULT_TRACKER, TRACKERS

app = typer.Typer(no_args_is_help=True, rich_markup_mode=None, help="Examples that need nothing external.")


@app.command("own-object")
@friendly
def own_object(
    out: Path = typer.Option(Path("runs/own_object"), "--out", metavar="DIR", help="Where the example's files go."),
    n_frames: int = typer.Option(90, "--n-frames", min=2, metavar="N", help="Frames rendered (30 fps)."),
    tracker: str = typer.Option(DEFAULT_TRACKER, "--tracker", metavar="NAME", help=" | ".join(TRACKERS) + "."),
    checkpoint: Optional[Path] = typer.Option(None, "--checkpoint", metavar="FILE", help="Agent checkpoint (default: shipped)."),
    width: int = typer.Option(640, "--width", min=32, max=4096, metavar="PX", help="Image width, pixels."),
    height: int = typer.Option(480, "--height", min=24, max=4096, metavar="PX", help="Image height, pixels."),
    overwrite: bool = typer.Option(False, "--overwrite", help="Replace an earlier example in --out (its files only)."),
    threads: int = threads_option(),
):
    """Render a stand-in "user" mesh (YCB-V's mustard bottle, in clutter, with sensor noise)
    into a depth-PNG folder and a ROS 2 bag, track it from each with --init-pose, and print
    the ADD it reached against the generator's poses."""
    from rich.table import Table

    from trackagent.own_object import (
        existing_example_files,
        make_own_object_example,
        remove_example,
        run_own_object_demo,
    )
    from trackagent.run.rundir import OutputError, check_output_dir
    from trackagent.track.policies import DEFAULT_LIVE

    from trackagent.cli.common import check_checkpoint_taker, check_trackers
    from trackagent.data.synth.config import check_image_size

    try:
        check_image_size(width, height)
    except ValueError as exc:
        raise typer.BadParameter(str(exc), param_hint="--width / --height") from None
    check_trackers([tracker], "--tracker")
    check_checkpoint_taker(tracker, checkpoint)
    frames = n_frames
    warn_oversubscribed(threads)
    check_output_dir(out)
    earlier = existing_example_files(out)
    if earlier and not overwrite:
        raise OutputError(f"{out} already holds an own-object example ({', '.join(p.name for p in earlier)}); "
                          "pass --overwrite to replace it, or another --out")
    from trackagent.run.registry import make_updater

    make_updater(tracker, checkpoint=checkpoint)  # the checkpoint read before the example is rendered
    if earlier:
        remove_example(out)

    with progress_bar(console) as bar:
        task = bar.add_task("render example", total=frames)
        ex = make_own_object_example(out, frames=frames, size=(width, height),
                                     progress=lambda d, t: bar.update(task, completed=d))
        tasks = {}

        def progress(name, done, total):
            if name not in tasks:
                tasks[name] = bar.add_task(f"{tracker} from the {name}", total=total)
            bar.update(tasks[name], completed=done)

        results = run_own_object_demo(ex, tracker=tracker, checkpoint=checkpoint, progress=progress, threads=threads)
    table = Table(title=f"own-object example: {frames} frames, {tracker}, start from --init-pose, reinit {DEFAULT_LIVE}")
    for col in ("source", "ADD AUC %", "ADI AUC %", "median ADD mm", "max ADD mm", "lost"):
        table.add_column(col, justify="left" if col == "source" else "right")
    for name, r in results.items():
        table.add_row(name, f"{r['add_auc']:.1f}", f"{r['adi_auc']:.1f}", f"{r['add_median_mm']:.1f}",
                      f"{r['add_max_mm']:.1f}", str(r["lost_events"]))
    from rich.console import Console

    Console().print(table)
    from trackagent.files import write_json

    write_json(out / "results.json", results)
    console.print(f"files in {out}; the same from the command line:", soft_wrap=True, highlight=False, markup=False)
    for cmd in track_commands(ex, tracker, checkpoint, out / "poses.csv"):
        console.print(f"  {cmd}", soft_wrap=True, highlight=False, markup=False)  # one line each: copy-pastable


def track_commands(ex, tracker: str, checkpoint: Optional[Path], poses_out: Path) -> list[str]:
    """The ``trackagent track --source`` lines that track the example from its folder and its
    bag, shell-quoted."""
    import shlex

    extra = ["--tracker", tracker] + (["--checkpoint", str(checkpoint)] if checkpoint else [])
    return [shlex.join(["trackagent", "track", "--source", str(ex.folder), "--intrinsics", str(ex.intrinsics),
                        "--model", str(ex.mesh), "--init-pose", str(ex.init_pose), *extra]),
            shlex.join(["trackagent", "track", "--source", str(ex.bag), "--model", str(ex.mesh),
                        "--init-pose", str(ex.init_pose), *extra, "--poses-out", str(poses_out)])]
