"""Camera intrinsics files for sources that do not carry their own."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from trackagent.data.sources.base import SourceError
from trackagent.files import missing_file

__all__ = ["read_intrinsics", "read_camera", "check_intrinsics", "write_intrinsics"]

_KEYS = ("fx", "fy", "cx", "cy")
_FORMS = ('{"fx": .., "fy": .., "cx": .., "cy": ..}, {"K": [[..], [..], [..]]} or a BOP '
          'scene_camera.json')
_EXPECTED = "expected keys fx, fy, cx, cy (pixels), or K (3x3), or a BOP scene_camera.json (cam_K)"
_MIN_FOCAL = 0.2
"""Smallest plausible focal length, in image widths (a horizontal field of view of 136 degrees)."""


def _show(value: object) -> str:
    text = json.dumps(value)
    return text if len(text) <= 40 else text[:37] + "..."


def _number(value: object, key: str, where: str) -> float:
    """``value`` as a float; SourceError naming ``key`` for a non-number (a bool is not 1.0)."""
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise SourceError(f"{where}: {key} must be a number, got {_show(value)}; {_EXPECTED}")
    return float(value)


def _matrix(value: object, key: str, where: str) -> np.ndarray:
    """A 3x3 K from 3 rows of 3 numbers or 9 numbers; SourceError naming the bad element."""
    flat = value
    if isinstance(value, list) and len(value) == 3 and all(isinstance(r, list) and len(r) == 3 for r in value):
        flat = [x for r in value for x in r]
    if not isinstance(flat, list) or len(flat) != 9:
        raise SourceError(f"{where}: {key} must be 3x3 (3 rows of 3 numbers, or 9 numbers), got {_show(value)}; "
                          f"{_EXPECTED}")
    K = np.array([_number(x, f"{key}[{i // 3}][{i % 3}]", where) for i, x in enumerate(flat)]).reshape(3, 3)
    if K[1, 0] != 0 or K[2, 0] != 0 or K[2, 1] != 0 or K[2, 2] != 1:
        raise SourceError(f"{where}: {key} must be [[fx, 0, cx], [0, fy, cy], [0, 0, 1]], got last rows "
                          f"{K[1].tolist()}, {K[2].tolist()} (a transposed K?); give K row by row")
    return K


def _k_of(entry: object, where: str) -> np.ndarray | None:
    """K of one JSON object; None when it holds none of the known keys; SourceError naming
    the missing ones when it holds some of fx / fy / cx / cy, or naming a value that is not a number."""
    if not isinstance(entry, dict):
        return None
    for key in ("K", "cam_K"):
        if key in entry:
            K = _matrix(entry[key], key, where)
            given = [k for k in _KEYS if k in entry]
            if given:  # two statements of one camera: they must agree, or neither is trusted
                listed = np.array([K[0, 0], K[1, 1], K[0, 2], K[1, 2]])
                values = np.array([_number(entry[k], k, where) for k in _KEYS if k in entry])
                if not np.allclose(listed[[_KEYS.index(k) for k in given]], values, rtol=1e-6, atol=1e-9):
                    raise SourceError(f"{where}: {key} and {', '.join(given)} give different intrinsics; keep one "
                                      "of them")
            return K
    missing = [k for k in _KEYS if k not in entry]
    if len(missing) == len(_KEYS):
        return None
    if missing:
        raise SourceError(f"{where}: missing key{'s' if len(missing) > 1 else ''} {', '.join(missing)}; "
                          f"{_EXPECTED}")
    fx, fy, cx, cy = (_number(entry[k], k, where) for k in _KEYS)
    return np.array([[fx, 0, cx], [0, fy, cy], [0, 0, 1]])


def _bop_depth_scale(entry: dict, where: str) -> float | None:
    if "depth_scale" not in entry:
        return None
    scale = _number(entry["depth_scale"], "depth_scale", where)
    if not (np.isfinite(scale) and scale > 0):
        raise SourceError(f"{where}: depth_scale must be > 0 mm per unit, got {scale}")
    return scale


def read_camera(path: str | Path) -> tuple[np.ndarray, float | None]:
    """``(K, depth_scale)`` of an intrinsics file (see ``read_intrinsics``): ``depth_scale`` is a
    BOP ``scene_camera.json``'s (its first image's, mm per depth unit), None for the other forms
    or when it has none."""
    path = Path(path)
    why = missing_file(path)
    if why:
        raise SourceError(f"intrinsics file {path} {why} (a JSON file: {_FORMS})")
    try:
        obj = json.loads(path.read_text())
    except (ValueError, UnicodeDecodeError) as exc:
        raise SourceError(f"{path}: not readable intrinsics ({exc}); give {_FORMS}") from None
    K = _k_of(obj, str(path))
    scale = _bop_depth_scale(obj, str(path)) if K is not None and isinstance(obj, dict) else None
    if K is None and isinstance(obj, dict) and obj and all(str(k).isdigit() for k in obj):
        first = min(obj, key=int)  # BOP scene_camera.json: {"im_id": {"cam_K": [...], "depth_scale": ..}}
        K = _k_of(obj[first], f"{path} (image {first})")
        if K is None:
            raise SourceError(f"{path}: image {first} has no cam_K; {_EXPECTED}")
        scale = _bop_depth_scale(obj[first], f"{path} (image {first})")
        for im, entry in obj.items():  # one camera for every frame: per-image K / depth_scale are not read
            try:
                other = _k_of(entry, f"{path} (image {im})") if isinstance(entry, dict) else None
            except SourceError:  # not a camera matrix: only the first image's is read
                other = None
            if other is not None and not np.allclose(other, K, rtol=1e-6, atol=1e-6):
                raise SourceError(f"{path}: image {im}'s cam_K differs from image {first}'s; a depth source has one "
                                  "camera for all its frames (split the folder, or give --intrinsics FILE)")
            if other is not None and "depth_scale" in entry and \
                    _bop_depth_scale(entry, f"{path} (image {im})") != scale:
                raise SourceError(f"{path}: image {im}'s depth_scale differs from image {first}'s; a depth source "
                                  "has one depth scale for all its frames")
    if K is None:
        raise SourceError(f"{path}: no intrinsics found; {_EXPECTED}")
    if not np.isfinite(K).all() or K[0, 0] <= 0 or K[1, 1] <= 0:
        raise SourceError(f"{path}: focal lengths must be positive and finite, got fx={K[0, 0]} fy={K[1, 1]}")
    return K, scale


def declared_size(path: str | Path) -> tuple[int, int] | None:
    """(width, height) an intrinsics JSON says its camera's images have (``"width"`` and
    ``"height"`` beside fx, fy, cx, cy or K), or None when it says nothing (or is not a JSON
    object); read so that a K for other images is refused, not applied."""
    try:
        obj = json.loads(Path(path).read_text())
    except (OSError, ValueError, UnicodeDecodeError):
        return None
    if not isinstance(obj, dict) or "width" not in obj or "height" not in obj:
        return None
    w, h = (_number(obj[k], k, str(path)) for k in ("width", "height"))
    return int(w), int(h)


def read_intrinsics(path: str | Path) -> np.ndarray:
    """(3, 3) OpenCV intrinsics (pixels) from a JSON file: ``fx``/``fy``/``cx``/``cy``, a 3x3
    ``K`` (or 9 numbers), or a BOP ``scene_camera.json`` (its first image's ``cam_K``). Values must
    be JSON numbers (``true``, ``"50"`` or ``null`` are refused, naming the key)."""
    return read_camera(path)[0]


ASPECT_RANGE = (0.8, 1.25)
"""Plausible fy / fx (the pixel aspect ratio): real depth cameras are within ~1 % of square
(Kinect / Xtion / RealSense; YCB-V's 1066.8 / 1067.5); outside this range the intrinsics are
another camera's, another image size's, or a typo."""


def check_intrinsics(K: np.ndarray, size: tuple[int, int], where: str) -> None:
    """SourceError unless ``K`` can be the intrinsics of (height, width) ``size`` images:
    fx and fy at least 0.2 x the width (smaller ones are normalised, or for another image size),
    fy / fx within ``ASPECT_RANGE``,
    a principal point not the centre of the transposed image (images saved (W, H)), inside the image."""
    h, w = size
    fx, fy, cx, cy = (float(v) for v in (K[0, 0], K[1, 1], K[0, 2], K[1, 2]))
    name, f = ("fx", fx) if fx <= fy else ("fy", fy)
    if f < _MIN_FOCAL * w:
        if f < 10:
            raise SourceError(f"{where}: intrinsics look normalised ({name}={f:.4g} for a {w}-px wide image); "
                              "give them in pixels")
        raise SourceError(f"{where}: {name}={f:.4g} is implausibly small for a {w}-px wide image (at least "
                          f"{_MIN_FOCAL * w:.4g} expected): give the intrinsics of these images, in pixels")
    lo, hi = ASPECT_RANGE
    if not lo <= fy / fx <= hi:
        raise SourceError(f"{where}: fy / fx = {fy / fx:.3g} (fx={fx:.4g}, fy={fy:.4g}): depth cameras have square pixels "
                          f"to within a few per cent (expected {lo:g}-{hi:g}); check that fx and fy are this "
                          "camera's, in pixels of this image size, and not swapped with cx / cy")
    if w != h:
        off = max(abs(cx - w / 2) / w, abs(cy - h / 2) / h)
        off_transposed = max(abs(cx - h / 2) / h, abs(cy - w / 2) / w)
        if off > 0.1 and off_transposed < 0.05:
            raise SourceError(f"{where}: the depth images look transposed: they are {w}x{h} (WxH) but the principal "
                              f"point (cx={cx:.4g}, cy={cy:.4g}) is the centre of a {h}x{w} image; save them as "
                              "(H, W) arrays, or give the intrinsics of these images")
    if not (0 <= cx <= w and 0 <= cy <= h):
        raise SourceError(f"{where}: the principal point (cx={cx:.4g}, cy={cy:.4g}) lies outside the {w}x{h} "
                          "images: give the intrinsics of these images (cx, cy in pixels of this image size)")


def write_intrinsics(path: str | Path, K: np.ndarray) -> None:
    """Write ``{"fx", "fy", "cx", "cy"}`` (what ``read_intrinsics`` reads)."""
    K = np.asarray(K, dtype=np.float64)
    Path(path).write_text(json.dumps({"fx": K[0, 0], "fy": K[1, 1], "cx": K[0, 2], "cy": K[1, 2]}, indent=1) + "\n")
