"""Exact nearest neighbours in a point cloud sorted along x, as compiled loops (numba).

A query's search starts at its own x in the sorted cloud and runs outwards both ways; it stops
on a side where the x distance alone exceeds the best squared distance so far. For a surface
sampled densely and a query near it, only the points in a thin slab around the query are
visited. Used by the agent's kernel (P_{t-1} against P_t, 128 points: 4-5x fewer distances than
all pairs) and by ADI (``trackagent.score.metrics``: 2,620 points against 2,620, each search
bounded by the same model point under the other pose). Any float dtype; the comparisons are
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
def nearest_sorted(cloud, p0, p1, p2, bound=np.inf):
    """Row of the x-sorted (M, >=3) ``cloud`` nearest to the point (p0, p1, p2), and its squared
    distance; ``bound``: a squared distance known to be reached (a candidate found elsewhere),
    so the search visits only closer points (row -1 when none is closer)."""
    M = cloud.shape[0]
    lo, hi = 0, M  # binary search: the first x >= p0
    while lo < hi:
        mid = (lo + hi) // 2
        if cloud[mid, 0] < p0:
            lo = mid + 1
        else:
            hi = mid
    lo = hi - 1
    best, arg = bound, -1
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
def nearest_distances(queries, cloud, partners):
    """(N,) distance from each of the (N, 3) ``queries`` to its nearest point of the x-sorted
    (M, 3) ``cloud``; ``partners`` (N, 3): a point of the cloud for each query (e.g. the same
    model point under the other pose), whose distance bounds the search."""
    out = np.empty(queries.shape[0], dtype=queries.dtype)
    for i in range(queries.shape[0]):
        q0, q1, q2 = queries[i, 0], queries[i, 1], queries[i, 2]
        d0, d1, d2 = partners[i, 0] - q0, partners[i, 1] - q1, partners[i, 2] - q2
        out[i] = np.sqrt(nearest_sorted(cloud, q0, q1, q2, d0 * d0 + d1 * d1 + d2 * d2)[1])
    return out
