"""Exact nearest neighbours in a point cloud sorted along x, as compiled loops (numba).

A query's search starts at its own x in the sorted cloud and runs outwards both ways; it stops
on a side where the x distance alone exceeds the best squared distance so far. For a surface
sampled densely and a query near it, only the points in a thin slab around the query are
visited. Used by the agent's kernel (P_{t-1} against P_t, 128 points: 4-5x fewer distances than
all pairs) and by the loop's pose-quality signals (the segment against the model's points).
Any float dtype; the comparisons are those of a brute-force scan, so the distances are exact
(ties between distinct points aside, which change no distance).

ADD and ADI of one estimate (``posed_errors``, for ``trackagent.score.metrics``) run in the
model frame, where the point set is fixed: each model point x_i, moved by the pose difference to
q_i, is at d_i = |q_i - x_i| from its own copy (that is its ADD term), so its nearest point lies
within 2 d_i of x_i; when 2 d_i is inside x_i's precomputed neighbourhood (``neighbour_table``),
those neighbours are the only candidates. Otherwise the sorted search runs, bounded by d_i.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from numba import njit

__all__ = ["sort_by_x", "nearest_sorted", "neighbour_table", "bucket",
           "posed_errors", "pose_error_terms", "Grid", "grid_index", "grid_nearest", "SurfaceGrid", "surface_grid",
           "surface_match", "surface_distances"]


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


class Grid(NamedTuple):
    """A point set bucketed in cubic cells (``grid_index``), for searches around any query."""

    points: np.ndarray
    """(M, 3) float64, grouped by cell (row-major cell order)."""
    starts: np.ndarray
    """(C + 1,) int64: cell c's points are rows starts[c]:starts[c + 1]."""
    origin: np.ndarray
    """(3,) float64: the corner of cell (0, 0, 0)."""
    dims: np.ndarray
    """(3,) int64 cells per axis."""
    cell: float
    """Cell edge, the unit of the points."""
    order: np.ndarray
    """(M,) int64: row r of ``points`` is row ``order[r]`` of the points given."""


def grid_index(points: np.ndarray, cell: float) -> Grid:
    """Bucket (M, 3) ``points`` in cubic cells of edge ``cell`` (built once per fixed point set,
    e.g. an object's model points; a cell about the points' spacing suits queries near them)."""
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    origin = pts.min(0) if len(pts) else np.zeros(3)
    ijk = np.floor((pts - origin) / cell).astype(np.int64)
    dims = ijk.max(0) + 1 if len(pts) else np.ones(3, dtype=np.int64)
    flat = (ijk[:, 0] * dims[1] + ijk[:, 1]) * dims[2] + ijk[:, 2]
    order = np.argsort(flat, kind="stable")
    starts = np.searchsorted(flat[order], np.arange(int(np.prod(dims)) + 1)).astype(np.int64)
    return Grid(np.ascontiguousarray(pts[order]), starts, origin.astype(np.float64), dims.astype(np.int64), float(cell),
                order.astype(np.int64))


@njit(cache=True)
def _scan_cell(points, starts, c, q0, q1, q2, best, arg):
    for r in range(starts[c], starts[c + 1]):
        d0, d1, d2 = points[r, 0] - q0, points[r, 1] - q1, points[r, 2] - q2
        d = d0 * d0 + d1 * d1 + d2 * d2
        if d < best:
            best, arg = d, r
    return best, arg


