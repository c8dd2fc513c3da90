"""Camera intrinsics files for sources that do not carry their own."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from trackagent.data.sources.base import SourceError

__all__ = ["read_intrinsics", "write_intrinsics"]

_KEYS = ("fx", "fy", "cx", "cy")
_FORMS = ('{"fx": .., "fy": .., "cx": .., "cy": ..}, {"K": [[..], [..], [..]]} or a BOP '
          'scene_camera.json')
_EXPECTED = "expected keys fx, fy, cx, cy (pixels), or K (3x3), or a BOP scene_camera.json (cam_K)"


def _k_of(entry: object, where: Path) -> np.ndarray | None:
    """K of one JSON object; None when it holds none of the known keys; SourceError naming
    the missing ones when it holds some of fx / fy / cx / cy."""
    if not isinstance(entry, dict):
        return None
    for key in ("K", "cam_K"):
        if key in entry:
            return np.asarray(entry[key], dtype=np.float64).reshape(3, 3)
    missing = [k for k in _KEYS if k not in entry]
    if len(missing) == len(_KEYS):
        return None
    if missing:
        raise SourceError(f"{where}: missing key{'s' if len(missing) > 1 else ''} {', '.join(missing)}; "
                          f"{_EXPECTED}")
    fx, fy, cx, cy = (float(entry[k]) for k in _KEYS)
    return np.array([[fx, 0, cx], [0, fy, cy], [0, 0, 1]])


def read_intrinsics(path: str | Path) -> np.ndarray:
    """(3, 3) OpenCV intrinsics (pixels) from a JSON file: ``fx``/``fy``/``cx``/``cy``, a 3x3
    ``K`` (or 9 numbers), or a BOP ``scene_camera.json`` (its first image's ``cam_K``)."""
    path = Path(path)
    if not path.is_file():
        raise SourceError(f"intrinsics file not found: {path} (a JSON file: {_FORMS})")
    try:
        obj = json.loads(path.read_text())
        K = _k_of(obj, path)
        if K is None and isinstance(obj, dict) and obj and all(str(k).isdigit() for k in obj):
            first = min(obj, key=int)  # BOP scene_camera.json: {"im_id": {"cam_K": [...], ...}}
            K = _k_of(obj[first], path)
            if K is None:
                raise SourceError(f"{path}: image {first} has no cam_K; {_EXPECTED}")
    except (ValueError, TypeError) as exc:
        raise SourceError(f"{path}: not readable intrinsics ({exc}); give {_FORMS}") from None
    if K is None:
        raise SourceError(f"{path}: no intrinsics found; {_EXPECTED}")
    if not np.isfinite(K).all() or K[0, 0] <= 0 or K[1, 1] <= 0:
        raise SourceError(f"{path}: focal lengths must be positive and finite, got fx={K[0, 0]} fy={K[1, 1]}")
    return K


def write_intrinsics(path: str | Path, K: np.ndarray) -> None:
    """Write ``{"fx", "fy", "cx", "cy"}`` (what ``read_intrinsics`` reads)."""
    K = np.asarray(K, dtype=np.float64)
    Path(path).write_text(json.dumps({"fx": K[0, 0], "fy": K[1, 1], "cx": K[0, 2], "cy": K[1, 2]}, indent=1) + "\n")
