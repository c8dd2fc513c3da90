"""A frame's alignment as compiled loops: the geo agent's ten steps and the ``gn`` tracker's, in
one call each (numba, https://numba.readthedocs.io).

The torch code of ``trackagent.agent.network`` / ``geo`` runs a frame of the shipped agent as
~4,700 small tensor operations at batch 1 (``trackagent bench --profile``: 82 of 139 ms of
update inside them, the rest dispatch and Python); at 128 points per object the arithmetic
itself is a few million multiply-adds. Here the same computation is plain loops over points,
compiled once per install (``cache=True``: numba keeps the machine code beside this file, or in
its user cache), with the per-point MLPs and the policy head as BLAS matrix products:

* ``agent_frame``: per object and step, the point-to-plane terms of P_t against each encoder's
  target (P_{t-1} with normals, exact nearest neighbours; O_t as a surface grid or a cloud),
  the encoders' per-point MLPs, the segmentation head, each encoder's robust Gauss-Newton solve
  (``geo.icp_step``: three iterations, correspondences re-found), the inlier mean + max pools,
  the policy head (one or two trunks) and the argmax action, accumulated into the step
  transform ``A`` (``actions.step_transform``).
* ``gn_frame``: the ``gn`` tracker (``agent.gn``): the same solve as the step itself, quantised
  to the action values or not, and its final robust inliers.

Both stop an object's steps early once a step is zero (every action class "no move"; the
quantised solve's step rounds to 0 on every axis): the source then does not move, so every
later step would see the same input and take the same zero step — the remaining iterations'
outputs are copies, the poses exactly those of all ten steps.

The same formulas as the torch code in float32 (the 6x6 solves in float64): results agree to
float rounding (``tests/test_agent_kernel.py``: logits, steps and transforms to 1e-4 against
the torch forward), so a discrete action can differ where two logits tie to rounding. Supported:
the ``geo`` encoder with ``gn_state`` and one policy head (fusions ``hybrid``, ``reg``, ``ref``,
``early``); the updaters fall back to torch for anything else (``agent.config.kernel_supports``).
"""

from __future__ import annotations

import logging
import math
import weakref
from pathlib import Path

import numpy as np
import torch
from numba import njit

from trackagent.agent.actions import STEP_VALUES, STEPS, ZERO_CLASS
from trackagent.agent.geo import GRID_EXTENT, GridTarget
from trackagent.agent.spec import (DAMPING, GEO_FEATURES, GN_FEATURES, N_LOGITS, PLANE_SCALE, ROBUST_FACTOR,
                                   ROBUST_FLOOR, STEP_ASINH, STEP_LINEAR)
from trackagent.rigid import cholesky_solve6, fill_rotation_zyx
from trackagent.runtime import interruptible
from trackagent.nearest import nearest_sorted, sort_by_x

__all__ = ["agent_frame", "gn_frame", "knn_normals", "network_weights", "run_agent", "run_gn"]

log = logging.getLogger("trackagent")

_STEPS = np.asarray(STEPS, dtype=np.float32)
_VALUES = np.asarray(STEP_VALUES, dtype=np.float32)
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
def _centroid(P):
    c = np.zeros(3, dtype=np.float32)
    for i in range(P.shape[0]):
        for a in range(3):
            c[a] += P[i, a]
    return c / _F32(P.shape[0])


@njit(cache=True)
def _motion(rot, trans, centroid):
    """(4, 4) step: rotate by Euler ``rot`` about ``centroid``, then translate (``motion_transform``)."""
    R = _euler_to_matrix(rot[0], rot[1], rot[2])
    S = _eye(4)
    for a in range(3):
        for k in range(3):
            S[a, k] = R[a, k]
        S[a, 3] = centroid[a] - (R[a, 0] * centroid[0] + R[a, 1] * centroid[1] + R[a, 2] * centroid[2]) + trans[a]
    return S


@njit(cache=True)
def _eye(n):
    """(n, n) float32 identity (loops: numpy's constructors cost seconds of compile time each)."""
    E = np.zeros((n, n), dtype=np.float32)
    for a in range(n):
        E[a, a] = 1.0
    return E


