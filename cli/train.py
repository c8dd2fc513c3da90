"""``trackagent train``: train the agent (BC + PPO) on synthetic depth, resumably."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path
from typing import List, Optional

import typer
from trackagent.cli.common import console, device_callback, friendly, progress_bar, threads_option, warn_oversubscribed
from trackagent.cli.options import config_option

from trackagent.train.config import TrainConfig

_C = TrainConfig()
"""The defaults of every option below (``TrainConfig``; the network: ``TrainConfig.agent``)."""


def _finite(flag: str):
    """An option callback refusing NaN and inf (``min=`` lets inf through)."""
    import math

    def check(value):
        if value is not None and not math.isfinite(value):
            raise typer.BadParameter(f"{value!r}: give a finite number", param_hint=flag)
        return value

    return check


def _opt(path: str, *flags: str, **kwargs):
    return config_option(_C, path, *flags, **kwargs)


@friendly
def train_cmd(
    out: Path = typer.Option(Path("runs/train_hybrid"), "--out", metavar="DIR", help="Run directory (checkpoints, log, plot)."),
    fusion: str = _opt("agent.fusion", "--fusion", metavar="NAME"),
    encoder: str = _opt("agent.encoder", "--encoder", metavar="geo|pointnet"),
    gn_iterations: int = _opt("agent.gn_iterations", "--gn-iterations", min=0, metavar="N"),
    model_grid: int = _opt("agent.model_grid", "--model-grid", min=0, metavar="N"),
    dense_prev: int = _opt("agent.dense_prev", "--dense-prev", min=0, metavar="N"),
    separate_trunks: bool = _opt("agent.separate_trunks", "--separate-trunks/--shared-trunk"),
    final_relu: bool = _opt("agent.final_relu", "--final-relu/--linear-last-layer"),
    widths: str = _opt("agent.widths", "--widths", metavar="W1,W2,...", default=",".join(map(str, _C.agent.widths))),
    segment_points: int = _opt("agent.source_points", "--segment-points", min=16, metavar="N"),
    model_points: int = _opt("agent.target_points", "--model-points", min=16, metavar="N"),
    iterations: int = _opt("agent.iterations", "--iterations", min=1, metavar="N"),
    epochs: int = _opt("epochs", "--epochs", min=1, metavar="N", help="(A resumed run may raise it.)"),
    batches: int = _opt("batches_per_epoch", "--batches-per-epoch", min=1, metavar="N"),
    batch_size: int = _opt("batch_size", "--batch-size", min=1, metavar="N"),
    n_scenes: int = _opt("scenes", "--n-scenes", min=1, metavar="N"),
    n_val_scenes: int = _opt("val_scenes", "--n-val-scenes", min=1, metavar="N"),
    scene_frames: int = _opt("scene_frames", "--scene-frames", min=10, metavar="N"),
    camera_paths: Optional[Path] = _opt("camera_paths", "--camera-paths", metavar="DIR",
                                        help="(e.g. ../shared/data/ycbv/train_camera_paths)"),
    noise: str = _opt("noise", "--noise", metavar="PRESET"),
    lr: float = _opt("lr", "--lr", min=0.0, metavar="LR"),
    lr_drop_epoch: int = _opt("lr_drop_epoch", "--lr-drop-epoch", min=0, metavar="N"),
    bc_coef: float = _opt("bc_coef", "--bc-coef", min=0.0, metavar="W"),
    seg_coef: float = _opt("seg_coef", "--seg-coef", min=0.0, metavar="W"),
    expert_mix: float = _opt("expert_mix", "--expert-mix", min=0.0, max=1.0, metavar="P"),
    expert_mix_final: float = _opt("expert_mix_final", "--expert-mix-final", min=0.0, max=1.0, metavar="P"),
    expert_mix_epochs: int = _opt("expert_mix_epochs", "--expert-mix-epochs", min=0, metavar="N"),
    rollout: str = _opt("rollout", "--rollout", metavar="sample|greedy"),
    ppo: bool = _opt("ppo", "--ppo/--no-ppo"),
    ppo_clip: float = _opt("ppo_clip", "--ppo-clip", min=0.0, metavar="EPS", callback=_finite("--ppo-clip")),
    value_coef: float = _opt("value_coef", "--value-coef", min=0.0, metavar="W", callback=_finite("--value-coef")),
    entropy_coef: float = _opt("entropy_coef", "--entropy-coef", min=0.0, metavar="W",
                               callback=_finite("--entropy-coef")),
    buffer_fraction: float = _opt("buffer_fraction", "--buffer-fraction", min=0.0, max=1.0, metavar="F"),
    cache: Optional[Path] = typer.Option(None, "--cache", metavar="DIR", help="Scene-pool cache (default OUT/cache; shareable)."),
    snapshot_every: int = _opt("snapshot_every", "--snapshot-every", min=0, metavar="N"),
    device: str = _opt("device", "--device", metavar="cpu|cuda[:N]", callback=device_callback),
    threads: int = threads_option(_C.threads),
    probe_samples: int = _opt("probe_samples", "--probe-samples", min=0, metavar="N"),
    real_depth: Optional[Path] = _opt("real_depth", "--real-depth", metavar="DIR"),
    real_depth_frames: Optional[int] = _opt("real_depth_frames", "--real-depth-frames", min=1, metavar="N"),
    seed: int = _opt("seed", "--seed", min=0, metavar="N"),
    restart: bool = typer.Option(False, "--restart", help="Ignore OUT/last.pt and train afresh."),
    export: Optional[Path] = typer.Option(None, "--export", metavar="FILE.pt", help="Also copy the final weights here "
                                          "(e.g. data/checkpoints/trackagent_hybrid.pt)."),
    ddp: int = typer.Option(1, "--ddp", min=1, metavar="N", help="Train data-parallel on N local processes (as torchrun "
                            "--nproc-per-node N; gloo on CPU, nccl on GPUs; --batch-size is split over them)."),
    overwrite: bool = typer.Option(False, "--overwrite", help="Replace an existing --export file."),
):
    """Train the agent from scratch on synthetic depth; rerun the same command to resume.

    Every option's default is TrainConfig's (the network: TrainConfig.agent); the run's
    resolved config is saved as OUT/config.json and inside every checkpoint."""
    warn_oversubscribed(threads, ddp, flag="--ddp")
    try:
        try:
            width_tuple = tuple(int(w) for w in widths.split(","))
        except ValueError:
            raise typer.BadParameter(f"--widths {widths!r}: give comma-separated integers, e.g. 32,64,128")
        if not width_tuple or min(width_tuple) < 1:
            raise typer.BadParameter(f"--widths {widths!r}: every layer needs at least one unit, e.g. 32,64,128")
        if not ppo:  # the PPO loss's weights do nothing without it: refused, not recorded as if used
            for flag, value, field in (("--ppo-clip", ppo_clip, "ppo_clip"), ("--value-coef", value_coef, "value_coef"),
                                       ("--entropy-coef", entropy_coef, "entropy_coef")):
                if value != getattr(_C, field):
                    raise typer.BadParameter("weighs the PPO loss, which --no-ppo turns off; drop one of them",
                                             param_hint=flag)
        geo = encoder == "geo"
        # --gn-iterations 0: no solve in the state (gn_state off), stored as 0 iterations;
        # --model-grid is a geo setting (stored as 0 for pointnet)
        agent = replace(_C.agent, fusion=fusion, encoder=encoder, gn_state=geo and gn_iterations > 0,
                        gn_iterations=gn_iterations, model_grid=model_grid if geo else 0,
                        dense_prev=dense_prev,
                        separate_trunks=separate_trunks, final_relu=final_relu, widths=width_tuple,
                        source_points=segment_points, target_points=model_points,
                        iterations=iterations)
        cfg = replace(_C, agent=agent, epochs=epochs, batches_per_epoch=batches, batch_size=batch_size,
                      scenes=n_scenes, val_scenes=n_val_scenes,
                      scene_frames=scene_frames, noise=noise, camera_paths=str(camera_paths) if camera_paths else None,
                      lr=lr, lr_drop_epoch=lr_drop_epoch, bc_coef=bc_coef, seg_coef=seg_coef,
                      expert_mix=expert_mix, expert_mix_final=expert_mix_final, expert_mix_epochs=expert_mix_epochs,
                      rollout=rollout, ppo=ppo, ppo_clip=ppo_clip, value_coef=value_coef, entropy_coef=entropy_coef,
                      buffer_fraction=buffer_fraction, snapshot_every=snapshot_every, device=device,
                      threads=threads, probe_samples=probe_samples, seed=seed,
                      real_depth=str(real_depth) if real_depth else None, real_depth_frames=real_depth_frames)
    except ValueError as exc:
        raise typer.BadParameter(str(exc))
    _start(cfg, out, restart, cache, export, ddp, overwrite)


def _start(cfg: TrainConfig, out: Path, restart: bool, cache: Optional[Path], export: Optional[Path],
           ddp: int, overwrite: bool = False) -> None:
    """Check the outputs, then train here or in ``ddp`` local processes (a test may replace it)."""
    from trackagent.run.rundir import OutputError, check_output_dir, check_output_file, read_config

    check_output_dir(out)
    kind = (read_config(out) or {}).get("kind") or ("sweep" if (out / "sweep.json").exists() else None)
    if kind:  # a track / eval / sweep folder: training would replace its config.json
        raise OutputError(f"--out {out} holds a {kind} run, not a training run: give another --out")
    if export:
        check_output_file(export, "--export", ".pt", overwrite)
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
                real = (f", real depth ADD / ADI AUC {info['real_add_auc']:.1f} / {info['real_adi_auc']:.1f}"
                        if "real_add_auc" in info else "")
                bar.console.print(f"epoch {done}/{total}: {info['steps']:,} agent steps, {info['steps_per_s']:.0f} steps/s"
                                  f"{probe}, validation ADD AUC {info['val_add_auc']:.1f}{real}")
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


@friendly
def train_detector_cmd(
    records: List[Path] = typer.Argument(..., metavar="RECORDS...", help="Records tables (records.csv, "
                                         "records_<tracker>.csv) or run directories of runs with ground truth."),
    out: Path = typer.Option(Path("runs/loss_detector.json"), "--detector-out", metavar="FILE.json",
                              help="The detector file to write."),
    lost_mm: float = typer.Option(30.0, "--lost-mm", min=0.0, metavar="MM",
                                  help="A sample is lost when its ADD after the frame exceeds this."),
    tracker: Optional[str] = typer.Option(None, "--tracker", metavar="NAME",
                                          help="Tracker the rollouts are of (recorded in the file; default: from "
                                          "the records' names)."),
    l2: float = typer.Option(1e-2, "--l2", min=0.0, metavar="W", callback=_finite("--l2"),
                             help="L2 penalty on the standardised weights."),
    overwrite: bool = typer.Option(False, "--overwrite", help="Replace an existing --detector-out file."),
):
    """Fit a loss detector (what --reinit learned reads) on labelled rollouts: the records of
    track / eval runs on scenes with ground truth. Prints its held-out precision / recall."""
    from trackagent.run.rundir import check_output_file
    from trackagent.score.records import find_records, tracker_of
    from trackagent.train.detector import train_detector

    check_output_file(out, "--detector-out", ".json", overwrite)
    paths = [find_records(p, tracker) if p.is_dir() else p for p in records]
    seen: dict[Path, Path] = {}
    for given, p in zip(records, paths):
        if p.resolve() in seen:
            raise typer.BadParameter(f"{given} and {seen[p.resolve()]} are one records table ({p}): each rollout "
                                     "counts once", param_hint="RECORDS")
        seen[p.resolve()] = given
    trackers = {p: tracker_of(p) for p in paths}
    named = sorted({t for t in trackers.values() if t})
    if len(named) > 1 or (tracker and named and named != [tracker]):
        listed = ", ".join(f"{p} ({t or 'unknown'})" for p, t in trackers.items())
        raise typer.BadParameter(f"a detector is fitted on one tracker's rollouts; these are of {', '.join(named)}"
                                 + (f", not --tracker {tracker}" if tracker else "") + f": {listed}",
                                 param_hint="RECORDS")
    name = tracker or (named[0] if named else "")
    try:
        det, report = train_detector(paths, lost_mm=lost_mm, tracker=name, l2=l2)
    except ValueError as exc:
        raise typer.BadParameter(str(exc), param_hint="RECORDS") from None
    out.parent.mkdir(parents=True, exist_ok=True)
    det.save(out)
    console.print(f"{report['samples']} samples ({report['lost']} lost, ADD > {lost_mm:g} mm) from "
                  f"{report['scenes']} scene rollout(s); signals: {', '.join(det.signals)}")
    table = report.get("held_out", {}).get("table", [])
    for row in table:
        console.print(f"  held out, p > {row['threshold']:.1f}: precision {row['precision']:.2f}, "
                      f"recall {row['recall']:.2f} ({row['fired']} fired)")
    if table and not any(row["fired"] and row["precision"] > 0 for row in table):
        console.print("warning: on the held-out scenes the detector found no lost sample at any threshold: "
                      "--reinit learned with it will not reinit where tracking is lost; give more rollouts with "
                      "losses", highlight=False, soft_wrap=True)
    console.print(f"wrote {out}")


def _check_run_used(run_dir: Path, checkpoint: Path) -> None:
    """A usage error when the run's config.json records checkpoints (their SHA-256) and none of
    them is ``checkpoint``: the thresholds would be calibrated on another network's rollouts."""
    from trackagent.run.rundir import read_config
    from trackagent.runtime import file_sha256

    found: list[str] = []

    def walk(o) -> None:
        if isinstance(o, dict):
            found.extend(v for k, v in o.items() if k == "checkpoint_sha256" and isinstance(v, str))
            for v in o.values():
                walk(v)
        elif isinstance(o, list):
            for v in o:
                walk(v)

    walk(read_config(run_dir) or {})
    if found and file_sha256(checkpoint) not in found:
        raise typer.BadParameter(f"{checkpoint} is not the checkpoint the run in {run_dir} tracked with (its SHA-256 "
                                 "differs from every one the run recorded): calibrate on that checkpoint's own "
                                 "rollouts", param_hint="--checkpoint")