@njit(cache=True)
def grid_nearest(points, starts, origin, dims, cell, q0, q1, q2, bound=np.inf, rings=-1):
    """Row of a ``Grid`` 's points nearest to (q0, q1, q2) and its squared distance (row -1 when
    none is closer than the squared ``bound``). Visits the cells in rings of growing Chebyshev
    radius r about the query's cell (from the first ring that meets the grid) and stops once the
    best squared distance is at most (r * cell)^2: every cell not visited is farther than that.
    ``rings`` >= 0: no ring beyond that radius (the result is then exact where its squared distance
    is at most (rings * cell)^2; else it is a bound for another search)."""
    n0, n1, n2 = dims[0], dims[1], dims[2]
    c0 = int(np.floor((q0 - origin[0]) / cell))
    c1 = int(np.floor((q1 - origin[1]) / cell))
    c2 = int(np.floor((q2 - origin[2]) / cell))
    r = max(0, -c0, c0 - n0 + 1, -c1, c1 - n1 + 1, -c2, c2 - n2 + 1)  # rings before it miss the grid
    last = max(c0, n0 - 1 - c0, c1, n1 - 1 - c1, c2, n2 - 1 - c2)  # this ring covers the grid
    best, arg = bound, -1
    if rings >= 0:
        last = min(last, rings)
    while r <= last:
        if r > 0 and best <= ((r - 1) * cell) ** 2:  # not a ring earlier: r - 1 rings are done
            break
        for i in range(max(c0 - r, 0), min(c0 + r, n0 - 1) + 1):
            for j in range(max(c1 - r, 0), min(c1 + r, n1 - 1) + 1):
                base = (i * n1 + j) * n2
                if abs(i - c0) == r or abs(j - c1) == r:  # a face of the ring: the whole k range
                    for k in range(max(c2 - r, 0), min(c2 + r, n2 - 1) + 1):
                        best, arg = _scan_cell(points, starts, base + k, q0, q1, q2, best, arg)
                else:  # inside the i, j square: only the two k ends are on the ring
                    if 0 <= c2 - r < n2:
                        best, arg = _scan_cell(points, starts, base + c2 - r, q0, q1, q2, best, arg)
                    if r > 0 and 0 <= c2 + r < n2:
                        best, arg = _scan_cell(points, starts, base + c2 + r, q0, q1, q2, best, arg)
        r += 1
    return arg, best


@njit(cache=True)
def bucket(points, cell):
    """The (M, 3) ``points`` bucketed in cubic cells of edge ``cell`` from their own minimum corner
    (``grid_index`` as one compiled counting sort, for a point set that changes with every call):
    (the points grouped by cell, (C + 1,) starts, (3,) origin, (3,) dims, the cell edge used: it
    grows where the points would span more than 64 cells along an axis)."""
    n = points.shape[0]
    origin = np.zeros(3)
    top = np.zeros(3)
    for a in range(3):
        lo, hi = np.inf, -np.inf
        for i in range(n):
            lo, hi = min(lo, points[i, a]), max(hi, points[i, a])
        origin[a], top[a] = (lo, hi) if n else (0.0, 0.0)
    for a in range(3):
        cell = max(cell, (top[a] - origin[a]) / 64.0, 1e-12)
    dims = np.empty(3, dtype=np.int64)
    for a in range(3):
        dims[a] = int(np.floor((top[a] - origin[a]) / cell)) + 1
    flat = np.empty(n, dtype=np.int64)
    next_row = np.zeros(dims[0] * dims[1] * dims[2] + 1, dtype=np.int64)
    for i in range(n):
        c0 = int(np.floor((points[i, 0] - origin[0]) / cell))
        c1 = int(np.floor((points[i, 1] - origin[1]) / cell))
        c2 = int(np.floor((points[i, 2] - origin[2]) / cell))
        flat[i] = (c0 * dims[1] + c1) * dims[2] + c2
        next_row[flat[i] + 1] += 1
    for c in range(1, next_row.shape[0]):
        next_row[c] += next_row[c - 1]
    starts = next_row.copy()
    out = np.empty_like(points)
    for i in range(n):
        r = next_row[flat[i]]
        next_row[flat[i]] += 1
        for a in range(3):
            out[r, a] = points[i, a]
    return out, starts, origin, dims, cell


def neighbour_table(points: np.ndarray, k: int = 32) -> tuple[np.ndarray, np.ndarray]:
    """Each of the (M, 3) ``points`` ' ``k`` nearest others, nearest first: (M, k) int64 rows and
    their (M, k) float64 distances (every point closer than a row's last is in the row). Built
    once per point set (a k-d tree, ~10 ms for 2,620 points)."""
    from scipy.spatial import cKDTree  # local: scipy.spatial costs ~1 s to import

    k = min(int(k), len(points) - 1)
    dist, idx = cKDTree(points).query(points, k=k + 1)  # column 0: the point itself
    return np.ascontiguousarray(idx[:, 1:], dtype=np.int64), np.ascontiguousarray(dist[:, 1:], dtype=np.float64)