@njit(cache=True)
def _mm(X, Y):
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
def _apply(A, P):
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
    its rows sorted by x (``_by_x``; exact, as ``geo.nearest``: ``trackagent.nearest``), 1 =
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
def _terms(P, kind, cloud, grid, base, R, J, r, dist, feats):
    """``geo.plane_terms`` of P (N, 3): J (N, 6), r (N,), dist (N,), and the 19 encoder features
    (when ``feats`` has rows)."""
    N = P.shape[0]
    q = np.empty((N, 3), dtype=np.float32)
    n = np.empty((N, 3), dtype=np.float32)
    _correspond(P, kind, cloud, grid, base, R, q, n)
    c = _centroid(P)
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
def _row(cloud, b):
    """Object b's target cloud (row 0 of a placeholder when the target is the grid)."""
    return cloud[min(b, cloud.shape[0] - 1)]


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
def _robust(dist, w_in, w):
    """w = w_in x ``geo.robust_weights(dist)``: the points within 3 x the median distance + 0.01."""
    cut = _F32(ROBUST_FACTOR) * _lower_median(dist) + _F32(ROBUST_FLOOR)
    for i in range(dist.shape[0]):
        w[i] = w_in[i] if dist[i] < cut else _F32(0.0)


@njit(cache=True)
def _icp(src, w_in, J, r, dist, kind, cloud, grid, base, R, iterations, out):
    """``geo.icp_step`` of one object: robust point-to-plane iterations from the terms (J, r,
    dist) at ``src``; the accumulated motion as out[0:6] (Euler angles about the source
    centroid, translation)."""
    N = src.shape[0]
    cur = src
    c0 = _centroid(src)
    R_acc = _eye(3)
    t_acc = np.zeros(3, dtype=np.float32)
    w = np.empty(N, dtype=np.float32)
    empty = np.empty((0, GEO_FEATURES), dtype=np.float32)
    for k in range(iterations):
        if k > 0:
            _terms(cur, kind, cloud, grid, base, R, J, r, dist, empty)
        _robust(dist, w_in, w)
        x = _gauss_newton(J, r, w)
        Rk = _euler_to_matrix(x[0], x[1], x[2])
        c = _centroid(cur)
        t = c - _mv(Rk, c) + x[3:]
        if k + 1 < iterations:
            nxt = np.empty_like(cur)
            for i in range(N):
                for a in range(3):
                    nxt[i, a] = Rk[a, 0] * cur[i, 0] + Rk[a, 1] * cur[i, 1] + Rk[a, 2] * cur[i, 2] + t[a]
            cur = nxt
        R_acc = _mm(Rk, R_acc)
        t_acc = _mv(Rk, t_acc) + t
    _matrix_to_euler(R_acc, out)
    tr = _mv(R_acc, c0) + t_acc - c0
    out[3], out[4], out[5] = tr[0], tr[1], tr[2]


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
        c = _centroid(P)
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


# -- the network ------------------------------------------------------------------------------

@njit(cache=True)
def _dense(x, Wt, b, relu):
    """x (N, I) @ Wt (I, O) + b, ReLU or not (the product through BLAS: 5-10x faster than loops
    here; ``run_agent`` keeps BLAS to the caller's thread count)."""
    y = x @ Wt
    for i in range(y.shape[0]):
        for j in range(y.shape[1]):
            v = y[i, j] + b[j]
            y[i, j] = max(v, _F32(0.0)) if relu else v
    return y


@njit(cache=True)
def _layer(x, weights, layout, k, relu):
    """Dense layer k of the buffer: ``layout[k]`` = (offset, inputs, outputs); the weights
    transposed (inputs, outputs), then the bias."""
    o, I, O = layout[k, 0], layout[k, 1], layout[k, 2]
    return _dense(x, weights[o:o + I * O].reshape(I, O), weights[o + I * O:o + I * O + O], relu)


@njit(cache=True)
def _argmax_classes(logits):
    """(33,) logits -> (3,) argmax class per axis, as signed step values."""
    C = _VALUES.shape[0]
    out = np.empty(3, dtype=np.float32)
    for a in range(3):
        best = 0
        for k in range(1, C):
            if logits[a * C + k] > logits[a * C + best]:
                best = k
        out[a] = _VALUES[best]
    return out


