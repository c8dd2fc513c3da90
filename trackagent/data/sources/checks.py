"""Set-ups that cannot track, refused before the first frame is tracked: a principal point
outside the image, depth whose scale is off by orders of magnitude, an initial pose behind
the camera or outside the image. Each is one ``SourceError`` line naming the likely cause and
the fix (a user's own data; datasets are checked when they are read)."""

from __future__ import annotations

from typing import Mapping

import numpy as np

from trackagent.data.frame import Frame
from trackagent.data.sources.base import SourceError

__all__ = ["check_setup", "DEPTH_RANGE_M"]

DEPTH_RANGE_M = (0.1, 10.0)
"""Plausible median depth of a depth sensor's valid pixels, metres."""


def check_setup(frame: Frame, init_poses: Mapping[int, np.ndarray] | None = None) -> None:
    """SourceError unless the first ``frame`` and the initial poses (camera-from-model, metres)
    can be tracked: principal point inside the image, median valid depth within
    ``DEPTH_RANGE_M``, every initial pose in front of the camera and projecting into the image."""
    h, w = frame.depth.shape
    K = frame.K
    cx, cy = float(K[0, 2]), float(K[1, 2])
    if not (0 <= cx <= w and 0 <= cy <= h):
        raise SourceError(f"intrinsics: the principal point ({cx:.1f}, {cy:.1f}) px lies outside the {w}x{h} image: "
                          "check the intrinsics (cx, cy in pixels of this image size)")
    valid = frame.depth[frame.depth > 0]
    if valid.size:
        med = float(np.median(valid))
        lo, hi = DEPTH_RANGE_M
        if med < lo:
            raise SourceError(f"the first frame's median depth is {med:.4g} m after scaling (expected {lo:g}-{hi:g} m): "
                              f"is the depth in metres or centimetres? --depth-scale is millimetres per unit (1000 "
                              f"for metres, 10 for centimetres)")
        if med > hi:
            raise SourceError(f"the first frame's median depth is {med:.4g} m after scaling (expected {lo:g}-{hi:g} m): "
                              f"--depth-scale is millimetres per unit (e.g. 0.1 for 0.1 mm units)")
    for oid, T in (init_poses or {}).items():
        T = np.asarray(T, dtype=np.float64)
        z = float(T[2, 3])
        if not z > 0:
            raise SourceError(f"the initial pose of object {oid} puts it behind the camera (z = {z:.3g} m): give "
                              "camera-from-model in metres, OpenCV camera (x right, y down, z forward)")
        u = K[0, 0] * T[0, 3] / z + cx
        v = K[1, 1] * T[1, 3] / z + cy
        if not (0 <= u < w and 0 <= v < h):
            raise SourceError(f"the initial pose of object {oid} projects to ({u:.0f}, {v:.0f}) px, outside the {w}x{h} "
                              "image: check the pose (camera-from-model, metres) and the intrinsics")
