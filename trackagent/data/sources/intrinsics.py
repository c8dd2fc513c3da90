"""Camera intrinsics files for sources that do not carry their own."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from trackagent.data.sources.base import SourceError

__all__ = ["read_intrinsics", "write_intrinsics"]

_FORMS = ('{"fx": .., "fy": .., "cx": .., "cy": ..}, {"K": [[..], [..], [..]]} or a BOP '
          'scene_camera.json')


def _k_of(entry: object) -> np.ndarray | None:
    if not isinstance(entry, dict):
        return None
    if all(k in entry for k in ("fx", "fy", "cx", "cy")):
        fx, fy, cx, cy = (float(entry[k]) for k in ("fx", "fy", "cx", "cy"))
        return np.array([[fx, 0, cx], [0, fy, cy], [0, 0, 1]])
    for key in ("K", "cam_K"):
        if key in entry:
            return np.asarray(entry[key], dtype=np.float64).reshape(3, 3)
    return None


def read_intrinsics(path: str | Path) -> np.ndarray:
    """(3, 3) OpenCV intrinsics (pixels) from a JSON file: ``fx``/``fy``/``cx``/``cy``, a 3x3
    ``K`` (or 9 numbers), or a BOP ``scene_camera.json`` (its first image's ``cam_K``)."""
    path = Path(path)
    if not path.is_file():
        raise SourceError(f"intrinsics file not found: {path} (a JSON file: {_FORMS})")
    try:
        obj = json.loads(path.read_text())
        K = _k_of(obj)
        if K is None and isinstance(obj, dict) and obj:  # BOP scene_camera.json: {"im_id": {...}}
            K = _k_of(obj[min(obj, key=lambda k: int(k) if str(k).isdigit() else 1 << 62)])
    except (ValueError, TypeError) as exc:
        raise SourceError(f"{path}: not readable intrinsics ({exc}); give {_FORMS}") from None
    if K is None:
        raise SourceError(f"{path}: no intrinsics found; give {_FORMS}")
    if not np.isfinite(K).all() or K[0, 0] <= 0 or K[1, 1] <= 0:
        raise SourceError(f"{path}: focal lengths must be positive and finite, got fx={K[0, 0]} fy={K[1, 1]}")
    return K


def write_intrinsics(path: str | Path, K: np.ndarray) -> None:
    """Write ``{"fx", "fy", "cx", "cy"}`` (what ``read_intrinsics`` reads)."""
    K = np.asarray(K, dtype=np.float64)
    Path(path).write_text(json.dumps({"fx": K[0, 0], "fy": K[1, 1], "cx": K[0, 2], "cy": K[1, 2]}, indent=1) + "\n")