@njit(cache=True)
def agent_frame(src0, kinds, cloud0, cloud1, grid, bases, R, weights, layout, layers, final_relu, separate,
                iterations, gn_iterations, stop_early=True):
    """The geo agent's steps of one frame for B objects.

    src0 (B, N, 3) P_t in the normalised frame; ``kinds`` (E,) each encoder's target: 0 =
    ``cloud0`` (B, M0, 6), 2 = ``cloud1`` (B, M1, 6), 1 = the surface ``grid`` (T, 6) float32
    from row ``bases[b]`` of object b, ``R`` cells per axis. ``weights`` / ``layout``: the dense
    layers in one float32 buffer (``network_weights``): the E encoders' ``layers`` layers, the
    segmentation head's fc1 of the local features, of the global feature, fc2, then the policy
    head's trunk (2 layers; the ``separate`` translation trunk's 2), rot, trans, value. The objects still moving go through each layer together (one matrix product
    for all their points). Returns (A (K, B, 4, 4) after each step, rot logits (K, B, 33),
    trans logits (K, B, 33), value (K, B), segmentation logits (K, B, N)). ``stop_early``: an
    object whose step is zero takes no more steps (the module docstring)."""
    B, N = src0.shape[0], src0.shape[1]
    E = kinds.shape[0]
    A_out = np.empty((iterations, B, 4, 4), dtype=np.float32)
    rot_out = np.empty((iterations, B, N_LOGITS), dtype=np.float32)
    trans_out = np.empty((iterations, B, N_LOGITS), dtype=np.float32)
    val_out = np.empty((iterations, B), dtype=np.float32)
    seg_out = np.empty((iterations, B, N), dtype=np.float32)
    F = layout[layers - 1, 2]
    width = 2 * F + GN_FEATURES  # spec.state_width (a plain function numba cannot call)
    seg0 = E * layers
    head0 = seg0 + 3
    A = np.empty((B, 4, 4), dtype=np.float32)
    for b in range(B):
        A[b] = _eye(4)
    moving = np.ones(B, dtype=np.bool_)
    step = np.empty(6, dtype=np.float32)
    for it in range(iterations):
        Ba = 0
        act = np.empty(B, dtype=np.int64)
        for b in range(B):
            if moving[b]:
                act[Ba] = b
                Ba += 1
        if Ba == 0:
            break
        src = np.empty((Ba, N, 3), dtype=np.float32)
        J = np.empty((E, Ba, N, 6), dtype=np.float32)
        r = np.empty((E, Ba, N), dtype=np.float32)
        dist = np.empty((E, Ba, N), dtype=np.float32)
        feats = np.empty((E, Ba * N, GEO_FEATURES), dtype=np.float32)
        for i in range(Ba):
            b = act[i]
            src[i] = _apply(A[b], src0[b])
            for e in range(E):
                cloud = _row(cloud0, b) if kinds[e] == 0 else _row(cloud1, b)
                _terms(src[i], 1 if kinds[e] == 1 else 0, cloud, grid, bases[b], R, J[e, i], r[e, i], dist[e, i],
                       feats[e, i * N:(i + 1) * N])
        lasts = []  # each encoder's last layer as computed: numba's slice assignment into one
        first = np.empty((0, 0), dtype=np.float32)  # (E, Ba * N, F) array took 12 of 52 ms (5 objects)
        for e in range(E):
            x = feats[e]
            for l in range(layers):
                x = _layer(x, weights, layout, e * layers + l, l + 1 < layers or final_relu)
                if l == 0 and e == 0:
                    first = x
            lasts.append(x)
        glob = np.empty((Ba, F), dtype=np.float32)
        for i in range(Ba):
            glob[i] = lasts[0][i * N]
            for n in range(1, N):
                row = lasts[0][i * N + n]
                for j in range(F):
                    glob[i, j] = max(glob[i, j], row[j])
        gproj = _layer(glob, weights, layout, seg0 + 1, False)  # fc1's global part (with fc1's bias), per object
        h = _layer(first, weights, layout, seg0, False)
        for i in range(Ba):
            for n in range(N):
                for j in range(h.shape[1]):
                    h[i * N + n, j] = max(h[i * N + n, j] + gproj[i, j], _F32(0.0))
        logits = _layer(h, weights, layout, seg0 + 2, False)[:, 0].copy()
        state = np.empty((Ba, E * width), dtype=np.float32)
        for i in range(Ba):
            b = act[i]
            lg = logits[i * N:(i + 1) * N]
            seg_out[it, b] = lg
            w = (lg > 0).astype(np.float32)
            if w.sum() == 0:
                w[:] = 1.0
            cnt = w.sum()
            for e in range(E):
                o = e * width
                sm = np.zeros(F, dtype=np.float32)
                mx = np.full(F, -np.inf, dtype=np.float32)
                for n in range(N):
                    if w[n] > 0:
                        row = lasts[e][i * N + n]
                        for j in range(F):
                            sm[j] += row[j]
                            mx[j] = max(mx[j], row[j])
                state[i, o:o + F] = sm / cnt
                state[i, o + F:o + 2 * F] = mx
                cloud = _row(cloud0, b) if kinds[e] == 0 else _row(cloud1, b)
                _icp(src[i], w, J[e, i], r[e, i], dist[e, i], 1 if kinds[e] == 1 else 0, cloud, grid, bases[b], R,
                     gn_iterations, step)
                for a in range(6):
                    state[i, o + 2 * F + a] = _F32(STEP_LINEAR) * step[a]
                    state[i, o + 2 * F + 6 + a] = math.asinh(step[a] / _F32(STEP_ASINH))
        hr = _layer(_layer(state, weights, layout, head0, True), weights, layout, head0 + 1, True)
        k = head0 + 2
        ht = hr
        if separate:
            ht = _layer(_layer(state, weights, layout, k, True), weights, layout, k + 1, True)
            k += 2
        rot = _layer(hr, weights, layout, k, False)
        trans = _layer(ht, weights, layout, k + 1, False)
        hv = hr
        if separate:
            hv = np.empty((Ba, hr.shape[1] + ht.shape[1]), dtype=np.float32)
            hv[:, :hr.shape[1]] = hr
            hv[:, hr.shape[1]:] = ht
        value = _layer(hv, weights, layout, k + 2, False)
        for i in range(Ba):
            b = act[i]
            val_out[it, b] = value[i, 0]
            rot_out[it, b] = rot[i]
            trans_out[it, b] = trans[i]
            rv, tv = _argmax_classes(rot[i]), _argmax_classes(trans[i])
            A[b] = _mm(_motion(rv, tv, _centroid(src[i])), A[b])
            A_out[it, b] = A[b]
            if stop_early and not (rv.any() or tv.any()):  # no move: every later step sees the same source
                moving[b] = False
                for later in range(it + 1, iterations):
                    A_out[later, b], rot_out[later, b], trans_out[later, b] = A[b], rot[i], trans[i]
                    val_out[later, b], seg_out[later, b] = value[i, 0], seg_out[it, b]
    return A_out, rot_out, trans_out, val_out, seg_out