@njit(cache=True)
def posed_errors(points, est, gt, table, reach, scale):
    """ADD and the ADI terms of the (N, 3) model ``points`` under the (4, 4) poses ``est`` and
    ``gt`` (camera frame, as ``trackagent.score.metrics``): returns ADD (the mean of d_i =
    |gt x_i - est x_i|), the (N,) distance from each gt-posed point to its nearest est-posed one
    where the neighbour table settles it, (N,) bool where it does not (the caller searches
    those), the (N, 3) est- and gt-posed points, and (N,) the squared distance of the nearest
    point found for each (a bound for the caller's search).

    ``table``, ``reach``: the ``neighbour_table`` of ``points``; ``scale``: the smallest singular
    value of est's 3x3 part (1 for a rotation), so est keeps two points at least ``scale`` times
    their model distance apart. The nearest to gt x_i, at b_i <= d_i from it, lies within
    d_i + b_i of est x_i: the table settles point i when d_i + b_i <= scale * reach[i, -1]. Where
    2 d_i is within the row (b_i <= d_i), the row is read nearest first and stops where
    scale * reach - d_i reaches the best distance so far (no later neighbour is closer); else
    the whole row is read for b_i. At errors of a few millimetres (most of a track) that settles
    the points the own-copy bound 2 d_i left open."""
    n = points.shape[0]
    y = np.empty((n, 3))
    g = np.empty((n, 3))
    for i in range(n):
        for a in range(3):
            y[i, a] = est[a, 0] * points[i, 0] + est[a, 1] * points[i, 1] + est[a, 2] * points[i, 2] + est[a, 3]
            g[i, a] = gt[a, 0] * points[i, 0] + gt[a, 1] * points[i, 1] + gt[a, 2] * points[i, 2] + gt[a, 3]
    near = np.empty(n)
    bound2 = np.empty(n)
    open_ = np.zeros(n, dtype=np.bool_)
    add = 0.0
    last = table.shape[1] - 1
    for i in range(n):
        e0, e1, e2 = g[i, 0] - y[i, 0], g[i, 1] - y[i, 1], g[i, 2] - y[i, 2]
        own = np.sqrt(e0 * e0 + e1 * e1 + e2 * e2)
        add += own
        wide = 2.0 * own > scale * reach[i, last]  # then the whole row, for a closer bound than own
        best2, best = own * own, own
        if own > scale * reach[i, last]:  # no row can settle it: leave it open, bounded by its own copy
            near[i], bound2[i], open_[i] = best, best2, True
            continue
        for k in range(last + 1):
            if not wide and scale * reach[i, k] - own >= best:
                break
            j = table[i, k]
            e0, e1, e2 = g[i, 0] - y[j, 0], g[i, 1] - y[j, 1], g[i, 2] - y[j, 2]
            d = e0 * e0 + e1 * e1 + e2 * e2
            if d < best2:
                best2, best = d, np.sqrt(d)
        near[i] = best
        bound2[i] = best2
        if wide and own + best > scale * reach[i, last]:
            open_[i] = True
    return add / n, near, open_, y, g, bound2