@friendly
def calibrate_auto_cmd(
    run_dir: Path = typer.Argument(..., metavar="RUN_DIR", help="An eval / track run of the checkpoint with "
                                   "--reinit every:N on scenes with ground truth (not test scenes)."),
    checkpoint: Path = typer.Option(..., "--checkpoint", metavar="FILE.pt", help="The checkpoint the run tracked with."),
    out: Path = typer.Option(..., "--checkpoint-out", metavar="FILE.pt",
                              help="The calibrated copy of the checkpoint to write."),
    tracker: Optional[str] = typer.Option(None, "--tracker", metavar="NAME",
                                          help="Which tracker's records in RUN_DIR (default: its only one)."),
    window: int = typer.Option(5, "--window", min=1, metavar="N", help="Frames the step size is averaged over "
                               "(plain auto's window)."),
    lost_fraction: float = typer.Option(0.1, "--lost-fraction", min=0.0, metavar="F",
                                        help="A frame is lost when its ADD exceeds F x the object's diameter."),
    target_rate: Optional[float] = typer.Option(
        None, "--target-rate", metavar="R", help="Instead of Youden's J, the threshold that fires on this share of the "
        "object-frames (e.g. 0.033: once per 30, every:30's rate)."),
    overwrite: bool = typer.Option(False, "--overwrite", help="Replace an existing --checkpoint-out file."),
):
    """Calibrate plain `auto`'s step threshold for one checkpoint on its own rollouts (Youden's J
    between lost and tracked frames) and store it in a copy of the checkpoint, where `--reinit
    auto` reads it."""
    from trackagent.data.objects import ycbv_table
    from trackagent.eval.calibrate import calibrate_step_max, write_calibrated_checkpoint
    from trackagent.run.rundir import check_output_file
    from trackagent.score.records import find_records, read_records

    check_output_file(out, "--checkpoint-out", ".pt", overwrite)
    path = find_records(run_dir, tracker) if run_dir.is_dir() else run_dir
    _check_run_used(path.parent, checkpoint)
    rows = read_records(path)
    table = ycbv_table()
    diameters = {oid: float(e["diameter_mm"]) for oid, e in table.items()}
    try:
        cal = calibrate_step_max(rows, diameters, window=window, lost_fraction=lost_fraction, target_rate=target_rate)
    except ValueError as exc:
        raise typer.BadParameter(str(exc), param_hint="RUN_DIR") from None
    cal["records"] = str(path.resolve())
    write_calibrated_checkpoint(checkpoint, out, cal)
    console.print(f"step threshold {cal['step_max']:.4g} (window {window}): fires on {cal['tpr']:.0%} of the "
                  f"{cal['lost_frames']} lost and {cal['fpr']:.0%} of the {cal['frames'] - cal['lost_frames']} "
                  f"tracked object-frames (ADD > {lost_fraction:g} x diameter = lost); wrote {out}", highlight=False,
                  soft_wrap=True)
