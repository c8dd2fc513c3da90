"""The common shape of depth sources (``DepthSource``), their frames (``make_frame``) and errors."""

from __future__ import annotations

from typing import Iterator, Protocol

import numpy as np

from trackagent.data.frame import CameraInfo, Frame, intrinsics_problem

__all__ = ["SourceError", "SourceOptionError", "DepthSource", "make_frame", "depth_units"]

SOURCE_SCENE_ID = 0
"""The ``scene_id`` of every frame of a source that is not a BOP dataset (BOP results CSVs
written for it use this scene id)."""


class SourceError(RuntimeError):
    """Bad source input (missing topic, encoding, intrinsics, image ...); the message names
    the problem and the fix."""


class SourceOptionError(SourceError):
    """An option that does not apply to the source given (e.g. ``--depth-scale`` with a bag,
    whose encoding fixes its units): a usage error. ``option`` is the flag, ``reason`` the rest."""

    def __init__(self, option: str, reason: str):
        super().__init__(f"{option}: {reason}")
        self.option, self.reason = option, reason


class DepthSource(Protocol):
    """Frames of one depth stream, in capture order."""

    description: str
    """One line naming the source (shown in progress bars and saved in ``config.json``)."""

    def __iter__(self) -> Iterator[Frame]: ...

    def close(self) -> None: ...


def make_frame(index: int, depth_m: np.ndarray, K: np.ndarray, stamp: float | None = None,
               color: np.ndarray | None = None, depth_scale_mm: float = 1.0) -> Frame:
    """A source's frame record: depth (H, W) metres (0 = no depth; ``Frame`` turns invalid
    values into 0), (3, 3) intrinsics (or its 9 numbers row by row, as an intrinsics file may
    give them), ``im_id`` = ``index``. SourceError for intrinsics that cannot be a camera's
    (``intrinsics_problem``: a shape other than (3, 3) / (9,), fx or fy not positive, NaN ...)."""
    try:
        K = np.asarray(K, dtype=np.float64)
    except (TypeError, ValueError):
        raise SourceError("intrinsics: K must be a (3, 3) matrix of numbers (or 9 numbers, row by row)") from None
    if K.shape == (9,):
        K = K.reshape(3, 3)
    if K.shape != (3, 3):
        raise SourceError(f"intrinsics: K must be (3, 3) (or 9 numbers, row by row), got shape {K.shape}")
    problem = intrinsics_problem(K)
    if problem:
        raise SourceError(problem)
    return Frame(scene_id=SOURCE_SCENE_ID, im_id=int(index),
                 camera=CameraInfo(K=K, depth_scale=float(depth_scale_mm)),
                 depth=depth_m, stamp=stamp, color=color)


def depth_units(depth_m, mm_per_unit: float = 1.0) -> np.ndarray:
    """Depth (metres) as 16-bit integer units of ``mm_per_unit`` millimetres, rounded in float64
    (0 where there is no depth or it does not fit 16 bits): what the depth-folder and the bag
    writers store, so both hold the same numbers."""
    d = np.nan_to_num(np.asarray(depth_m, dtype=np.float64), nan=0.0, posinf=0.0, neginf=0.0)
    units = np.round(d * (1000.0 / mm_per_unit))
    return np.where((units > 0) & (units <= 65535), units, 0).astype(np.uint16)
