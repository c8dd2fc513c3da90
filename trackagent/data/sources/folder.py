"""A folder of depth images: ``DIR/*.png`` (16-bit) or ``DIR/*.npy``, or the same in ``DIR/depth/``,
frames in name order; optional colour images of the same stem in ``DIR/rgb/`` or ``DIR/color/``."""

from __future__ import annotations

from pathlib import Path
from typing import Iterator

import numpy as np
from PIL import Image

from trackagent.data.frame import Frame
from trackagent.data.sources.base import SourceError, make_frame
from trackagent.data.sources.intrinsics import read_intrinsics, write_intrinsics

__all__ = ["DepthFolder", "write_depth_folder"]

_SIXTEEN_BIT = ("I;16", "I;16B", "I;16L", "I")
_COLOR_DIRS = ("rgb", "color")


def _depth_files(root: Path) -> list[Path]:
    for d in (root / "depth", root):
        if d.is_dir():
            for ext in (".png", ".npy"):
                files = sorted(p for p in d.iterdir() if p.suffix.lower() == ext and p.is_file())
                if files:
                    return files
    raise SourceError(f"{root}: no depth images (*.png or *.npy) in it or in {root / 'depth'}")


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
    """Frames of a folder of depth images. Every image is checked (size, bit depth) before the
    first frame is given out, so a bad folder fails before any tracking."""

    def __init__(self, root: str | Path, intrinsics: str | Path | None = None, depth_scale: float | None = None):
        self.root = Path(root)
        if intrinsics is None:
            raise SourceError(f"{self.root}: a depth-image folder carries no intrinsics; pass --intrinsics FILE "
                              "(JSON with fx, fy, cx, cy or a 3x3 K, or a BOP scene_camera.json)")
        self.K = read_intrinsics(intrinsics)
        self.depth_scale = 1.0 if depth_scale is None else float(depth_scale)
        if not self.depth_scale > 0:
            raise SourceError(f"--depth-scale must be > 0 mm per unit, got {depth_scale}")
        self.files = _depth_files(self.root)
        sizes: dict[tuple[int, int], Path] = {}
        for p in self.files:
            sizes.setdefault(_size(p), p)
        if len(sizes) > 1:
            (s1, p1), (s2, p2) = list(sizes.items())[:2]
            raise SourceError(f"{self.root}: depth images of different sizes ({p1.name} is {s1[1]}x{s1[0]}, "
                              f"{p2.name} is {s2[1]}x{s2[0]}); one folder must hold one camera's images")
        self.size = next(iter(sizes))
        self.description = f"depth folder {self.root} ({len(self.files)} frames, {self.size[1]}x{self.size[0]})"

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
        units = np.clip(np.round(np.asarray(d) * 1000.0 / depth_scale), 0, 65535).astype(np.uint16)
        Image.fromarray(units).save(root / "depth" / f"{i:06d}.png", compress_level=1)
    write_intrinsics(root / "intrinsics.json", K)
    return root
