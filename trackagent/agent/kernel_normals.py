"""Normals of a point cloud from its k nearest neighbours, as compiled loops (numba): the
agent kernel's normals of P_{t-1} (``geo.knn_normals``), found by an x-sorted search and a
closed-form 3x3 eigenvector. Compiled with its callees; ``scripts/setup.sh``'s ``kfiles`` lists
this file (numba's cache does not notice a change in a callee's module).
"""

from __future__ import annotations

import numpy as np
from numba import njit

from trackagent.agent.kernel_geometry import centroid

__all__ = ["knn_normals", "smallest_eigenvector"]

_F32 = np.float32


@njit(cache=True)
def _nearest_k(P, order, pos, i, best, idx):
    """The k = len(idx) nearest rows of the (M, 3) cloud P to its row i (itself included), in
    the order of a brute-force scan (squared distance, then row) into ``idx`` / ``best``:
    searched in the x order ``order`` (``pos`` its inverse) outwards from row i, each side
    until the x gap alone exceeds the k-th distance (a float32 sum of squares is never below
    its first term)."""
    M, k = P.shape[0], idx.shape[0]
    best[:] = np.inf
    idx[:] = M
    lo, hi = pos[i] - 1, pos[i]
    while lo >= 0 or hi < M:
        for side in range(2):
            s = hi if side == 0 else lo
            if s < 0 or s >= M:
                continue
            j = order[s]
            d0, d1, d2 = P[j, 0] - P[i, 0], P[j, 1] - P[i, 1], P[j, 2] - P[i, 2]
            if d0 * d0 > best[k - 1]:  # every later row on this side is farther
                if side == 0:
                    hi = M
                else:
                    lo = -1
                continue
            v = d0 * d0 + d1 * d1 + d2 * d2
            if v < best[k - 1] or (v == best[k - 1] and j < idx[k - 1]):
                m = k - 1
                while m > 0 and (best[m - 1] > v or (best[m - 1] == v and idx[m - 1] > j)):
                    best[m], idx[m] = best[m - 1], idx[m - 1]
                    m -= 1
                best[m], idx[m] = v, j
            if side == 0:
                hi += 1
            else:
                lo -= 1


