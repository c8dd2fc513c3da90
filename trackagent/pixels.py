"""Compiled (numba) per-pixel loops of the tracking loop, each the same numbers as its numpy
reference in ``trackagent.geometry`` (``tests/test_pixels.py``): one pass over a crop where numpy
makes a dozen. Imported only where used (numba costs ~0.5 s to import)."""

from __future__ import annotations

import numpy as np
from numba import njit

__all__ = ["masked_points"]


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
