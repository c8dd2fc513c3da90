"""Compiled loops (numba) of the per-frame scores: what numpy did in a dozen passes over 2,048
model points per tracked object and frame. Imported only where used (numba costs ~0.5 s to
import): ``trackagent.score.quality``."""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from trackagent.nearest import surface_match

__all__ = ["projection_counts", "fit_numbers", "jump"]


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


@njit(cache=True)
def fit_numbers(cam_from_model, segment, origin, dims, cell, starts, rows, cands, points, gstarts, gorigin, gdims,
                gcell, near):
    """The (N, 3) observed ``segment`` (camera frame) taken into the model frame of the (4, 4)
    rigid pose, and its distances to a ``nearest.SurfaceGrid`` of the model's surface points
    (its fields, as ``nearest.surface_match`` takes them): returns (the fraction within ``near``
    metres, the median distance in metres). What ``quality.pose_quality`` computed in numpy."""
    n = segment.shape[0]
    R = cam_from_model
    tx = -(R[0, 0] * R[0, 3] + R[1, 0] * R[1, 3] + R[2, 0] * R[2, 3])
    ty = -(R[0, 1] * R[0, 3] + R[1, 1] * R[1, 3] + R[2, 1] * R[2, 3])
    tz = -(R[0, 2] * R[0, 3] + R[1, 2] * R[1, 3] + R[2, 2] * R[2, 3])
    local = np.empty((n, 3))
    for i in range(n):
        p0, p1, p2 = segment[i, 0], segment[i, 1], segment[i, 2]
        local[i, 0] = p0 * R[0, 0] + p1 * R[1, 0] + p2 * R[2, 0] + tx
        local[i, 1] = p0 * R[0, 1] + p1 * R[1, 1] + p2 * R[2, 1] + ty
        local[i, 2] = p0 * R[0, 2] + p1 * R[1, 2] + p2 * R[2, 2] + tz
    out_rows = np.empty(n, dtype=np.int64)
    d2 = np.empty(n)
    surface_match(local, np.inf, origin, dims, cell, starts, rows, cands, points, gstarts, gorigin, gdims, gcell,
                  out_rows, d2)
    d = np.sqrt(d2)
    inside = 0
    for i in range(n):
        if d[i] < near:
            inside += 1
    return inside / n, np.median(d)


@njit(cache=True)
def jump(start, cam_from_model):
    """The update from the (4, 4) ``start`` pose to ``cam_from_model``: (rotation angle in
    degrees, translation of the origin in millimetres)."""
    trace = 0.0
    for a in range(3):
        for b in range(3):
            trace += start[b, a] * cam_from_model[b, a]
    c = min(max((trace - 1.0) / 2.0, -1.0), 1.0)
    dx, dy, dz = (cam_from_model[0, 3] - start[0, 3], cam_from_model[1, 3] - start[1, 3],
                  cam_from_model[2, 3] - start[2, 3])
    return math.degrees(math.acos(c)), math.sqrt(dx * dx + dy * dy + dz * dz) * 1000.0