@njit(cache=True)
def pose_error_terms(points, est, gt, table, reach):
    """ADD and the (N,) ADI terms of the model ``points`` under ``est`` and ``gt`` in one call:
    ``posed_errors`` (the scale from est's smallest singular value), then the points it leaves
    open from a ``bucket`` grid of the est-posed points (cells of twice the points' mean spacing,
    the two rings about the query; dropped for the rest of the call once it failed on half of at
    least 64 points: far from the surface), and where that cannot settle them by the x-sorted search
    along their longest axis, bounded by the nearest found (``nearest_sorted``); the first bound
    is the nearest point ``posed_errors`` found. Where est spins an object about its axis of symmetry (every point
    open, each near the surface), the x-sorted search alone visited whole planar faces across
    the sort axis: 5 ms for a can, where the grid takes ~2 ms. Every search is exact: the
    distances equal those of a brute-force scan to the rounding of the axis order of the sum."""
    scale = np.linalg.svd(np.ascontiguousarray(est[:3, :3]))[1][-1]
    add, near, open_, y, g, bound2 = posed_errors(points, est, gt, table, reach, scale)
    n_open = 0
    for i in range(open_.shape[0]):
        n_open += open_[i]
    if n_open == 0:
        return add, near
    a, widest = 0, -1.0
    for k in range(3):
        lo, hi = np.inf, -np.inf
        for i in range(y.shape[0]):
            lo, hi = min(lo, y[i, k]), max(hi, y[i, k])
        if hi - lo > widest:
            a, widest = k, hi - lo
    order = np.array([a, 1 if a == 0 else 0, 1 if a == 2 else 2])
    moved = np.empty_like(y)  # the coordinates in the sorted search's axis order
    for i in range(y.shape[0]):
        for k in range(3):
            moved[i, k] = y[i, order[k]]
    mean_gap = 0.0
    for i in range(reach.shape[0]):
        mean_gap += reach[i, 0]
    gpts, starts, origin, dims, cell = bucket(moved, 2.0 * scale * mean_gap / max(reach.shape[0], 1))
    cloud = np.empty((0, 3))
    tried = missed = 0
    for i in range(open_.shape[0]):
        if not open_[i]:
            continue
        q0, q1, q2 = g[i, order[0]], g[i, order[1]], g[i, order[2]]
        best, settled = bound2[i], False
        if tried < 64 or 2 * missed < tried:  # the grid, while it settles most of the points it is given
            best = grid_nearest(gpts, starts, origin, dims, cell, q0, q1, q2, best, 2)[1]
            settled = best <= (2 * cell) ** 2  # else a point beyond the rings searched may be nearer
            tried += 1
            missed += not settled
        if not settled:
            if cloud.shape[0] == 0:
                cloud = moved[np.argsort(moved[:, 0], kind="mergesort")]
            best = min(best, nearest_sorted(cloud, q0, q1, q2, best)[1])
        near[i] = np.sqrt(best)
    return add, near


class SurfaceGrid(NamedTuple):
    """A fixed point set with, for each cell of a grid about its surface, the only points that
    can be the nearest to a query in that cell (``surface_grid``); the ring search of ``grid``
    serves the queries elsewhere."""

    origin: np.ndarray
    """(3,) float64: the corner of cell (0, 0, 0)."""
    dims: np.ndarray
    """(3,) int64 cells per axis."""
    cell: float
    """Cell edge, the unit of the points."""
    starts: np.ndarray
    """(C + 1,) int64: cell c's candidates are ``rows[starts[c]:starts[c + 1]]`` (none: a cell
    away from the surface, searched by ``grid``)."""
    rows: np.ndarray
    """int32 rows of ``grid.points``."""
    cands: np.ndarray
    """(len(rows), 3) float64: ``grid.points[rows]``, each cell's candidates side by side (read
    in one sweep: 2-3x faster than through ``rows``). The price is memory: 7.7 MB for the
    quality signals' grid of a YCB-V model (``rows``: 1.3 MB), ~9 MB for the ICP's."""
    grid: Grid
    """The points bucketed in 16 cells along their longest side (``grid_index``): the queries
    away from the surface (rows of ``rows`` index its points)."""


