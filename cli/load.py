"""``trackagent load ...``: make or fetch datasets, then print a summary table."""

from __future__ import annotations

import contextlib
import shutil
from collections.abc import Callable, Iterable
from dataclasses import replace
from pathlib import Path
from typing import List, Optional

import typer
from trackagent.cli.common import console, friendly, interrupt_hook, progress_bar
from trackagent.cli.options import one_of
from trackagent.cli.signals import exit_code
from trackagent.run.config import FRAMES

DATA_HELP = ("Named datasets (ycbv-synth, ycbv-replica, ycbv) live in $TRACKAGENT_DATA, else "
             "$XDG_CACHE_HOME/trackagent, else ~/.cache/trackagent, wherever you run the command.")
"""Where datasets go, for the --help of load, track and eval."""

app = typer.Typer(no_args_is_help=True, rich_markup_mode=None, help=f"Generate, replicate or fetch a dataset. {DATA_HELP}")


def _default_out(out: Optional[Path], name: str) -> Path:
    """``--out``, or the named dataset's folder of the data root; says where it writes."""
    from trackagent.data.paths import data_root

    if out is None:
        out = data_root() / name
        console.print(f"dataset folder: {out} (set TRACKAGENT_DATA to put datasets elsewhere)", highlight=False)
    return out


def print_summary(root: Path, split: Optional[str] = None) -> None:
    """Scenes, objects and frames of a BOP dataset (split) as a table."""
    from rich.console import Console
    from rich.table import Table

    from trackagent.data.bop import BopDataset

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


@contextlib.contextmanager
def _stoppable(status: Callable[[], dict], scene_ids, again: str):
    """Ctrl-C during a generation: one line with what is complete and how to go on, exit 130
    (finished scenes are kept; the interrupted one leaves nothing behind)."""
    try:
        yield
    except KeyboardInterrupt:
        st = status()
        done = [s for s in scene_ids if st.get(s) == "done"]
        console.print(f"[yellow]interrupted:[/] {len(done)} of {len(scene_ids)} scene(s) complete; {again}",
                      highlight=False)
        raise typer.Exit(exit_code())


def _generate(out: Path, cfg, again: str = "run the same command again to resume") -> None:
    from trackagent.data.synth import generate_synth, synth_scene_status

    cfg = cfg.resolved()
    with _stoppable(lambda: synth_scene_status(out, cfg), cfg.scenes, again), progress_bar(console) as bar:
        task = bar.add_task(f"ycbv-synth {cfg.split}", total=None)
        stop = interrupt_hook("render")

        def progress(done: int, total: int) -> None:
            bar.update(task, completed=done, total=total)
            stop(done)

        generate_synth(out, cfg, progress=progress)


def ensure_scenes(name: str, scene_ids: Iterable[int]) -> None:
    """Before a command reads ``scene_ids`` of dataset ``name``: the first use of a scene of the
    embedded ``ycbv-synth`` renders just that scene (with the settings the dataset was made
    with); elsewhere a scene that an interrupted generation left unfinished is named, with the
    command that finishes it."""
    from trackagent.data.catalog import resolve_dataset
    from trackagent.data.synth import SynthConfig, read_manifest
    from trackagent.errors import EvalError

    root = resolve_dataset(name)
    split_dir = root / "test"
    manifest = read_manifest(split_dir)
    absent = [s for s in sorted(set(scene_ids))
              if not (split_dir / f"{s:06d}").is_dir() or f"{s:06d}" in manifest["pending"]]
    if not absent:
        return
    if name == "ycbv-synth":
        if manifest.get("kind") == "synth":
            cfg = SynthConfig.from_dict(manifest["config"])
        elif not any(split_dir.glob("0*")):
            cfg = SynthConfig()
        else:
            return  # scenes made by something else: leave them; the reader names what is there
        made = SynthConfig(split=cfg.split).resolved().scenes
        unknown = [s for s in absent if s not in made]
        if unknown:  # before generating any other scene
            there = sorted(int(p.name) for p in split_dir.glob("0*")
                           if p.is_dir() and p.name.isdigit() and p.name not in manifest["pending"])
            raise EvalError(f"scene(s) {', '.join(map(str, unknown))} not in {name}: it holds "
                            f"{', '.join(map(str, there)) or 'no scene yet'}, and generates scenes "
                            f"{min(made)}..{max(made)} (the YCB-V test videos) on first use")
        todo = tuple(absent)
        if todo:
            console.print(f"[cyan]first use of scene(s) {', '.join(map(str, todo))}: generating "
                          f"{'it' if len(todo) == 1 else 'them'} into {root} ({cfg.frames} frames each)[/]",
                          highlight=False)
            _generate(root, replace(cfg, scenes=todo), again="the next command generates the rest")
        return
    unfinished = [s for s in absent if f"{s:06d}" in manifest["pending"]]
    if unfinished:
        raise EvalError(f"scene(s) {unfinished} of {root} are not there: their generation was interrupted; "
                        f"run `{_resume_command(root, manifest, unfinished)}` to finish them")


