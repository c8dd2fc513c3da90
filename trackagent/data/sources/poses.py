"""Initial poses from a user's own estimator: ``--init-pose FILE``."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Sequence

import numpy as np

from trackagent.data.sources.base import SourceError
from trackagent.files import missing_file

__all__ = ["read_init_poses", "check_rigid"]

_FORMS = ('a 4x4 camera-from-model matrix in metres: JSON [[..],..] or {"OBJ_ID": [[..],..]}, .npy '
          "(4, 4) or (N, 4, 4) in --model order, or whitespace text (4 rows per object)")


def check_rigid(T: np.ndarray, what: str, tol: float = 1e-3) -> np.ndarray:
    """``T`` as a (4, 4) float array if it is a rigid transform with a plausible translation in
    metres; SourceError says what is wrong otherwise."""
    try:
        T = np.asarray(T, dtype=np.float64)
    except (TypeError, ValueError):
        raise SourceError(f"{what}: not a numeric matrix; give {_FORMS}") from None
    if T.shape == (3, 4):
        T = np.vstack([T, [0, 0, 0, 1]])
    if T.shape != (4, 4):
        raise SourceError(f"{what}: expected a 4x4 matrix, got shape {T.shape}; give {_FORMS}")
    if not np.isfinite(T).all():
        raise SourceError(f"{what}: the matrix holds NaN or infinite values; give {_FORMS}")
    R = T[:3, :3]
    if not np.allclose(T[3], [0, 0, 0, 1], atol=1e-6):
        raise SourceError(f"{what}: last row must be 0 0 0 1, got {T[3].tolist()}: not a rigid transform")
    err = float(np.abs(R.T @ R - np.eye(3)).max())
    if err > tol or np.linalg.det(R) < 0:
        raise SourceError(f"{what}: the rotation block is not a rotation (|R^T R - I| = {err:.3g}, det "
                          f"{np.linalg.det(R):.3g}); not a rigid transform: give R orthonormal with det +1")
    dist = float(np.linalg.norm(T[:3, 3]))
    if dist > 20.0:
        raise SourceError(f"{what}: the object is {dist:.1f} m from the camera; translations are in metres "
                          "(a BOP results CSV, in mm, goes to --init results:FILE)")
    U, _, Vt = np.linalg.svd(R)  # re-orthonormalise the few-digit rounding of text files
    T = T.copy()
    T[:3, :3] = U @ Vt
    return T


def _text_matrices(path: Path) -> np.ndarray:
    try:
        vals = np.array([float(x) for x in path.read_text().split()])
    except ValueError:
        raise SourceError(f"{path}: not whitespace-separated numbers; give {_FORMS}") from None
    if vals.size == 0 or vals.size % 16:
        raise SourceError(f"{path}: {vals.size} numbers, expected 16 per object (4x4 matrices); give {_FORMS}")
    return vals.reshape(-1, 4, 4)


def read_init_poses(path: str | Path, obj_ids: Sequence[int]) -> dict[int, np.ndarray]:
    """The first frame's camera-from-model pose of every object (metres), from a JSON, ``.npy``
    or text file (see ``_FORMS``); one matrix for one object, one per object in ``obj_ids``
    order, or a JSON object keyed by object id. SourceError names the problem and the fix."""
    path = Path(path)
    obj_ids = list(obj_ids)
    why = missing_file(path)
    if why:
        raise SourceError(f"--init-pose file {path} {why} (JSON, .npy or text: {_FORMS})")
    suffix = path.suffix.lower()
    if suffix == ".json":
        try:
            obj = json.loads(path.read_text())
        except ValueError as exc:
            raise SourceError(f"{path}: not JSON ({exc}); give {_FORMS}") from None
        if isinstance(obj, dict):
            try:
                poses = {int(k): v for k, v in obj.items()}
            except ValueError:
                raise SourceError(f"{path}: keys must be object ids, got {list(obj)}") from None
            missing = [o for o in obj_ids if o not in poses]
            if missing:
                raise SourceError(f"{path}: no pose for object id(s) {missing} (it has {sorted(poses)}); "
                                  "ids are 1, 2, ... in --model order unless given as --model ID=PATH")
            return {o: check_rigid(poses[o], f"{path} object {o}") for o in obj_ids}
        try:
            mats = np.asarray(obj, dtype=np.float64)
        except (TypeError, ValueError):
            raise SourceError(f"{path}: not a matrix of numbers; give {_FORMS}") from None
    elif suffix == ".npy":
        try:
            mats = np.load(path)
        except (OSError, ValueError) as exc:
            raise SourceError(f"{path}: unreadable .npy ({exc})") from None
    elif suffix == ".csv":
        raise SourceError(f"{path}: a BOP results CSV (mm) is read with --init results:{path}")
    else:
        mats = _text_matrices(path)
    mats = mats.reshape(-1, *mats.shape[-2:]) if mats.ndim >= 2 else mats
    if mats.ndim != 3 or len(mats) != len(obj_ids):
        raise SourceError(f"{path}: {mats.shape[0] if mats.ndim == 3 else 'no'} pose(s) for {len(obj_ids)} "
                          f"object(s); give one 4x4 per object in --model order, or "
                          '{"OBJ_ID": [[..],..]}')
    return {o: check_rigid(m, f"{path} object {o}") for o, m in zip(obj_ids, mats)}