def surface_grid(points: np.ndarray, spacing: float = 2.0, band: float = 3.0) -> SurfaceGrid:
    """``SurfaceGrid`` of (M, 3) ``points`` with cells of ``spacing`` times the points' median
    nearest-neighbour distance, candidates kept for the cells whose centre is within ``band``
    cells of a point. A query in a cell of centre c and half-diagonal h is at most d(c) + h from
    the point nearest to c, so its own nearest point lies within d(c) + 2h of c: those points
    are the cell's candidates (a k-d tree finds them once; 0.1-0.3 s for 2,048 model points).
    Near the surface a query then costs one cell lookup and some 20-60 distances."""
    from scipy.spatial import cKDTree  # local: scipy.spatial costs ~1 s to import

    pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    tree = cKDTree(pts)
    nn = tree.query(pts, k=2)[0][:, 1] if len(pts) > 1 else np.ones(1)
    cell = float(max(spacing * np.median(nn), 1e-9))
    grid = grid_index(pts, max(float(np.ptp(pts, 0).max()) / 16, cell))
    margin = band * cell
    origin = pts.min(0) - margin
    dims = np.ceil((pts.max(0) + margin - origin) / cell).astype(np.int64) + 1
    axes = [origin[a] + (np.arange(dims[a]) + 0.5) * cell for a in range(3)]
    centres = np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, 3)
    near = cKDTree(grid.points).query(centres)[0]
    kept = np.flatnonzero(near <= margin)
    reach = near[kept] + np.sqrt(3.0) * cell * (1 + 1e-9) + 1e-12  # d(c) + 2h, with room for rounding
    lists = cKDTree(grid.points).query_ball_point(centres[kept], reach)
    counts = np.zeros(len(centres), dtype=np.int64)
    counts[kept] = [len(x) for x in lists]
    starts = np.concatenate([[0], np.cumsum(counts)]).astype(np.int64)
    rows = np.fromiter((r for x in lists for r in x), dtype=np.int32, count=int(starts[-1]))
    return SurfaceGrid(origin.astype(np.float64), dims, cell, starts, rows, np.ascontiguousarray(grid.points[rows]), grid)


@njit(cache=True)
def surface_match(queries, bound, origin, dims, cell, starts, rows, cands, points, gstarts, gorigin, gdims, gcell,
                  out_rows, out_d2):
    """For each of the (N, 3) ``queries``: the row of a ``SurfaceGrid`` 's points (``grid.points``)
    nearest to it into ``out_rows`` (-1 when none is closer than the squared ``bound``) and its
    squared distance into ``out_d2``: the candidates of the query's cell, or the ring search of
    the bucket grid away from the surface. One loop over the queries (a call per query costs
    more than the search itself)."""
    n0, n1, n2 = dims[0], dims[1], dims[2]
    for i in range(queries.shape[0]):
        q0, q1, q2 = queries[i, 0], queries[i, 1], queries[i, 2]
        c0 = int(np.floor((q0 - origin[0]) / cell))
        c1 = int(np.floor((q1 - origin[1]) / cell))
        c2 = int(np.floor((q2 - origin[2]) / cell))
        c = (c0 * n1 + c1) * n2 + c2
        if 0 <= c0 < n0 and 0 <= c1 < n1 and 0 <= c2 < n2 and starts[c + 1] > starts[c]:
            best, arg = bound, -1
            for k in range(starts[c], starts[c + 1]):
                d0, d1, d2 = cands[k, 0] - q0, cands[k, 1] - q1, cands[k, 2] - q2
                d = d0 * d0 + d1 * d1 + d2 * d2
                if d < best:
                    best, arg = d, k
            out_rows[i] = rows[arg] if arg >= 0 else -1
            out_d2[i] = best
        else:
            out_rows[i], out_d2[i] = grid_nearest(points, gstarts, gorigin, gdims, gcell, q0, q1, q2, bound)


def surface_distances(queries: np.ndarray, sg: SurfaceGrid) -> np.ndarray:
    """(N,) distance from each of the (N, 3) ``queries`` to the nearest of a ``SurfaceGrid`` 's points."""
    q = np.ascontiguousarray(queries, dtype=np.float64).reshape(-1, 3)
    rows, d2 = np.empty(len(q), dtype=np.int64), np.empty(len(q))
    g = sg.grid
    surface_match(q, np.inf, sg.origin, sg.dims, sg.cell, sg.starts, sg.rows, sg.cands, g.points, g.starts, g.origin,
                  g.dims, g.cell, rows, d2)
    return np.sqrt(d2)
