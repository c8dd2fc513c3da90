"""``trackagent train``: train the agent (BC + PPO) on synthetic depth, resumably."""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import typer
from trackagent.cli.common import console, friendly, progress_bar, threads_option


@friendly
def train_cmd(
    out: Path = typer.Option(Path("runs/train_hybrid"), "--out", metavar="DIR", help="Run directory (checkpoints, log, plot)."),
    fusion: str = typer.Option("hybrid", "--fusion", metavar="NAME", help="hybrid | reg | ref | early | late."),
    encoder: str = typer.Option("geo", "--encoder", metavar="geo|pointnet", help="geo (point-to-plane state; the shipped agent) | "
                                "pointnet (the paper's global features)."),
    gn_iterations: int = typer.Option(3, "--gn-iterations", min=0, metavar="N",
                                      help="geo: Gauss-Newton iterations of the state's point-to-plane solve "
                                           "(0: no solve in the state)."),
    model_grid: int = typer.Option(96, "--model-grid", min=0, metavar="N",
                                   help="geo: O_t as a surface grid of N^3 cells over all model points "
                                        "(0: exact nearest neighbours among --model-points samples)."),
    separate_trunks: bool = typer.Option(True, "--separate-trunks/--shared-trunk",
                                         help="Separate rotation / translation trunks."),
    final_relu: bool = typer.Option(True, "--final-relu/--linear-last-layer",
                                    help="ReLU after the encoders' last layer."),
    epochs: int = typer.Option(10, "--epochs", min=1, metavar="N", help="Epochs (a resumed run may raise it)."),
    batches: int = typer.Option(50, "--batches-per-epoch", min=1, metavar="N", help="Trajectory batches per epoch."),
    batch_size: int = typer.Option(32, "--batch-size", min=1, metavar="N", help="Trajectories per batch."),
    scenes: int = typer.Option(80, "--scenes", min=1, metavar="N", help="Synthetic training scenes to render."),
    val_scenes: int = typer.Option(4, "--val-scenes", min=1, metavar="N", help="Held-out validation scenes."),
    scene_frames: int = typer.Option(60, "--scene-frames", min=10, metavar="N", help="Frames per training scene."),
    widths: str = typer.Option("32,64,128", "--widths", metavar="W1,W2,...",
                               help="Per-point encoder widths (the last is the feature size)."),
    points: int = typer.Option(128, "--points", min=16, metavar="N", help="Points of P_t and P_{t-1}."),
    model_points: int = typer.Option(256, "--model-points", min=16, metavar="N", help="Points of O_t."),
    camera_paths: Optional[Path] = typer.Option(
        None, "--camera-paths", metavar="DIR", help="Directory of TUM camera paths (e.g. ../shared/data/ycbv/train_camera_paths)."),
    cache: Optional[Path] = typer.Option(None, "--cache", metavar="DIR", help="Scene-pool cache (default OUT/cache; shareable)."),
    snapshot_every: int = typer.Option(0, "--snapshot-every", min=0, metavar="N", help="Keep epoch_NNN.pt every N epochs."),
    device: str = typer.Option("cpu", "--device", metavar="cpu|cuda", help="Torch device."),
    threads: int = threads_option(),
    probe_samples: int = typer.Option(504, "--probe-samples", min=0, metavar="N",
                                      help="Learning-benchmark samples scored after every epoch (0: none)."),
    seed: int = typer.Option(0, "--seed", metavar="N", help="Random seed (scenes, sampling, initial weights)."),
    restart: bool = typer.Option(False, "--restart", help="Ignore OUT/last.pt and train afresh."),
    export: Optional[Path] = typer.Option(None, "--export", metavar="FILE.pt", help="Also copy the final weights here "
                                          "(e.g. data/checkpoints/trackagent_hybrid.pt)."),
    ddp: int = typer.Option(1, "--ddp", min=1, metavar="N", help="Train data-parallel on N local processes (as torchrun "
                            "--nproc-per-node N; gloo on CPU, nccl on GPUs; --batch-size is split over them)."),
):
    """Train the agent from scratch on synthetic depth; rerun the same command to resume."""
    from trackagent.train import TrainConfig

    try:
        try:
            width_tuple = tuple(int(w) for w in widths.split(","))
        except ValueError:
            raise typer.BadParameter(f"--widths {widths!r}: give comma-separated integers, e.g. 32,64,128")
        cfg = TrainConfig(fusion=fusion, encoder=encoder, gn_state=encoder == "geo" and gn_iterations > 0,
                          gn_iterations=max(gn_iterations, 1), separate_trunks=separate_trunks,
                          model_grid=model_grid if encoder == "geo" else 0,
                          final_relu=final_relu, epochs=epochs, batches_per_epoch=batches, batch_size=batch_size,
                          scenes=scenes, val_scenes=val_scenes, scene_frames=scene_frames,
                          widths=width_tuple, source_points=points, target_points=model_points,
                          probe_samples=probe_samples,
                          camera_paths=str(camera_paths) if camera_paths else None,
                          snapshot_every=snapshot_every, device=device, threads=threads, seed=seed)
        cfg.agent_config()
    except ValueError as exc:
        raise typer.BadParameter(str(exc))
    from trackagent.run.rundir import check_output_dir, check_output_file

    check_output_dir(out)
    if export:
        check_output_file(export, "--export", ".pt")
    if ddp > 1:
        _launch(ddp, cfg, out, restart, cache, export)
    else:
        _run(cfg, out, restart, cache, export)