@njit(cache=True)
def _quantise(v):
    """``actions.largest_step_classes`` then ``values_of``: the largest action value not exceeding |v|."""
    out = np.empty(3, dtype=np.float32)
    for a in range(3):
        k = 0
        for s in _STEPS:
            if abs(v[a]) >= s:
                k += 1
        out[a] = _VALUES[ZERO_CLASS + k if v[a] >= 0 else ZERO_CLASS - k]
    return out


@njit(cache=True)
def gn_frame(src0, kind, cloud, grid, bases, R, iterations, gn_iterations, quantise, stop_early=True):
    """The ``gn`` tracker's steps of one frame for B objects: src0 (B, N, 3), the target as in
    ``agent_frame`` (``kind`` 0: ``cloud`` (B, M, 6), 1: the grid). Returns (A (K, B, 4, 4) after
    each step, the steps (K, B, 6) as applied, the final step sizes (B,), the robust inliers at
    the final pose (B, N)). ``stop_early``: as ``agent_frame`` 's (quantised steps only)."""
    B, N = src0.shape[0], src0.shape[1]
    A_out = np.empty((iterations, B, 4, 4), dtype=np.float32)
    steps = np.empty((iterations, B, 6), dtype=np.float32)
    size = np.zeros(B, dtype=np.float32)
    inliers = np.zeros((B, N), dtype=np.bool_)
    J = np.empty((N, 6), dtype=np.float32)
    r = np.empty(N, dtype=np.float32)
    dist = np.empty(N, dtype=np.float32)
    none = np.empty((0, GEO_FEATURES), dtype=np.float32)
    ones = np.ones(N, dtype=np.float32)
    x = np.empty(6, dtype=np.float32)
    for b in range(B):
        A = _eye(4)
        for it in range(iterations):
            src = _apply(A, src0[b])
            _terms(src, kind, _row(cloud, b), grid, bases[b], R, J, r, dist, none)
            _icp(src, ones, J, r, dist, kind, _row(cloud, b), grid, bases[b], R, gn_iterations, x)
            rot, trans = (_quantise(x[:3]), _quantise(x[3:])) if quantise else (x[:3].copy(), x[3:].copy())
            A = _mm(_motion(rot, trans, _centroid(src)), A)
            A_out[it, b] = A
            steps[it, b, :3], steps[it, b, 3:] = rot, trans
            size[b] = np.abs(rot).sum() + np.abs(trans).sum()
            if stop_early and quantise and size[b] == 0:  # no move: every later step sees the same source
                for later in range(it + 1, iterations):
                    A_out[later, b], steps[later, b] = A, steps[it, b]
                break
        src = _apply(A, src0[b])
        _terms(src, kind, _row(cloud, b), grid, bases[b], R, J, r, dist, none)
        w = np.empty(N, dtype=np.float32)
        _robust(dist, ones, w)
        inliers[b] = w > 0
    return A_out, steps, size, inliers


