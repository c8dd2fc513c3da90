"""The geometry of the agent's compiled kernel (numba): small rigid transforms, each point's
correspondence and point-to-plane terms, and the robust Gauss-Newton solve (``geo.icp_step``).

The same formulas as the torch code of ``trackagent.agent.geo`` / ``actions``, in float32 (the
6x6 solve in float64, ``trackagent.rigid``), read by the frame kernels of ``agent.kernel``.
numba compiles these into those kernels, and its cache does not notice a change here:
``scripts/setup.sh`` rebuilds every cache when any compiled file changed (its ``kfiles``).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from trackagent.agent.geo import GRID_EXTENT
from trackagent.agent.spec import DAMPING, GEO_FEATURES, PLANE_SCALE, ROBUST_FACTOR, ROBUST_FLOOR
from trackagent.nearest import nearest_sorted
from trackagent.rigid import cholesky_solve6, fill_rotation_zyx

__all__ = ["centroid", "icp_step", "identity", "matmul", "motion", "plane_terms", "robust_weights", "target_row",
           "transform_points"]

_F32 = np.float32


# -- rotations and transforms -------------------------------------------------------------------

@njit(cache=True)
def _euler_to_matrix(ax, ay, az):
    """Extrinsic x-y-z Euler angles -> R = Rz Ry Rx (``actions.euler_to_matrix``)."""
    R = np.empty((3, 3), dtype=np.float32)
    fill_rotation_zyx(ax, ay, az, R)
    return R


@njit(cache=True)
def _matrix_to_euler(R, out):
    """(3, 3) -> out[0:3] extrinsic x-y-z Euler angles (``actions.matrix_to_euler``)."""
    out[1] = math.asin(min(max(-R[2, 0], -1.0), 1.0))
    out[0] = math.atan2(R[2, 1], R[2, 2])
    out[2] = math.atan2(R[1, 0], R[0, 0])


@njit(cache=True)
def centroid(P):
    c = np.zeros(3, dtype=np.float32)
    for i in range(P.shape[0]):
        for a in range(3):
            c[a] += P[i, a]
    return c / _F32(P.shape[0])


@njit(cache=True)
def motion(rot, trans, centroid):
    """(4, 4) step: rotate by Euler ``rot`` about ``centroid``, then translate (``motion_transform``)."""
    R = _euler_to_matrix(rot[0], rot[1], rot[2])
    S = identity(4)
    for a in range(3):
        for k in range(3):
            S[a, k] = R[a, k]
        S[a, 3] = centroid[a] - (R[a, 0] * centroid[0] + R[a, 1] * centroid[1] + R[a, 2] * centroid[2]) + trans[a]
    return S


@njit(cache=True)
def identity(n):
    """(n, n) float32 identity (loops: numpy's constructors cost seconds of compile time each)."""
    E = np.zeros((n, n), dtype=np.float32)
    for a in range(n):
        E[a, a] = 1.0
    return E


@njit(cache=True)
def matmul(X, Y):
    """Small square matrix product (no BLAS call)."""
    n = X.shape[0]
    Z = np.zeros((n, n), dtype=np.float32)
    for i in range(n):
        for k in range(n):
            for j in range(n):
                Z[i, j] += X[i, k] * Y[k, j]
    return Z


@njit(cache=True)
def _mv(X, v):
    """(3, 3) @ (3,)."""
    out = np.empty(3, dtype=np.float32)
    for a in range(3):
        out[a] = X[a, 0] * v[0] + X[a, 1] * v[1] + X[a, 2] * v[2]
    return out


@njit(cache=True)
def transform_points(A, P):
    """(4, 4) transform applied to (N, 3) points."""
    out = np.empty_like(P)
    for i in range(P.shape[0]):
        for a in range(3):
            out[i, a] = A[a, 0] * P[i, 0] + A[a, 1] * P[i, 1] + A[a, 2] * P[i, 2] + A[a, 3]
    return out


# -- correspondences and point-to-plane terms ----------------------------------------------------

@njit(cache=True)
def _correspond(P, kind, cloud, grid, base, R, q, n):
    """Nearest target point q and normal n of every point of P: ``kind`` 0 = the (M, 6) cloud,
    its rows sorted by x (``kernel._by_x``; exact, as ``geo.nearest``: ``trackagent.nearest``), 1 =
    the flat float32 surface grid from row ``base`` (``GridTarget.lookup``)."""
    N = P.shape[0]
    if kind == 1:
        scale = _F32(R / (2 * GRID_EXTENT))
        for i in range(N):
            idx = base
            mul = R * R
            for a in range(3):
                c = int((P[i, a] + _F32(GRID_EXTENT)) * scale)
                c = min(max(c, 0), R - 1)
                idx += c * mul
                mul //= R
            for a in range(3):
                q[i, a] = grid[idx, a]
                n[i, a] = grid[idx, 3 + a]
        return
    for i in range(N):
        arg = nearest_sorted(cloud, P[i, 0], P[i, 1], P[i, 2])[0]
        for a in range(3):
            q[i, a] = cloud[arg, a]
            n[i, a] = cloud[arg, 3 + a]


@njit(cache=True)
def plane_terms(P, kind, cloud, grid, base, R, J, r, dist, feats):
    """``geo.plane_terms`` of P (N, 3): J (N, 6), r (N,), dist (N,), and the 19 encoder features
    (when ``feats`` has rows)."""
    N = P.shape[0]
    q = np.empty((N, 3), dtype=np.float32)
    n = np.empty((N, 3), dtype=np.float32)
    _correspond(P, kind, cloud, grid, base, R, q, n)
    c = centroid(P)
    scale = _F32(PLANE_SCALE)
    for i in range(N):
        p0, p1, p2 = P[i, 0] - c[0], P[i, 1] - c[1], P[i, 2] - c[2]
        n0, n1, n2 = n[i, 0], n[i, 1], n[i, 2]
        d0, d1, d2 = q[i, 0] - P[i, 0], q[i, 1] - P[i, 1], q[i, 2] - P[i, 2]
        ri = d0 * n0 + d1 * n1 + d2 * n2
        x0, x1, x2 = p1 * n2 - p2 * n1, p2 * n0 - p0 * n2, p0 * n1 - p1 * n0
        J[i, 0], J[i, 1], J[i, 2], J[i, 3], J[i, 4], J[i, 5] = x0, x1, x2, n0, n1, n2
        r[i] = ri
        dist[i] = math.sqrt(d0 * d0 + d1 * d1 + d2 * d2)
        if feats.shape[0]:
            rs = ri * scale
            f = feats[i]
            f[0], f[1], f[2], f[3], f[4], f[5] = p0, p1, p2, n0, n1, n2
            f[6], f[7], f[8], f[9] = d0 * scale, d1 * scale, d2 * scale, rs
            f[10], f[11], f[12] = x0, x1, x2
            f[13], f[14], f[15] = rs * x0, rs * x1, rs * x2
            f[16], f[17], f[18] = rs * n0, rs * n1, rs * n2


@njit(cache=True)
def target_row(cloud, b):
    """Object b's target cloud (row 0 of a placeholder when the target is the grid)."""
    return cloud[min(b, cloud.shape[0] - 1)]


# -- the robust Gauss-Newton solve ----------------------------------------------------------------

@njit(cache=True)
def _lower_median(x):
    """torch.median's value: the lower of the two middle values for an even count (quickselect
    on a copy)."""
    a = x.copy()
    k = (a.shape[0] - 1) // 2
    lo, hi = 0, a.shape[0] - 1
    while lo < hi:
        pivot = a[(lo + hi) // 2]
        i, j = lo, hi
        while i <= j:
            while a[i] < pivot:
                i += 1
            while a[j] > pivot:
                j -= 1
            if i <= j:
                a[i], a[j] = a[j], a[i]
                i += 1
                j -= 1
        if k <= j:
            hi = j
        elif k >= i:
            lo = i
        else:
            break
    return a[k]


@njit(cache=True)
def _gauss_newton(J, r, w):
    """``geo.gauss_newton_step``: the damped weighted 6x6 solve (Cholesky, float64)."""
    N = J.shape[0]
    H = np.zeros((6, 6))
    g = np.zeros(6)
    s = 0.0
    for i in range(N):
        wi = w[i]
        if wi == 0:
            continue
        s += wi
        for a in range(6):
            ja = wi * J[i, a]
            g[a] += ja * r[i]
            for b in range(a + 1):
                H[a, b] += ja * J[i, b]
    s = max(s, 1.0)
    for a in range(6):
        g[a] /= s
        for b in range(a + 1):
            H[a, b] = H[a, b] / s + (DAMPING if a == b else 0.0)
    x = np.zeros(6, dtype=np.float32)
    cholesky_solve6(H, g, x, 1e-30)
    return x


@njit(cache=True)
def robust_weights(dist, w_in, w):
    """w = w_in x ``geo.robust_weights(dist)``: the points within 3 x the median distance + 0.01."""
    cut = _F32(ROBUST_FACTOR) * _lower_median(dist) + _F32(ROBUST_FLOOR)
    for i in range(dist.shape[0]):
        w[i] = w_in[i] if dist[i] < cut else _F32(0.0)


@njit(cache=True)
def icp_step(src, w_in, J, r, dist, kind, cloud, grid, base, R, iterations, out):
    """``geo.icp_step`` of one object: robust point-to-plane iterations from the terms (J, r,
    dist) at ``src``; the accumulated motion as out[0:6] (Euler angles about the source
    centroid, translation)."""
    N = src.shape[0]
    cur = src
    c0 = centroid(src)
    R_acc = identity(3)
    t_acc = np.zeros(3, dtype=np.float32)
    w = np.empty(N, dtype=np.float32)
    empty = np.empty((0, GEO_FEATURES), dtype=np.float32)
    for k in range(iterations):
        if k > 0:
            plane_terms(cur, kind, cloud, grid, base, R, J, r, dist, empty)
        robust_weights(dist, w_in, w)
        x = _gauss_newton(J, r, w)
        Rk = _euler_to_matrix(x[0], x[1], x[2])
        c = centroid(cur)
        t = c - _mv(Rk, c) + x[3:]
        if k + 1 < iterations:
            nxt = np.empty_like(cur)
            for i in range(N):
                for a in range(3):
                    nxt[i, a] = Rk[a, 0] * cur[i, 0] + Rk[a, 1] * cur[i, 1] + Rk[a, 2] * cur[i, 2] + t[a]
            cur = nxt
        R_acc = matmul(Rk, R_acc)
        t_acc = _mv(Rk, t_acc) + t
    _matrix_to_euler(R_acc, out)
    tr = _mv(R_acc, c0) + t_acc - c0
    out[3], out[4], out[5] = tr[0], tr[1], tr[2]
