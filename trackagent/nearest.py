"""Exact nearest neighbours in a point cloud sorted along x, as compiled loops (numba).

A query's search starts at its own x in the sorted cloud and runs outwards both ways; it stops
on a side where the x distance alone exceeds the best squared distance so far. For a surface
sampled densely and a query near it, only the points in a thin slab around the query are
visited. Used by the agent's kernel (P_{t-1} against P_t, 128 points: 4-5x fewer distances than
all pairs) and by ADI (``trackagent.score.metrics``: 2,620 points against 2,620, ~0.5 ms where a
k-d tree took 5-7 ms with its build, 2-core dev machine). Any float dtype; the comparisons are
those of a brute-force scan, so the distances are exact (ties between distinct points aside,
which change no distance).
"""

from __future__ import annotations

import numpy as np
from numba import njit

__all__ = ["sort_by_x", "nearest_sorted", "nearest_distances"]


def sort_by_x(cloud: np.ndarray) -> np.ndarray:
    """(..., M, C) points (x first) -> a contiguous copy with each cloud's rows sorted by x."""
    order = np.argsort(cloud[..., 0], axis=-1, kind="stable")
    return np.ascontiguousarray(np.take_along_axis(cloud, order[..., None], -2))


@njit(cache=True)
def nearest_sorted(cloud, p0, p1, p2):
    """Row of the x-sorted (M, >=3) ``cloud`` nearest to the point (p0, p1, p2), and its squared
    distance."""
    M = cloud.shape[0]
    lo, hi = 0, M  # binary search: the first x >= p0
    while lo < hi:
        mid = (lo + hi) // 2
        if cloud[mid, 0] < p0:
            lo = mid + 1
        else:
            hi = mid
    lo = hi - 1
    best, arg = np.inf, 0
    while lo >= 0 or hi < M:
        if hi < M:
            dx = cloud[hi, 0] - p0
            if dx * dx > best:
                hi = M
            else:
                d1, d2 = cloud[hi, 1] - p1, cloud[hi, 2] - p2
                d = dx * dx + d1 * d1 + d2 * d2
                if d < best:
                    best, arg = d, hi
                hi += 1
        if lo >= 0:
            dx = cloud[lo, 0] - p0
            if dx * dx > best:
                lo = -1
            else:
                d1, d2 = cloud[lo, 1] - p1, cloud[lo, 2] - p2
                d = dx * dx + d1 * d1 + d2 * d2
                if d < best:
                    best, arg = d, lo
                lo -= 1
    return arg, best


@njit(cache=True)
def nearest_distances(queries, cloud):
    """(N,) distance from each of the (N, 3) ``queries`` to its nearest point of the x-sorted
    (M, 3) ``cloud``."""
    out = np.empty(queries.shape[0], dtype=queries.dtype)
    for i in range(queries.shape[0]):
        out[i] = np.sqrt(nearest_sorted(cloud, queries[i, 0], queries[i, 1], queries[i, 2])[1])
    return out