# -- the updaters' side ---------------------------------------------------------------------------

def _t(x) -> np.ndarray:
    return np.ascontiguousarray(x.detach().cpu().numpy(), dtype=np.float32)


def _linear(layer) -> tuple[np.ndarray, np.ndarray]:
    return _t(layer.weight.T), _t(layer.bias)


_PACKED: "weakref.WeakKeyDictionary" = weakref.WeakKeyDictionary()


def network_weights(net) -> tuple[np.ndarray, np.ndarray]:
    """The dense layers of an ``AgentNet`` as ``agent_frame`` takes them: one float32 buffer of
    each layer's transposed weights and bias, and the (L, 3) layout (offset, inputs, outputs);
    one compiled kernel serves every network shape. Packed again whenever a parameter changed
    (torch's version counters: an optimiser step, ``load_state_dict``), so a network that is
    still training is always current; packing took 3.3 ms a frame before it was kept."""
    key = tuple((id(p), p._version) for p in net.parameters())
    kept = _PACKED.get(net)
    if kept is not None and kept[0] == key:
        return kept[1]
    _PACKED[net] = (key, packed := _pack(net))
    return packed


def _pack(net) -> tuple[np.ndarray, np.ndarray]:
    """The network's linear layers (``AgentNet.kernel_layers``, in that order) as one float32
    buffer and an (L, 3) layout of (offset, rows, columns); the segmentation head's first layer
    as two products, one on a point's first-layer features and one on the pooled state."""
    F0 = net.config.widths[0]
    mats = []
    for layer in net.kernel_layers():
        w, b = _linear(layer)
        if layer is net.seg.fc1:
            mats += [(w[:F0], np.zeros_like(b)), (w[F0:], b)]
        else:
            mats.append((w, b))
    layout, chunks, offset = [], [], 0
    for w, b in mats:
        layout.append((offset, w.shape[0], w.shape[1]))
        chunks += [w.ravel(), b]
        offset += w.size + b.size
    return np.concatenate(chunks).astype(np.float32), np.asarray(layout, dtype=np.int64)


_NO_CLOUD = np.zeros((1, 1, 6), dtype=np.float32)
_NO_GRID = np.zeros((1, 6), dtype=np.float32)


