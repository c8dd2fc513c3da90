"""Compiled (numba) per-pixel loops of the tracking loop, each the same numbers as its numpy
reference in ``trackagent.geometry`` (``tests/test_pixels.py``): one pass over a crop where numpy
makes a dozen. Imported only where used (numba costs ~0.5 s to import)."""

from __future__ import annotations

import numpy as np
from numba import njit

__all__ = ["masked_points", "pose_box"]


@njit(cache=True)
def _masked_points(depth, mask, K, u0, v0):
    h, w = depth.shape
    n = 0
    for v in range(h):
        for u in range(w):
            z = depth[v, u]
            if mask[v, u] and z > 0 and np.isfinite(z):
                n += 1
    out = np.empty((n, 3))
    i = 0
    for v in range(h):
        for u in range(w):
            z = depth[v, u]
            if mask[v, u] and z > 0 and np.isfinite(z):
                zz = np.float64(z)
                out[i, 0] = (u + u0 - K[0, 2]) * zz / K[0, 0]
                out[i, 1] = (v + v0 - K[1, 2]) * zz / K[1, 1]
                out[i, 2] = zz
                i += 1
    return out


def masked_points(depth: np.ndarray, K: np.ndarray, mask: np.ndarray, origin: tuple[int, int] = (0, 0)) -> np.ndarray:
    """``geometry.depth_to_points(depth, K, mask, origin)``: the (N, 3) camera points of the
    pixels of the (h, w) bool ``mask`` with valid depth, row-major, bit for bit (0.1 ms where
    numpy took 0.6 ms for a 20,000-pixel crop, 2-core dev machine)."""
    return _masked_points(depth, np.ascontiguousarray(mask), np.ascontiguousarray(K, dtype=np.float64),
                          int(origin[0]), int(origin[1]))


@njit(cache=True)
def _pose_box(V, T, K, near, width, height, out):
    z_min = np.inf
    u_min = v_min = np.inf
    u_max = v_max = -np.inf
    for i in range(V.shape[0]):
        x = T[0, 0] * V[i, 0] + T[0, 1] * V[i, 1] + T[0, 2] * V[i, 2] + T[0, 3]
        y = T[1, 0] * V[i, 0] + T[1, 1] * V[i, 1] + T[1, 2] * V[i, 2] + T[1, 3]
        z = T[2, 0] * V[i, 0] + T[2, 1] * V[i, 1] + T[2, 2] * V[i, 2] + T[2, 3]
        z_min = min(z_min, z)
        if z > 0:
            u = (K[0, 0] * x + K[0, 1] * y) / z + K[0, 2]
            v = K[1, 1] * y / z + K[1, 2]
            u_min, u_max = min(u_min, u), max(u_max, u)
            v_min, v_max = min(v_min, v), max(v_max, v)
    out[:] = 0
    if V.shape[0] == 0:
        return
    if not z_min > 2 * near:  # clipped at the near plane (or behind): anywhere
        out[2], out[3] = width, height
        return
    u0 = min(max(np.floor(u_min) - 1, 0), width)
    u1 = min(max(np.ceil(u_max) + 2, 0), width)
    v0 = min(max(np.floor(v_min) - 1, 0), height)
    v1 = min(max(np.ceil(v_max) + 2, 0), height)
    if u0 < u1 and v0 < v1:
        out[0], out[1], out[2], out[3] = int(u0), int(v0), int(u1), int(v1)


def pose_box(vertices: np.ndarray, cam_from_model: np.ndarray, K: np.ndarray, near: float, width: int,
             height: int, out: np.ndarray) -> None:
    """``out`` (4,) int64 = the pixel box ``(u0, v0, u1, v1)`` of the (V, 3) float64 ``vertices``
    posed by ``cam_from_model`` (4, 4) under ``K``: ``Renderer.boxes`` ' rule (the whole image
    when a vertex comes within 2 ``near`` of the camera plane; zeros when it misses the image),
    in one pass over the vertices (0.07 ms a pose where numpy took ~0.1)."""
    _pose_box(vertices, np.ascontiguousarray(cam_from_model, dtype=np.float64).reshape(4, 4),
              np.ascontiguousarray(K, dtype=np.float64), float(near), int(width), int(height), out)
