"""Compiled loops (numba) of the per-frame scores: what numpy did in a dozen passes over 2,048
model points per tracked object and frame. Imported only where used (numba costs ~0.5 s to
import): ``trackagent.score.quality``."""

from __future__ import annotations

import math

import numpy as np
from numba import njit

__all__ = ["projection_counts"]


@njit(cache=True)
def projection_counts(cam_from_model, points, depth, K, consistent, front):
    """The (4, 4) pose's (M, 3) model ``points`` projected into the (H, W) observed ``depth``
    (metres, 0 = none) with (3, 3) ``K`` (the rounding of ``quality.pose_quality``: pixel
    floor(u + 0.5), points with z > 1 mm): returns (points that land on valid depth, of those
    within ``consistent`` metres of it, of those more than ``front`` metres in front of it)."""
    h, w = depth.shape
    n_valid = n_consistent = n_front = 0
    for i in range(points.shape[0]):
        x = cam_from_model[0, 0] * points[i, 0] + cam_from_model[0, 1] * points[i, 1] + cam_from_model[0, 2] * points[i, 2] + cam_from_model[0, 3]
        y = cam_from_model[1, 0] * points[i, 0] + cam_from_model[1, 1] * points[i, 1] + cam_from_model[1, 2] * points[i, 2] + cam_from_model[1, 3]
        z = cam_from_model[2, 0] * points[i, 0] + cam_from_model[2, 1] * points[i, 1] + cam_from_model[2, 2] * points[i, 2] + cam_from_model[2, 3]
        if not z > 1e-3:
            continue
        u = math.floor(K[0, 0] * x / z + K[0, 2] + 0.5)
        v = math.floor(K[1, 1] * y / z + K[1, 2] + 0.5)
        if not (0 <= u < w and 0 <= v < h):
            continue
        obs = np.float64(depth[int(v), int(u)])
        if not obs > 0:
            continue
        n_valid += 1
        dz = obs - z
        if abs(dz) < consistent:
            n_consistent += 1
        if dz > front:
            n_front += 1
    return n_valid, n_consistent, n_front