def _launch(n: int, cfg, out: Path, restart: bool, cache: Optional[Path], export: Optional[Path]) -> None:
    """``--ddp N``: the same training in N local processes, as torchrun would start them."""
    import os

    from trackagent.train import TrainError
    from trackagent.train.distributed import check_batch, launch

    if int(os.environ.get("WORLD_SIZE", "1")) > 1:
        raise TrainError("--ddp under torchrun: torchrun already started the processes; drop --ddp")
    try:
        check_batch(cfg.batch_size, n, cfg.buffer_size)
    except ValueError as exc:
        raise TrainError(str(exc)) from None
    import torch.multiprocessing as mp

    try:
        launch(n, _rank_entry, (cfg, out, restart, cache, export))
    except (mp.ProcessExitedException, mp.ProcessRaisedException):
        raise typer.Exit(1)  # the failing rank printed its error


def _rank_entry(cfg, out, restart, cache, export) -> None:
    """One rank of ``--ddp N`` (a spawned process): known errors as one line from rank 0."""
    import sys

    from trackagent.cli.common import error_line, known_errors

    from trackagent.train.distributed import env_rank

    try:
        _run(cfg, out, restart, cache, export)
    except known_errors() as exc:
        if env_rank() == 0:
            error_line(str(exc))
        sys.exit(1)


def _run(cfg, out: Path, restart: bool, cache: Optional[Path], export: Optional[Path]) -> None:
    """Train in this process (under torchrun: as one rank; only rank 0 prints)."""
    from trackagent.train import LOG, TrainError, export_checkpoint, train
    from trackagent.train.distributed import env_rank

    if env_rank() != 0:
        try:
            train(cfg, out, None, restart=restart, cache_dir=cache)
        except TrainError:
            raise SystemExit(1)  # rank 0 prints the error
        return
    if (out / "last.pt").is_file() and not restart:
        console.print(f"[cyan]resuming from {out / 'last.pt'}[/]")
    with progress_bar() as bar:
        tasks: dict[str, int] = {}

        def progress(stage, done, total, info):
            if stage == "epoch":
                probe = ""
                if "probe_rot_sign_acc" in info:
                    probe = (f", sign accuracy rotation {info['probe_rot_sign_acc']:.3f} / translation "
                             f"{info['probe_trans_sign_acc']:.3f}, exact start -> {info['probe_exact_after_add_mm']:.2f} mm ADD")
                bar.console.print(f"epoch {done}/{total}: {info['steps']:,} agent steps, {info['steps_per_s']:.0f} steps/s"
                                  f"{probe}, validation ADD AUC {info['val_add_auc']:.1f}")
                return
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
