"""``trackagent load ...``: make or fetch datasets, then print a summary table."""

from __future__ import annotations

import shutil
from pathlib import Path
from typing import List, Optional

import typer
from rich.console import Console
from rich.table import Table

from .common import console, friendly, progress_bar

app = typer.Typer(no_args_is_help=True, help="Generate, replicate or fetch a dataset.")


def print_summary(root: Path, split: Optional[str] = None) -> None:
    """Scenes, objects and frames of a BOP dataset (split) as a table."""
    from trackagent.bop import BopDataset

    ds = BopDataset(root, split)
    table = Table(title=f"{root} ({ds.split})")
    for col in ("scene", "objects", "frames", "keyframes"):
        table.add_column(col, justify="right" if col != "objects" else "left")
    n_frames = 0
    for sid in ds.scene_ids():
        sc = ds.scene(sid)
        n_frames += len(sc.im_ids)
        table.add_row(f"{sid:06d}", ",".join(map(str, sc.obj_ids())), str(len(sc.im_ids)),
                      str(len(sc.keyframes)) if sc.keyframes else "-")
    table.add_row("all", "", str(n_frames), "", style="bold")
    Console().print(table)


def _replace_dir(out: Path, force: bool) -> None:
    if out.exists():
        if not force:
            raise typer.BadParameter(f"{out} exists; pass --force to regenerate it", param_hint="--out")
        shutil.rmtree(out)


def _generate(out: Path, cfg) -> None:
    from trackagent.synth import generate_synth

    with progress_bar(console) as bar:
        task = bar.add_task(f"ycbv-synth {cfg.split}", total=None)
        generate_synth(out, cfg, progress=lambda d, t: bar.update(task, completed=d, total=t))


def generate_default() -> Path:
    """Generate the embedded default dataset (``ycbv-synth`` test split, default config)."""
    from trackagent.evaluate import resolve_dataset
    from trackagent.synth import SynthConfig

    out = resolve_dataset("ycbv-synth")
    _generate(out, SynthConfig())
    return out


@app.command("ycbv-synth")
@friendly
def ycbv_synth(
    out: Optional[Path] = typer.Option(None, "--out", metavar="DIR", help="Dataset root (default data/ycbv-synth)."),
    scenes: Optional[str] = typer.Option(None, "--scenes", metavar="IDS", help="Scene ids (default: 48-59 for test, 1-20 for train)."),
    split: str = typer.Option("test", "--split", metavar="test|train", help="Which split to generate."),
    frames: Optional[int] = typer.Option(None, "--frames", min=2, metavar="N", help="Frames per scene."),
    seed: int = typer.Option(0, "--seed", metavar="N", help="Random seed of the scene layouts and sensor noise."),
    force: bool = typer.Option(False, "--force", help="Overwrite an existing split."),
):
    """Deterministic synthetic YCB-V-like dataset in BOP format."""
    from dataclasses import replace

    from trackagent.evaluate import parse_ids, resolve_dataset
    from trackagent.synth import SynthConfig

    if split not in ("test", "train"):
        raise typer.BadParameter("use test or train", param_hint="--split")
    out = out or resolve_dataset("ycbv-synth")
    cfg = SynthConfig(split=split, seed=seed)
    if scenes:
        cfg = replace(cfg, scenes=tuple(parse_ids(scenes)))
    elif split == "train":
        cfg = replace(cfg, scenes=tuple(range(1, 21)))
    if frames:
        cfg = replace(cfg, frames=frames)
    _replace_dir(out / split, force)
    _generate(out, cfg)
    print_summary(out, split)


@app.command("replica")
@friendly
def replica(
    poses: List[Path] = typer.Option(..., "--poses", metavar="DIR...", help="BOP scene folder(s) with scene_gt.json + scene_camera.json; "
                                     "several may follow one --poses (e.g. test_gt/0000{48..53})."),
    more_poses: Optional[List[Path]] = typer.Argument(None, hidden=True),
    out: Path = typer.Option(Path("data/ycbv-replica"), "--out", metavar="DIR", help="Dataset root to write."),
    frames: str = typer.Option("keyframes", "--frames", metavar="keyframes|all", help="Render the official keyframes or every frame."),
    max_frames: Optional[int] = typer.Option(None, "--max-frames", min=1, metavar="N", help="Render at most N frames per scene."),
    force: bool = typer.Option(False, "--force", help="Overwrite existing scenes."),
):
    """Render depth + masks for existing BOP pose annotations (the "YCB-V replica")."""
    from trackagent.synth import ReplicaConfig, make_replica

    if frames not in ("keyframes", "all"):
        raise typer.BadParameter("use keyframes or all", param_hint="--frames")
    poses = list(poses) + list(more_poses or [])
    for p in poses:
        if not (p / "scene_gt.json").is_file():
            raise typer.BadParameter(f"{p} has no scene_gt.json", param_hint="--poses")
        target = out / "test" / p.name
        if target.exists():
            _replace_dir(target, force)
    cfg = ReplicaConfig(frames=frames, max_frames=max_frames)
    with progress_bar(console) as bar:
        task = bar.add_task("replica", total=None)
        make_replica(list(poses), out, cfg, progress=lambda d, t: bar.update(task, completed=d, total=t))
    print_summary(out)


@app.command("ycbv")
@friendly
def ycbv(
    source: Optional[Path] = typer.Option(None, "--source", metavar="DIR|ARCHIVE", help="Local BOP folder or archive (.zip/.tar.gz)."),
    out: Path = typer.Option(Path("data/ycbv"), "--out", metavar="DIR", help="Dataset root to write."),
    url: Optional[str] = typer.Option(None, "--url", metavar="URL", help="Download URL (default: the BOP hosting of the YCB-V test split)."),
    sha256: Optional[str] = typer.Option(None, "--sha256", metavar="HEX", help="Expected checksum of the archive."),
):
    """The real YCB-V (BOP test split): import from a local folder/archive, or download."""
    from trackagent import datasets

    if source is None:
        url = url or datasets.DEFAULT_YCBV_URL
        archive = out.parent / "downloads" / (Path(url).name or "ycbv_download")  # resumable .part beside it
        archive.parent.mkdir(parents=True, exist_ok=True)
        with progress_bar(console) as bar:
            task = bar.add_task("download", total=None)
            datasets.download(url, archive, sha256=sha256,
                              progress=lambda d, t: bar.update(task, completed=d, total=t))
        source = archive
    datasets.import_ycbv(source, out)
    print_summary(out)
