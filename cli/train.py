"""``trackagent train``: train the agent (BC + PPO) on synthetic depth, resumably."""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import typer

from .common import console, friendly, progress_bar


@friendly
def train_cmd(
    out: Path = typer.Option(Path("runs/train_hybrid"), "--out", help="Run directory (checkpoints, log, plot)."),
    fusion: str = typer.Option("hybrid", "--fusion", help="hybrid | reg | ref | early | late."),
    epochs: int = typer.Option(8, "--epochs", min=1, help="Epochs (a resumed run may raise it)."),
    batches: int = typer.Option(80, "--batches-per-epoch", min=1, help="Trajectory batches per epoch."),
    batch_size: int = typer.Option(4, "--batch-size", min=1, help="Trajectories per batch."),
    scenes: int = typer.Option(40, "--scenes", min=1, help="Synthetic training scenes to render."),
    val_scenes: int = typer.Option(4, "--val-scenes", min=1, help="Held-out validation scenes."),
    scene_frames: int = typer.Option(60, "--scene-frames", min=10, help="Frames per training scene."),
    width: int = typer.Option(256, "--width", min=8, help="Encoder global feature size (last encoder width)."),
    points: int = typer.Option(256, "--points", min=16, help="Points per cloud (P_t, P_{t-1}, O_t)."),
    camera_paths: Optional[Path] = typer.Option(
        None, "--camera-paths", help="Directory of TUM camera paths (e.g. ../shared/data/ycbv/train_camera_paths)."),
    cache: Optional[Path] = typer.Option(None, "--cache", help="Scene-pool cache (default OUT/cache; shareable)."),
    snapshot_every: int = typer.Option(0, "--snapshot-every", min=0, help="Keep epoch_NNN.pt every N epochs."),
    device: str = typer.Option("cpu", "--device", help="cpu | cuda."),
    threads: int = typer.Option(2, "--threads", min=1, help="Torch CPU threads."),
    seed: int = typer.Option(0, "--seed"),
    restart: bool = typer.Option(False, "--restart", help="Ignore OUT/last.pt and train afresh."),
    export: Optional[Path] = typer.Option(None, "--export", help="Also copy the final weights here "
                                          "(e.g. data/checkpoints/trackagent_hybrid.pt)."),
):
    """Train the agent from scratch on synthetic depth; rerun the same command to resume."""
    from trackagent.train import LOG, TrainConfig, export_checkpoint, train

    try:
        cfg = TrainConfig(fusion=fusion, epochs=epochs, batches_per_epoch=batches, batch_size=batch_size,
                          scenes=scenes, val_scenes=val_scenes, scene_frames=scene_frames,
                          widths=(64, 128, width), source_points=points, target_points=points,
                          camera_paths=str(camera_paths) if camera_paths else None,
                          snapshot_every=snapshot_every, device=device, threads=threads, seed=seed)
        cfg.agent_config()
    except ValueError as exc:
        raise typer.BadParameter(str(exc))
    if (out / "last.pt").is_file() and not restart:
        console.print(f"[cyan]resuming from {out / 'last.pt'}[/]")
    with progress_bar() as bar:
        tasks: dict[str, int] = {}

        def progress(stage, done, total, info):
            if stage not in tasks:
                tasks[stage] = bar.add_task("rendering scenes" if stage == "scenes" else "training batches",
                                            total=total)
            desc = "training batches"
            if info:
                desc = f"epoch {info['epoch']}  bc {info['bc']:.3f}  expert agreement {info['agree']:.2f}"
            bar.update(tasks[stage], completed=done, total=total,
                       description=desc if stage == "batches" else "rendering scenes")

        final = train(cfg, out, progress, restart=restart, cache_dir=cache)
    from trackagent.viewers.plots import plot_training

    png = plot_training(out / LOG, out / "training.png")
    console.print(f"final checkpoint {final}; log {out / LOG}; plot {png}")
    if export:
        export_checkpoint(final, export)
        console.print(f"exported to {export} ({export.stat().st_size / 2**20:.1f} MiB)")