def _resume_command(root: Path, manifest: dict, scene_ids: list[int]) -> str:
    """The ``trackagent load`` line that finishes the pending ``scene_ids`` of a manifest."""
    pending = [manifest["pending"][f"{s:06d}"] for s in scene_ids]
    if manifest.get("kind") == "replica":
        poses = " ".join(str(e.get("source", "POSES")) for e in pending)
        return f"trackagent load replica --out {root} --poses {poses}"
    cfg = pending[0].get("config", {})
    split = " --split train" if cfg.get("split") == "train" else ""
    return (f"trackagent load ycbv-synth --out {root}{split} --scenes {','.join(map(str, scene_ids))} "
            f"--scene-frames {cfg.get('frames', 90)} --seed {cfg.get('seed', 0)}")


@app.command("ycbv-synth", epilog=DATA_HELP)
@friendly
def ycbv_synth(
    out: Optional[Path] = typer.Option(None, "--out", metavar="DIR",
                                       help="Dataset root (default: DATA/ycbv-synth, DATA the data folder below)."),
    scenes: Optional[str] = typer.Option(None, "--scenes", metavar="IDS", help="Scene ids (default: 48-59 for test, 1-20 for train)."),
    split: str = typer.Option("test", "--split", metavar="test|train", help="Which split to generate."),
    scene_frames: Optional[int] = typer.Option(None, "--scene-frames", min=2, metavar="N",
                                               help="Frames per scene (default 90)."),
    seed: int = typer.Option(0, "--seed", min=0, metavar="N", help="Random seed of the scene layouts and sensor noise."),
    overwrite: bool = typer.Option(False, "--overwrite", help="Delete the split and generate it anew (needed when "
                                   "it holds scenes made with other settings)."),
):
    """Deterministic synthetic YCB-V-like dataset in BOP format.

    Resumable: scenes already complete with the same settings are kept, so after an
    interruption the same command finishes the rest.
    """
    from trackagent.data.catalog import parse_ids
    from trackagent.data.synth import MANIFEST_NAME, SynthConfig, synth_scene_status

    if split not in ("test", "train"):
        raise typer.BadParameter("use test or train", param_hint="--split")
    out = _default_out(out, "ycbv-synth")
    try:
        cfg = SynthConfig(split=split, seed=seed)
        if scenes:
            cfg = replace(cfg, scenes=tuple(parse_ids(scenes)))
        elif split == "train":
            cfg = replace(cfg, scenes=tuple(range(1, 21)))
        frames = scene_frames
        if frames:
            cfg = replace(cfg, frames=frames)
    except ValueError as exc:  # SynthConfig's checks, e.g. a test scene outside 48..59
        raise typer.BadParameter(str(exc).replace("split='train'", "--split train"),
                                 param_hint="--scenes") from None
    if overwrite and (out / split).exists():
        shutil.rmtree(out / split)
    status = synth_scene_status(out, cfg)
    other = [s for s, v in status.items() if v == "different"]
    if other:
        raise typer.BadParameter(f"{out / split} holds scene(s) {other} made with other settings or not by "
                                 f"this generator (see {MANIFEST_NAME}); pass --overwrite to regenerate the split, "
                                 "or choose another --out", param_hint="--out")
    done = [s for s in cfg.resolved().scenes if status[s] == "done"]
    if done:
        console.print(f"scene(s) {', '.join(map(str, done))} already complete: kept", highlight=False)
    _generate(out, cfg)
    print_summary(out, split)


