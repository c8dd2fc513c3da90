"""A folder of depth images: ``DIR/*.png`` (16-bit) or ``DIR/*.npy``, or the same in ``DIR/depth/``,
frames in natural name order (``2.png`` before ``10.png``); optional colour images of the same stem in
``DIR/rgb/`` or ``DIR/color/``; intrinsics from ``--intrinsics``, else the folder's own
``intrinsics.json`` or BOP ``scene_camera.json`` (whose ``depth_scale`` is used when none is given)."""

from __future__ import annotations

import re
from pathlib import Path
from typing import Iterator

import numpy as np
from PIL import Image

from trackagent.data.frame import Frame
from trackagent.data.sources.base import SourceError, depth_units, make_frame
from trackagent.data.sources.intrinsics import check_intrinsics, declared_size, read_camera, write_intrinsics

__all__ = ["DepthFolder", "write_depth_folder"]

_SIXTEEN_BIT = ("I;16", "I;16B", "I;16L", "I")
_COLOR_DIRS = ("rgb", "color")
_CAMERA_FILES = ("intrinsics.json", "scene_camera.json")
"""A folder's own intrinsics files (``write_depth_folder``'s, a BOP scene's), in order of preference."""


def _natural_key(p: Path) -> tuple[list, str]:
    """Sort key of a file name with its digit runs as numbers: 1, 2, ..., 10 (not 1, 10, 2);
    zero-padded names keep their order."""
    parts = re.split(r"(\d+)", p.name.lower())
    return [int(s) if i % 2 else s for i, s in enumerate(parts)], p.name


def _images_in(d: Path) -> list[Path]:
    """The .png / .npy files directly in ``d`` (none when it is not a folder)."""
    return [p for p in d.iterdir() if p.suffix.lower() in (".png", ".npy") and p.is_file()] if d.is_dir() else []


def _depth_files(root: Path) -> list[Path]:
    inner, top = _images_in(root / "depth"), _images_in(root)
    if inner and top:
        raise SourceError(f"{root}: depth images both in it ({len(top)}) and in {root / 'depth'}: which are the "
                          "frames? Move one set out, or give the depth/ folder itself as the source")
    files, d = (inner, root / "depth") if inner else (top, root)
    if not files:
        raise SourceError(f"{root}: no depth images (*.png or *.npy) in it or in {root / 'depth'}")
    kinds = {ext: [p for p in files if p.suffix.lower() == ext] for ext in (".png", ".npy")}
    if kinds[".png"] and kinds[".npy"]:
        raise SourceError(f"{d}: both {len(kinds['.png'])} .png and {len(kinds['.npy'])} .npy depth images; "
                          "one folder must hold one kind: move the other kind out of it")
    return sorted(files, key=_natural_key)


def _own_cameras(root: Path, names=_CAMERA_FILES) -> list[tuple[np.ndarray, float | None, Path]]:
    """``(K, depth_scale, file)`` of each of a folder's own intrinsics files (``names``, in it or,
    for a ``depth/`` folder, beside it), in order of preference; SourceError when two disagree on K."""
    dirs = [root, root.parent] if root.name == "depth" else [root]
    found = [(*read_camera(p), p) for d in dirs for p in (d / n for n in names) if p.is_file()]
    for K, _, p in found[1:]:
        if not np.allclose(K, found[0][0]):
            raise SourceError(f"{root}: {found[0][2]} and {p} give different intrinsics; pass --intrinsics FILE "
                              "to choose, or remove the wrong file")
    return found


def _size(path: Path) -> tuple[int, int]:
    """(height, width) of a depth image without decoding it; SourceError for a foreign,
    non-2-D or 8-bit one."""
    if path.suffix.lower() == ".npy":
        try:
            arr = np.load(path, mmap_mode="r")
        except (OSError, ValueError) as exc:
            raise SourceError(f"{path}: unreadable .npy ({exc}); re-export the depth image") from None
        if arr.ndim != 2:
            raise SourceError(f"{path}: a depth .npy must be 2-D (H, W), got shape {arr.shape}")
        return arr.shape
    try:
        with Image.open(path) as im:
            mode, (w, h) = im.mode, im.size
    except Exception as exc:  # Pillow raises many types for foreign files
        raise SourceError(f"{path}: not a readable PNG ({exc}); re-export the depth image") from None
    if mode not in _SIXTEEN_BIT:
        raise SourceError(f"{path}: an {'8-bit' if mode in ('L', 'P', 'RGB', 'RGBA', 'LA') else mode} PNG; "
                          "depth images must be 16-bit single-channel (units of --depth-scale mm): "
                          "re-export them as 16-bit grayscale")
    return h, w


def _decode(path: Path, convert, what: str) -> np.ndarray:
    """``convert(image)`` of the image at ``path``; SourceError naming the file when it is
    truncated or corrupt (the size check before tracking reads only its header)."""
    try:
        with Image.open(path) as im:
            return convert(im)
    except Exception as exc:  # Pillow raises OSError, SyntaxError, ValueError... for damaged files
        raise SourceError(f"{path}: a truncated or corrupt {what} ({exc}); re-export it, or remove it "
                          "from the folder") from None


