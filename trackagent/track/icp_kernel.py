"""Point-to-plane ICP against a fixed model, as one compiled loop (numba): the ``icp`` tracker.

The algorithm is Open3D's ``registration_icp`` with ``TransformationEstimationPointToPlane``
(Zhou, Park, Koltun, "Open3D: A Modern Library for 3D Data Processing", 2018; the loop of
``open3d/pipelines/registration/Registration.cpp`` and the solve of
``TransformationEstimation.cpp`` / ``utility/Eigen.cpp``, release 0.18), step for step:

1. every source point's nearest target point within the correspondence distance; fitness =
   matched / all, inlier RMSE = sqrt(mean squared distance of the matched);
2. the linearised point-to-plane system over the matches, in source order: residual
   r = (s - t) . n_t, Jacobian (s x n_t, n_t); JtJ x = -Jt r solved (no update when
   |det JtJ| < 1e-6, as Open3D's check);
3. the update R = Rz(x2) Ry(x1) Rx(x0), t = x[3:], applied to the source points and composed
   on the left of the transformation; then 1. again, and stop when both fitness and RMSE moved
   by less than 1e-6 (Open3D's default relative criteria) or after ``max_iteration`` updates.

What differs is the search: the model is fixed, so its points are indexed once
(``trackagent.nearest.surface_grid``: per-cell candidate lists about the surface, a ring search
elsewhere) instead of a k-d tree built in every call, and the solve is a 6x6 Cholesky in
place of Eigen's LDLT (``rigid.cholesky_solve6``). Both searches are exact, so the two ICPs differ by rounding only
(``tests/test_track_icp_kernel.py`` compares them); on near-symmetric objects rounding can
still grow into a different track.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from trackagent.nearest import surface_match
from trackagent.rigid import cholesky_solve6, fill_rotation_zyx

__all__ = ["icp_point_to_plane", "icp_stages", "update_matrix"]


@njit(cache=True)
def update_matrix(x):
    """(4, 4) rigid transform of the 6-vector (rx, ry, rz, tx, ty, tz): R = Rz(rz) Ry(ry) Rx(rx)
    (Open3D's ``TransformVector6dToMatrix4d``)."""
    out = np.eye(4)
    fill_rotation_zyx(x[0], x[1], x[2], out)
    out[0, 3], out[1, 3], out[2, 3] = x[3], x[4], x[5]
    return out


@njit(cache=True)
def _match(pts, corr, d2, radius2, origin, dims, cell, starts, rows, cands, tpts, gstarts, gorigin, gdims, gcell):
    """Nearest target row of each point within the radius (-1: none) into ``corr``; returns the
    number matched and the sum of their squared distances."""
    surface_match(pts, radius2, origin, dims, cell, starts, rows, cands, tpts, gstarts, gorigin, gdims, gcell, corr, d2)
    n, err = 0, 0.0
    for i in range(pts.shape[0]):
        if corr[i] >= 0:
            n += 1
            err += d2[i]
    return n, err


@njit(cache=True)
def _update(pts, corr, tpts, tnrm):
    """The point-to-plane update (4, 4) of the matched points (identity when the system is
    singular: |det| < 1e-6, as Open3D, or not positive definite; the determinant is the
    Cholesky pivots' product, Open3D's is LAPACK's LU)."""
    A = np.zeros((6, 6))
    b = np.zeros(6)
    J = np.empty(6)
    any_match = False
    for i in range(pts.shape[0]):
        j = corr[i]
        if j < 0:
            continue
        any_match = True
        s0, s1, s2 = pts[i, 0], pts[i, 1], pts[i, 2]
        n0, n1, n2 = tnrm[j, 0], tnrm[j, 1], tnrm[j, 2]
        r = (s0 - tpts[j, 0]) * n0 + (s1 - tpts[j, 1]) * n1 + (s2 - tpts[j, 2]) * n2
        J[0], J[1], J[2] = s1 * n2 - s2 * n1, s2 * n0 - s0 * n2, s0 * n1 - s1 * n0
        J[3], J[4], J[5] = n0, n1, n2
        for a in range(6):
            b[a] -= J[a] * r
            for c in range(a + 1):
                A[a, c] += J[a] * J[c]
    if not any_match:
        return np.eye(4)
    x = np.zeros(6)
    det = cholesky_solve6(A, b, x, 0.0)  # det 0: not positive definite
    return update_matrix(x) if abs(det) >= 1e-6 else np.eye(4)


@njit(cache=True)
def _cell_order(src, T, origin, dims, cell):
    """The rows of ``src`` in the order of the index cells that ``T`` moves them into: a cell's
    candidates are then read for neighbouring queries in turn (the index is larger than the
    caches). No result depends on it."""
    n = src.shape[0]
    key = np.empty(n, dtype=np.int64)
    for i in range(n):
        k = 0
        for a in range(3):
            p = T[a, 0] * src[i, 0] + T[a, 1] * src[i, 1] + T[a, 2] * src[i, 2] + T[a, 3]
            k = k * (dims[a] + 2) + min(max(int(np.floor((p - origin[a]) / cell)), -1), dims[a]) + 1
        key[i] = k
    return np.argsort(key, kind="mergesort")


@njit(cache=True)
def _stage(src, init, radius, max_iteration, tnrm, origin, dims, cell, starts, rows, cands, tpts, gstarts, gorigin,
           gdims, gcell, relative_fitness, relative_rmse):
    """One ``registration_icp`` call: see ``icp_point_to_plane`` (``src`` in any order)."""
    n = src.shape[0]
    T = init.copy()
    pts = np.empty((n, 3))
    for i in range(n):
        for a in range(3):
            pts[i, a] = T[a, 0] * src[i, 0] + T[a, 1] * src[i, 1] + T[a, 2] * src[i, 2] + T[a, 3]
    corr = np.empty(n, dtype=np.int64)
    d2 = np.empty(n)
    r2 = radius * radius
    m, err = _match(pts, corr, d2, r2, origin, dims, cell, starts, rows, cands, tpts, gstarts, gorigin, gdims, gcell)
    fitness = m / n if n else 0.0
    rmse = np.sqrt(err / m) if m else 0.0
    done = 0
    for _ in range(max_iteration):
        U = _update(pts, corr, tpts, tnrm)
        T = U @ T
        for i in range(n):
            p0, p1, p2 = pts[i, 0], pts[i, 1], pts[i, 2]
            for a in range(3):
                pts[i, a] = U[a, 0] * p0 + U[a, 1] * p1 + U[a, 2] * p2 + U[a, 3]
        done += 1
        last_fitness, last_rmse = fitness, rmse
        m, err = _match(pts, corr, d2, r2, origin, dims, cell, starts, rows, cands, tpts, gstarts, gorigin, gdims, gcell)
        fitness = m / n if n else 0.0
        rmse = np.sqrt(err / m) if m else 0.0
        if abs(last_fitness - fitness) < relative_fitness and abs(last_rmse - rmse) < relative_rmse:
            break
    return T, fitness, rmse, corr, done


@njit(cache=True)
def _unsorted(corr, order):
    out = np.empty(corr.shape[0], dtype=np.int64)
    for i in range(corr.shape[0]):
        out[order[i]] = corr[i]
    return out


@njit(cache=True)
def icp_point_to_plane(src, init, radius, max_iteration, tnrm, origin, dims, cell, starts, rows, cands, tpts,
                       gstarts, gorigin, gdims, gcell, relative_fitness=1e-6, relative_rmse=1e-6):
    """Point-to-plane ICP of the (N, 3) float64 ``src`` onto a model's ``SurfaceGrid``
    (``origin`` ... ``cands``, its bucket grid ``tpts`` ... ``gcell``; ``tnrm``: the normals of
    ``tpts`` ' rows) from the (4, 4) ``init`` (model from source), correspondences within
    ``radius``. Returns the transformation, fitness, inlier RMSE and the (N,) matched target row
    of each source point (-1: none) at that transformation, and the number of updates made."""
    order = _cell_order(src, init, origin, dims, cell)
    T, fitness, rmse, corr, done = _stage(src[order], init, radius, max_iteration, tnrm, origin, dims, cell, starts,
                                          rows, cands, tpts, gstarts, gorigin, gdims, gcell, relative_fitness,
                                          relative_rmse)
    return T, fitness, rmse, _unsorted(corr, order), done


@njit(cache=True)
def icp_stages(src, init, radii, max_iteration, min_fitness, tnrm, origin, dims, cell, starts, rows, cands, tpts,
               gstarts, gorigin, gdims, gcell, relative_fitness=1e-6, relative_rmse=1e-6):
    """Coarse-to-fine ICP: ``icp_point_to_plane`` once per radius of ``radii``, each from the
    previous result, in one call. A stage whose fitness is below ``min_fitness`` or whose
    transformation is not finite is rejected and ends the run. Returns the transformation,
    fitness, RMSE and matched rows of the last stage kept (``init``, 0, NaN and all -1 when
    none is) and the number of stages kept."""
    order = _cell_order(src, init, origin, dims, cell)
    ordered = src[order]
    T = init.copy()
    fitness, rmse = 0.0, np.nan
    corr = np.full(src.shape[0], -1, dtype=np.int64)
    kept = 0
    for radius in radii:
        S, f, e, c, _ = _stage(ordered, T, radius, max_iteration, tnrm, origin, dims, cell, starts, rows, cands, tpts,
                               gstarts, gorigin, gdims, gcell, relative_fitness, relative_rmse)
        if f < min_fitness or not np.isfinite(S).all():
            break
        T, fitness, rmse, corr = S, f, e, c
        kept += 1
    return T, fitness, rmse, _unsorted(corr, order), kept
