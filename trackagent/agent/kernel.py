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

The pieces, by what they compute: ``kernel_geometry`` (rigid transforms, correspondences,
point-to-plane terms, the robust Gauss-Newton solve), ``kernel_normals`` (P_{t-1}'s normals) and
``kernel_network`` (the dense layers, the argmax action, the weights' layout); numba compiles
them into the two frame kernels here, and its cache keys a kernel on this file alone, so
``scripts/setup.sh`` rebuilds every cache when any of them changed (its ``kfiles``).
"""

from __future__ import annotations

import logging
import math
from pathlib import Path

import numpy as np
import torch
from numba import njit

from trackagent.agent.actions import STEP_VALUES, STEPS, ZERO_CLASS
from trackagent.agent.geo import GridTarget
from trackagent.agent.kernel_geometry import (centroid, icp_step, identity, matmul, motion, plane_terms, robust_weights,
                                              target_row, transform_points)
from trackagent.agent.kernel_network import argmax_classes, dense_layer, network_weights
from trackagent.agent.kernel_normals import knn_normals
from trackagent.agent.spec import GEO_FEATURES, GN_FEATURES, N_LOGITS, STEP_ASINH, STEP_LINEAR
from trackagent.runtime import interruptible
from trackagent.nearest import sort_by_x

__all__ = ["agent_frame", "gn_frame", "knn_normals", "network_weights", "run_agent", "run_gn"]

log = logging.getLogger("trackagent")

_STEPS = np.asarray(STEPS, dtype=np.float32)
_VALUES = np.asarray(STEP_VALUES, dtype=np.float32)
_F32 = np.float32


# -- the frame kernels ----------------------------------------------------------------------------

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
        A[b] = identity(4)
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
            src[i] = transform_points(A[b], src0[b])
            for e in range(E):
                cloud = target_row(cloud0, b) if kinds[e] == 0 else target_row(cloud1, b)
                plane_terms(src[i], 1 if kinds[e] == 1 else 0, cloud, grid, bases[b], R, J[e, i], r[e, i], dist[e, i],
                       feats[e, i * N:(i + 1) * N])
        lasts = []  # each encoder's last layer as computed: numba's slice assignment into one
        first = np.empty((0, 0), dtype=np.float32)  # (E, Ba * N, F) array took 12 of 52 ms (5 objects)
        for e in range(E):
            x = feats[e]
            for l in range(layers):
                x = dense_layer(x, weights, layout, e * layers + l, l + 1 < layers or final_relu)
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
        gproj = dense_layer(glob, weights, layout, seg0 + 1, False)  # fc1's global part (with fc1's bias), per object
        h = dense_layer(first, weights, layout, seg0, False)
        for i in range(Ba):
            for n in range(N):
                for j in range(h.shape[1]):
                    h[i * N + n, j] = max(h[i * N + n, j] + gproj[i, j], _F32(0.0))
        logits = dense_layer(h, weights, layout, seg0 + 2, False)[:, 0].copy()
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
                cloud = target_row(cloud0, b) if kinds[e] == 0 else target_row(cloud1, b)
                icp_step(src[i], w, J[e, i], r[e, i], dist[e, i], 1 if kinds[e] == 1 else 0, cloud, grid, bases[b], R,
                     gn_iterations, step)
                for a in range(6):
                    state[i, o + 2 * F + a] = _F32(STEP_LINEAR) * step[a]
                    state[i, o + 2 * F + 6 + a] = math.asinh(step[a] / _F32(STEP_ASINH))
        hr = dense_layer(dense_layer(state, weights, layout, head0, True), weights, layout, head0 + 1, True)
        k = head0 + 2
        ht = hr
        if separate:
            ht = dense_layer(dense_layer(state, weights, layout, k, True), weights, layout, k + 1, True)
            k += 2
        rot = dense_layer(hr, weights, layout, k, False)
        trans = dense_layer(ht, weights, layout, k + 1, False)
        hv = hr
        if separate:
            hv = np.empty((Ba, hr.shape[1] + ht.shape[1]), dtype=np.float32)
            hv[:, :hr.shape[1]] = hr
            hv[:, hr.shape[1]:] = ht
        value = dense_layer(hv, weights, layout, k + 2, False)
        for i in range(Ba):
            b = act[i]
            val_out[it, b] = value[i, 0]
            rot_out[it, b] = rot[i]
            trans_out[it, b] = trans[i]
            rv, tv = argmax_classes(rot[i]), argmax_classes(trans[i])
            A[b] = matmul(motion(rv, tv, centroid(src[i])), A[b])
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
        A = identity(4)
        for it in range(iterations):
            src = transform_points(A, src0[b])
            plane_terms(src, kind, target_row(cloud, b), grid, bases[b], R, J, r, dist, none)
            icp_step(src, ones, J, r, dist, kind, target_row(cloud, b), grid, bases[b], R, gn_iterations, x)
            rot, trans = (_quantise(x[:3]), _quantise(x[3:])) if quantise else (x[:3].copy(), x[3:].copy())
            A = matmul(motion(rot, trans, centroid(src)), A)
            A_out[it, b] = A
            steps[it, b, :3], steps[it, b, 3:] = rot, trans
            size[b] = np.abs(rot).sum() + np.abs(trans).sum()
            if stop_early and quantise and size[b] == 0:  # no move: every later step sees the same source
                for later in range(it + 1, iterations):
                    A_out[later, b], steps[later, b] = A, steps[it, b]
                break
        src = transform_points(A, src0[b])
        plane_terms(src, kind, target_row(cloud, b), grid, bases[b], R, J, r, dist, none)
        w = np.empty(N, dtype=np.float32)
        robust_weights(dist, ones, w)
        inliers[b] = w > 0
    return A_out, steps, size, inliers


# -- the updaters' side ---------------------------------------------------------------------------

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