class DepthFolder:
    """Frames of a folder of depth images. Every image is checked (size, bit depth) and the
    intrinsics against the image size before the first frame is given out, so a bad folder
    fails before any tracking.

    Intrinsics: ``intrinsics`` (a file), else the folder's ``intrinsics.json`` or BOP
    ``scene_camera.json``. Depth scale (mm per unit): ``depth_scale``, else the ``depth_scale``
    of a BOP ``scene_camera.json`` (the ``intrinsics`` file, else the folder's), else 1.
    ``description`` says where both came from."""

    def __init__(self, root: str | Path, intrinsics: str | Path | None = None, depth_scale: float | None = None):
        self.root = Path(root)
        files = _depth_files(self.root)  # no depth images: say that first (before asking for intrinsics)
        if intrinsics is not None:
            self.K, scale = read_camera(intrinsics)
            k_from = scale_from = Path(intrinsics)
            if scale is None and depth_scale is None:  # the folder's BOP scene_camera.json may still give it
                scale, scale_from = next(((s, p) for _, s, p in _own_cameras(self.root, ("scene_camera.json",))
                                          if s is not None), (None, None))
        else:
            own = _own_cameras(self.root)
            if not own:
                raise SourceError(f"{self.root}: a depth-image folder carries no intrinsics; pass --intrinsics FILE "
                                  "(JSON with fx, fy, cx, cy or a 3x3 K, or a BOP scene_camera.json), or put that "
                                  f"file in the folder as {' or '.join(_CAMERA_FILES)}")
            self.K, _, k_from = own[0]
            scale, scale_from = next(((s, p) for _, s, p in own if s is not None), (None, None))
        if depth_scale is not None:
            self.depth_scale, scale_from = float(depth_scale), "--depth-scale"
        elif scale is not None:
            self.depth_scale = scale
        else:
            self.depth_scale, scale_from = 1.0, "the default"
        if not (np.isfinite(self.depth_scale) and self.depth_scale > 0):
            raise SourceError(f"--depth-scale must be > 0 mm per unit, got {depth_scale}")
        self.files = files
        sizes: dict[tuple[int, int], Path] = {}
        for p in self.files:
            sizes.setdefault(_size(p), p)
        if len(sizes) > 1:
            (s1, p1), (s2, p2) = list(sizes.items())[:2]
            raise SourceError(f"{self.root}: depth images of different sizes ({p1.name} is {s1[1]}x{s1[0]}, "
                              f"{p2.name} is {s2[1]}x{s2[0]}); one folder must hold one camera's images")
        self.size = next(iter(sizes))
        declared = declared_size(k_from)
        if declared is not None and declared != (self.size[1], self.size[0]):
            raise SourceError(f"{k_from} gives the intrinsics of {declared[0]}x{declared[1]} images, but the depth "
                              f"images of {self.root} are {self.size[1]}x{self.size[0]}: give these images' intrinsics "
                              "(fx, cx scale with the width, fy, cy with the height)")
        check_intrinsics(self.K, self.size, f"{self.root} with intrinsics {k_from}")
        k_how = "--intrinsics " if intrinsics is not None else ""
        self.description = (f"depth folder {self.root} ({len(self.files)} frames, {self.size[1]}x{self.size[0]}; "
                            f"intrinsics from {k_how}{k_from}, depth scale {self.depth_scale:g} mm/unit from "
                            f"{scale_from})")

    def __len__(self) -> int:
        return len(self.files)

    def _color(self, depth_path: Path) -> np.ndarray | None:
        base = depth_path.parent.parent if depth_path.parent.name == "depth" else depth_path.parent
        for d in _COLOR_DIRS:
            for ext in (".png", ".jpg", ".jpeg"):
                p = base / d / (depth_path.stem + ext)
                if p.is_file():
                    return _decode(p, lambda im: np.asarray(im.convert("RGB")), "colour image")
        return None

    def __iter__(self) -> Iterator[Frame]:
        scale = np.float32(self.depth_scale / 1000.0)
        for index, p in enumerate(self.files):
            if p.suffix.lower() == ".npy":
                try:
                    raw = np.load(p)
                except (OSError, ValueError, EOFError) as exc:
                    raise SourceError(f"{p}: unreadable .npy ({exc}); re-export the depth image") from None
            else:
                raw = _decode(p, np.asarray, "depth image")
            yield make_frame(index, raw.astype(np.float32) * scale, self.K, color=self._color(p),
                             depth_scale_mm=self.depth_scale)

    def close(self) -> None:
        pass


def write_depth_folder(root: str | Path, depths_m, K: np.ndarray, depth_scale: float = 1.0) -> Path:
    """Write depth images (metres) as ``ROOT/depth/000000.png`` ... (16-bit, ``depth_scale``
    mm per unit) and ``ROOT/intrinsics.json``; returns ROOT."""

    root = Path(root)
    (root / "depth").mkdir(parents=True, exist_ok=True)
    for i, d in enumerate(depths_m):
        Image.fromarray(depth_units(d, depth_scale)).save(root / "depth" / f"{i:06d}.png", compress_level=1)
    write_intrinsics(root / "intrinsics.json", K)
    return root