def _by_x(cloud) -> np.ndarray:
    """(B, M, 6) cloud tensor -> float32 array, each object's rows sorted by x (the order of a
    cloud's points changes no nearest point; ties between distinct points aside)."""
    return sort_by_x(cloud.cpu().numpy().astype(np.float32))


def grid_arrays(grid) -> tuple[np.ndarray, np.ndarray, int]:
    """A ``GridTarget`` with its flat float32 table as (table, (B,) first rows, cells per axis)."""
    if grid.flat is None:
        raise ValueError("the kernel needs the grids' flat float32 table (ObjectBank(flat_grids=True))")
    R = grid.resolution
    return (grid.flat.numpy(), np.ascontiguousarray(grid.slots.cpu().numpy().astype(np.int64) * R ** 3), R)


_BLAS_LIMIT: list = [None, None]


def _limit_blas_threads() -> None:
    """Keep the BLAS libraries (the kernel's matrix products run in scipy's OpenBLAS) to torch's
    thread count (``--threads``): at its default of one thread per core, OpenBLAS made a frame
    of two objects 11x slower here (308 against 28 ms, idle 2-core machine), more so under load."""
    n = torch.get_num_threads()
    if _BLAS_LIMIT[0] != n:
        from threadpoolctl import threadpool_limits  # local: only where the BLAS threads change

        _BLAS_LIMIT[:] = [n, threadpool_limits(limits=n, user_api="blas")]


def _announce(fn) -> None:
    """One warning line before a kernel compiles in this process for want of a cached build
    (the first use after an install or an update: ~45 s for ``agent_frame`` on the 2-core dev
    machine; ``scripts/setup.sh`` builds them at set-up: ``agent.updater.warm_up_kernels``)."""
    if fn.signatures or fn.__name__ in _ANNOUNCED:
        return
    cached = list((Path(__file__).parent / "__pycache__").glob(f"kernel.{fn.__name__}-*.nbi"))
    if not cached:
        log.warning("compiling the alignment kernel (%s) for this install: about a minute, once", fn.__name__)
    _ANNOUNCED.add(fn.__name__)


_ANNOUNCED: set[str] = set()


def run_agent(net, src0: np.ndarray, targets: list, iterations: int, stop_early: bool = True) -> tuple[np.ndarray, ...]:
    """``agent_frame`` for an ``AgentNet`` and its ``embed_targets`` (clouds as (B, M, 6) tensors,
    the grid as a ``GridTarget``)."""
    kinds, clouds = [], []
    grid, bases, R = _NO_GRID, np.zeros(len(src0), dtype=np.int64), 0
    for t in targets:
        if isinstance(t, GridTarget):
            grid, bases, R = grid_arrays(t)
            kinds.append(1)
        else:
            clouds.append(_by_x(t))
            kinds.append(0 if len(clouds) == 1 else 2)
    clouds += [_NO_CLOUD] * (2 - len(clouds))
    weights, layout = network_weights(net)
    _limit_blas_threads()
    _announce(agent_frame)
    return interruptible(agent_frame)(
        np.ascontiguousarray(src0, dtype=np.float32), np.asarray(kinds, dtype=np.int64), clouds[0], clouds[1], grid,
        bases, R, weights, layout, len(net.config.widths), bool(net.config.final_relu),
        net.heads[0].trunk_trans is not None, iterations, net.config.gn_iterations, stop_early)


def run_gn(src0: np.ndarray, target, iterations: int, gn_iterations: int, quantise: bool, stop_early: bool = True):
    """``gn_frame`` against a ``GridTarget`` or a (B, M, 6) cloud tensor."""
    src0 = np.ascontiguousarray(src0, dtype=np.float32)
    _announce(gn_frame)
    if isinstance(target, GridTarget):
        grid, bases, R = grid_arrays(target)
        return interruptible(gn_frame)(src0, 1, _NO_CLOUD, grid, bases, R, iterations, gn_iterations, quantise,
                                       stop_early)
    cloud = _by_x(target)
    return interruptible(gn_frame)(src0, 0, cloud, _NO_GRID, np.zeros(len(src0), dtype=np.int64), 0, iterations,
                                   gn_iterations, quantise, stop_early)