@app.command("replica", epilog=DATA_HELP)
@friendly
def replica(
    poses: List[Path] = typer.Option(..., "--poses", metavar="DIR...", help="BOP scene folder(s) with scene_gt.json + scene_camera.json; "
                                     "several may follow one --poses (e.g. test_gt/0000{48..53})."),
    more_poses: Optional[List[Path]] = typer.Argument(None, hidden=True),
    out: Optional[Path] = typer.Option(None, "--out", metavar="DIR",
                                       help="Dataset root to write (default: DATA/ycbv-replica, DATA the data folder below)."),
    frames: str = typer.Option("keyframes", "--frames", metavar="keyframes|all", callback=one_of(FRAMES),
                               help="Render the official keyframes or every frame."),
    max_frames: Optional[int] = typer.Option(None, "--max-frames", min=1, metavar="N", help="Render at most N frames per scene."),
    overwrite: bool = typer.Option(False, "--overwrite", help="Render the given scenes anew, replacing them."),
):
    """Render depth + masks for existing BOP pose annotations (the "YCB-V replica").

    Resumable: scenes already made from the same folders and settings are kept.
    """
    from trackagent.data.synth import (
        MANIFEST_NAME,
        ReplicaConfig,
        make_replica,
        replica_scene_status,
    )

    poses = list(poses) + list(more_poses or [])
    for p in poses:
        if not (p / "scene_gt.json").is_file():
            raise typer.BadParameter(f"{p} has no scene_gt.json", param_hint="--poses")
    out = _default_out(out, "ycbv-replica")
    cfg = ReplicaConfig(frames=frames, max_frames=max_frames)
    status = replica_scene_status(poses, out, cfg)
    other = [p for p in poses if p.name.isdigit() and status.get(int(p.name)) == "different"]
    if other and not overwrite:
        raise typer.BadParameter(f"{', '.join(str(out / 'test' / p.name) for p in other)} exist(s), made from "
                                 f"other poses or settings (see {MANIFEST_NAME}); pass --overwrite to regenerate",
                                 param_hint="--out")
    if overwrite:
        for p in poses:
            if (out / "test" / p.name).exists():
                shutil.rmtree(out / "test" / p.name)
    ids = sorted(status)
    done = [s for s in ids if status[s] == "done" and not overwrite]
    if done:
        console.print(f"scene(s) {', '.join(map(str, done))} already complete: kept", highlight=False)
    with _stoppable(lambda: replica_scene_status(poses, out, cfg), ids, "run the same command again to resume"), \
            progress_bar(console) as bar:
        task = bar.add_task("replica", total=None)
        make_replica(list(poses), out, cfg, progress=lambda d, t: bar.update(task, completed=d, total=t))
    print_summary(out)


@app.command("ycbv", epilog=DATA_HELP)
@friendly
def ycbv(
    source: Optional[Path] = typer.Option(None, "--archive", metavar="DIR|ARCHIVE",
                                          help="Import from a local BOP folder or archive (.zip/.tar.gz) instead of downloading."),
    out: Optional[Path] = typer.Option(None, "--out", metavar="DIR",
                                       help="Dataset root to write (default: DATA/ycbv, DATA the data folder below)."),
    url: Optional[str] = typer.Option(None, "--url", metavar="URL", help="Download URL (default: the BOP hosting of the YCB-V test split)."),
    sha256: Optional[str] = typer.Option(None, "--sha256", metavar="HEX", help="Expected checksum of the archive."),
):
    """The real YCB-V (BOP test split): import from a local folder/archive, or download."""
    from trackagent.data import datasets

    out = _default_out(out, "ycbv")
    if source is None:
        url = url or datasets.DEFAULT_YCBV_URL
        archive = out.parent / "downloads" / (Path(url).name or "ycbv_download")  # resumable .part beside it
        archive.parent.mkdir(parents=True, exist_ok=True)
        with progress_bar(console) as bar:
            task = bar.add_task("download", total=None)
            datasets.download(url, archive, sha256=sha256,
                              progress=lambda d, t: bar.update(task, completed=d, total=t))
        source = archive
    elif sha256 is not None:
        if not Path(source).is_file():
            raise typer.BadParameter("--sha256 checks an archive file, not a folder", param_hint="--sha256")
        datasets.check_sha256(Path(source), sha256)
    datasets.import_ycbv(source, out)
    print_summary(out)
    from trackagent.data.catalog import own_meshes_note

    note = own_meshes_note(out)
    if note:
        console.print(note, highlight=False, soft_wrap=True, markup=False)