@njit(cache=True)
def smallest_eigenvector(A):
    """Unit eigenvector of the smallest eigenvalue of a symmetric 3x3 matrix, in closed form
    (float64; 10x cheaper than a LAPACK call per point): the eigenvalue by the trigonometric
    method (O. K. Smith, "Eigenvalues of a symmetric 3 x 3 matrix", Comm. ACM 4(4), 1961), the
    vector as the largest cross product of two rows of A - lambda I (when that eigenvalue is
    double, a unit vector orthogonal to the largest row; when triple, the x axis). Its sign
    is arbitrary."""
    a00, a01, a02 = np.float64(A[0, 0]), np.float64(A[0, 1]), np.float64(A[0, 2])
    a11, a12, a22 = np.float64(A[1, 1]), np.float64(A[1, 2]), np.float64(A[2, 2])
    out = np.zeros(3)
    q = (a00 + a11 + a22) / 3.0
    b00, b11, b22 = a00 - q, a11 - q, a22 - q
    p2 = (b00 * b00 + b11 * b11 + b22 * b22 + 2.0 * (a01 * a01 + a02 * a02 + a12 * a12)) / 6.0
    if p2 <= 0.0:  # a multiple of the identity: every vector is an eigenvector
        out[0] = 1.0
        return out
    p = np.sqrt(p2)
    det = (b00 * (b11 * b22 - a12 * a12) - a01 * (a01 * b22 - a12 * a02) + a02 * (a01 * a12 - b11 * a02))
    r = min(max(det / (2.0 * p2 * p), -1.0), 1.0)
    lam = q + 2.0 * p * np.cos(np.arccos(r) / 3.0 + 2.0 * np.pi / 3.0)
    x00, x11, x22 = a00 - lam, a11 - lam, a22 - lam  # A - lambda I: rows (x00, a01, a02), (a01, x11, a12), (a02, a12, x22)
    c = np.empty((3, 3))  # the cross products of the row pairs (0, 1), (0, 2), (1, 2)
    c[0, 0], c[0, 1], c[0, 2] = a01 * a12 - a02 * x11, a02 * a01 - x00 * a12, x00 * x11 - a01 * a01
    c[1, 0], c[1, 1], c[1, 2] = a01 * x22 - a02 * a12, a02 * a02 - x00 * x22, x00 * a12 - a01 * a02
    c[2, 0], c[2, 1], c[2, 2] = x11 * x22 - a12 * a12, a12 * a02 - a01 * x22, a01 * a12 - x11 * a02
    best, k = -1.0, 0
    for i in range(3):
        n2 = c[i, 0] * c[i, 0] + c[i, 1] * c[i, 1] + c[i, 2] * c[i, 2]
        if n2 > best:
            best, k = n2, i
    m = np.array([x00 * x00 + a01 * a01 + a02 * a02, a01 * a01 + x11 * x11 + a12 * a12,
                  a02 * a02 + a12 * a12 + x22 * x22])
    big = np.argmax(m)
    if best > 1e-20 * m[big] * m[big]:
        s = 1.0 / np.sqrt(best)
        out[0], out[1], out[2] = c[k, 0] * s, c[k, 1] * s, c[k, 2] * s
        return out
    # a double smallest eigenvalue (A - lambda I has rank 1): a unit vector orthogonal to its largest row
    u = np.array([[x00, a01, a02], [a01, x11, a12], [a02, a12, x22]])[big]
    j = np.argmin(np.abs(u))
    out[(j + 1) % 3], out[(j + 2) % 3] = u[(j + 2) % 3], -u[(j + 1) % 3]  # u x e_j
    return out / np.sqrt(out[0] ** 2 + out[1] ** 2 + out[2] ** 2)


@njit(cache=True)
def knn_normals(pts, k):
    """``geo.knn_normals`` of a (B, M, 3) float32 cloud: per point the smallest-eigenvalue eigenvector of
    its k nearest neighbours' covariance (itself included), oriented away from the centroid.

    The neighbours come from ``_nearest_k`` (the x-sorted search): the brute-force scan's
    neighbours in its order, so the same covariance bit for bit, with 2-3x fewer distances for
    128 points (``tests/test_agent_kernel.py``); the eigenvector from ``smallest_eigenvector``
    (LAPACK's float32 ``eigh`` took 85 % of this function's time)."""
    B, M = pts.shape[0], pts.shape[1]
    k = min(k, M)
    out = np.empty((B, M, 3), dtype=np.float32)
    idx = np.empty(k, dtype=np.int64)
    best = np.empty(k, dtype=np.float32)
    for b in range(B):
        P = pts[b]
        c = centroid(P)
        order = np.argsort(P[:, 0], kind="mergesort")
        pos = np.empty(M, dtype=np.int64)
        for s in range(M):
            pos[order[s]] = s
        for i in range(M):
            _nearest_k(P, order, pos, i, best, idx)
            mean = np.zeros(3, dtype=np.float32)
            for m in range(k):
                for a in range(3):
                    mean[a] += P[idx[m], a]
            mean /= _F32(k)
            cov = np.zeros((3, 3), dtype=np.float32)
            for m in range(k):
                for a in range(3):
                    for e in range(3):
                        cov[a, e] += (P[idx[m], a] - mean[a]) * (P[idx[m], e] - mean[e])
            for a in range(3):
                cov[a, a] += _F32(1e-9)
            n = smallest_eigenvector(cov)
            if n[0] * (P[i, 0] - c[0]) + n[1] * (P[i, 1] - c[1]) + n[2] * (P[i, 2] - c[2]) < 0:
                n = -n
            for a in range(3):
                out[b, i, a] = _F32(n[a])
    return out
