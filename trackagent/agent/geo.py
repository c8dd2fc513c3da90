"""The geometry-aware state of the agent: per-point point-to-plane terms against the target.

Global max-pooled PointNet features of the raw clouds learn the *rotation* of a residual
misalignment very slowly (supervised probes: rotation-sign accuracy at chance after 1,500
steps; the learning benchmark ``trackagent.train.probe``: 0.51 after 64,000 agent steps). What the alignment needs is local: for every
source point p its nearest target point q and the target's normal n there. With p centred at
the source centroid, the point-to-plane residual r = (q - p)·n and the Jacobian row
J = [p × n, n] are the terms of the linearised alignment problem of point-to-plane ICP
(Chen & Medioni 1992; Low 2004): a small rotation ω about the centroid and translation t
reduce r when J·[ω, t] ≈ r. Each point's encoder input is built from those terms (the
encoder only has to learn how to weigh and pool them), and the Gauss-Newton step of the
inlier points, x = (Σ JᵀJ + λI)⁻¹ Σ Jᵀr, is offered to the policy as part of the state.

All functions run without gradients through the geometry (inputs are data); the network
learns on top of them.
"""

from __future__ import annotations

import contextlib
from dataclasses import dataclass

import numpy as np
import torch

from trackagent.agent.actions import euler_to_matrix, matrix_to_euler
from trackagent.agent.spec import DAMPING, PLANE_SCALE, ROBUST_FACTOR, ROBUST_FLOOR, STEP_ASINH, STEP_LINEAR
from trackagent.timing import section

__all__ = ["GRID_EXTENT", "nearest", "knn_normals", "surface_grid", "GridTarget",
           "correspondences", "plane_terms", "solve_terms", "gauss_newton_step", "robust_weights", "icp_step",
           "icp_step_joint", "gn_features"]

GRID_EXTENT = 1.5
"""Half-size of the surface grid's cube in the normalised model frame (the object lies within
about 1 of its centre; the rest leaves room for misaligned source points)."""



def _mark(name: str):
    """``section(name)``, or nothing while ``torch.compile`` traces the code (it cannot enter
    the marks' context managers; a compiled solve is timed as one stage by its caller)."""
    return contextlib.nullcontext() if torch.compiler.is_compiling() else section(name)


def nearest(src: torch.Tensor, tgt: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Nearest target point of every source point: (B, N, 3), (B, M, 3) -> (squared
    distance (B, N), index (B, N)). Squared distances through one batched matmul (3x faster
    than ``torch.cdist`` + ``argmin`` on a CPU core)."""
    d2 = torch.baddbmm((tgt * tgt).sum(-1).unsqueeze(1), src, tgt.transpose(1, 2), alpha=-2.0)
    v, idx = d2.min(-1)
    return (v + (src * src).sum(-1)).clamp_min(0.0), idx


def _gather(x: torch.Tensor, idx: torch.Tensor) -> torch.Tensor:
    """(B, M, C) gathered at (B, N) indices -> (B, N, C)."""
    return torch.gather(x, 1, idx.unsqueeze(-1).expand(-1, -1, x.shape[-1]))


def surface_grid(points: np.ndarray, normals: np.ndarray, resolution: int) -> np.ndarray:
    """The nearest surface point and its normal at every cell centre of a ``resolution``^3
    grid over [-GRID_EXTENT, GRID_EXTENT]^3: (resolution^3, 6) float16 (half the memory; the
    rounding is < 1e-3 normalised units), x-major. Looking
    the nearest model point up here costs one gather per source point whatever the number of
    model points, so O_t can be dense (measured on the probe set with a quantised
    point-to-plane policy: 2,048 model points drift 1.3 mm from an exact start, 256 points
    3.6 mm)."""
    from scipy.spatial import (
        cKDTree,  # local: scipy.spatial only where nearest neighbours are needed (start-up cost)
    )

    c = (np.arange(resolution) + 0.5) * (2 * GRID_EXTENT / resolution) - GRID_EXTENT
    centres = np.stack(np.meshgrid(c, c, c, indexing="ij"), -1).reshape(-1, 3)
    # One worker, in chunks: scipy runs extra workers as Python threads that outlive a Ctrl-C
    # in the main thread and crashed the interpreter (SIGSEGV) as the tree was freed (and were
    # no faster on 2 cores); chunks of ~0.1 s let Ctrl-C stop within the 2 s promised.
    tree = cKDTree(points)
    step = 1 << 16
    idx = np.concatenate([tree.query(centres[i:i + step], k=1, workers=1)[1]
                          for i in range(0, len(centres), step)])
    return np.concatenate([points[idx], normals[idx]], 1).astype(np.float16)


@dataclass
class GridTarget:
    """O_t of a batch as surface grids: ``grids`` (O, R^3, 6) of every known object (from
    ``surface_grid``) and each batch row's ``slots`` (B,) into them. ``flat``: the same grids
    as one contiguous float32 (O * R^3, 6) table (``ObjectBank(flat_grids=True)``): a lookup is
    then one ``index_select`` with no dtype conversion of the gathered rows (same values)."""

    grids: torch.Tensor
    slots: torch.Tensor
    flat: torch.Tensor | None = None

    @property
    def resolution(self) -> int:
        return int(round(self.grids.shape[1] ** (1 / 3)))

    def lookup(self, pts: torch.Tensor) -> torch.Tensor:
        """(B, N, 3) normalised-frame points -> (B, N, 6) nearest surface point + normal."""
        R = self.resolution
        ijk = ((pts + GRID_EXTENT) * (R / (2 * GRID_EXTENT))).long().clamp(0, R - 1)
        if self.flat is not None:
            strides = _strides(R, self.grids.shape[1], pts.device)
            rows = (ijk * strides[:3]).sum(-1) + self.slots.unsqueeze(1) * strides[3]
            return self.flat.index_select(0, rows.view(-1)).view(*pts.shape[:2], 6).to(pts.dtype)
        flat = (ijk[..., 0] * R + ijk[..., 1]) * R + ijk[..., 2]
        return self.grids[self.slots.unsqueeze(1), flat].to(pts.dtype)


_STRIDES: dict[tuple, torch.Tensor] = {}


def _strides(R: int, cells: int, device) -> torch.Tensor:
    """(4,) long: the flat-table strides of i, j, k and of an object slot."""
    key = (R, cells, str(device))
    if key not in _STRIDES:
        _STRIDES[key] = torch.tensor([R * R, R, 1, cells], dtype=torch.long, device=device)
    return _STRIDES[key]


def correspondences(src: torch.Tensor, target) -> tuple[torch.Tensor, torch.Tensor]:
    """Nearest target point and normal of every source point: (B, N, 3) source against a
    (B, M, 6) cloud with normals (exact) or a ``GridTarget``; (q (B, N, 3), n (B, N, 3))."""
    if isinstance(target, GridTarget):
        with _mark("grid_lookup"):
            qn = target.lookup(src)
        return qn[..., :3], qn[..., 3:]
    with _mark("nearest"):
        _, idx = nearest(src, target[..., :3])
        qn = _gather(target, idx)
    return qn[..., :3], qn[..., 3:]


@torch.no_grad()
def knn_normals(pts: torch.Tensor, k: int = 10) -> torch.Tensor:
    """Unit normals of a (B, M, 3) cloud from the covariance of each point's k nearest
    neighbours (smallest eigenvector), oriented away from the cloud's centroid (consistent
    within a cloud; the Gauss-Newton solve does not depend on the sign). Used for P_{t-1}."""
    B, M, _ = pts.shape
    k = min(k, M)
    idx = torch.cdist(pts, pts).topk(k, largest=False).indices  # (B, M, k)
    nb = torch.gather(pts.unsqueeze(1).expand(-1, M, -1, -1), 2, idx.unsqueeze(-1).expand(-1, -1, -1, 3))
    d = nb - nb.mean(2, keepdim=True)
    cov = d.transpose(2, 3) @ d + 1e-9 * torch.eye(3, dtype=pts.dtype, device=pts.device)
    n = torch.linalg.eigh(cov).eigenvectors[..., 0]  # (B, M, 3), smallest eigenvalue first
    outward = pts - pts.mean(1, keepdim=True)
    flip = (n * outward).sum(-1, keepdim=True) < 0
    return torch.where(flip, -n, n)


@torch.no_grad()
def plane_terms(src: torch.Tensor, target, scale: float = PLANE_SCALE) -> tuple[torch.Tensor, ...]:
    """Point-to-plane terms of every source point against its nearest target point.

    src (B, N, 3) and the target ((B, M, 6) points + normals, or a ``GridTarget``), in the
    normalised model frame. Returns (features (B, N, 19), J (B, N, 6), r (B, N), dist (B, N)):
    features are the centred point p, the target normal n, the offset d = q - s (x scale),
    r (x scale), p × n, r·(p × n) and r·n (x scale); J = [p × n, n] and r = d·n unscaled, for
    ``gauss_newton_step``; dist = |d|."""
    q, n = correspondences(src, target)
    p = src - src.mean(1, keepdim=True)
    d = q - src
    r = (d * n).sum(-1)
    pxn = torch.cross(p, n, dim=-1)
    rs = (r * scale).unsqueeze(-1)
    feats = torch.cat([p, n, d * scale, rs, pxn, rs * pxn, rs * n], -1)
    return feats, torch.cat([pxn, n], -1), r, d.norm(dim=-1)


@torch.no_grad()
def gauss_newton_step(J: torch.Tensor, r: torch.Tensor, weights: torch.Tensor,
                      damping: float = DAMPING) -> torch.Tensor:
    """One damped Gauss-Newton step of point-to-plane alignment over weighted points:
    J (B, N, 6), r (B, N), weights (B, N) in [0, 1] -> (B, 6) [ω (rad, about the source
    centroid), t (normalised units)] that reduces r. Damping is relative to the mean weight,
    so an object with no inliers gets a zero step instead of a singular solve. The B 6x6
    systems are solved together (one batched ``torch.linalg.solve``)."""
    w = weights.to(J.dtype)
    Jw = J * w.unsqueeze(-1)
    s = w.sum(1).clamp_min(1.0)
    H = Jw.transpose(1, 2) @ J / s[:, None, None]
    g = (Jw * r.unsqueeze(-1)).sum(1) / s[:, None]
    H = H + damping * _eye6(J.dtype, J.device)
    return torch.linalg.solve(H, g.unsqueeze(-1)).squeeze(-1)


_EYE: dict[tuple, torch.Tensor] = {}


def _eye6(dtype, device) -> torch.Tensor:
    key = (dtype, str(device))
    if key not in _EYE:
        _EYE[key] = torch.eye(6, dtype=dtype, device=device)
    return _EYE[key]


def robust_weights(dist: torch.Tensor, factor: float = ROBUST_FACTOR, floor: float = ROBUST_FLOOR) -> torch.Tensor:
    """(B, N) 0/1 weights from (B, N) nearest-target distances: the points within ``factor``
    x the median of their cloud (+ ``floor`` normalised units). Without it the background
    points of a segment dominate the solve (measured on the probe set: rotation-sign accuracy
    of one step 0.56 without, 0.78 with)."""
    return (dist < factor * dist.median(1, keepdim=True).values + floor).to(dist.dtype)


@torch.no_grad()
def icp_step(src: torch.Tensor, target, weights: torch.Tensor, iterations: int = 3,
             first: tuple | None = None) -> torch.Tensor:
    """A few robust point-to-plane Gauss-Newton iterations (correspondences re-found each
    time) of the weighted source against the target; the accumulated motion as (B, 6)
    [Euler angles (rad) about the source centroid, translation (normalised units)] — the
    parametrisation of the agent's actions. On the probe set (5° / 2 cm starts, 20 %
    background) three iterations reach rotation-sign accuracy 0.86, five 0.89, against 0.78
    for one. ``first``: (J, r, dist) of ``plane_terms`` at ``src``, when already computed."""
    B = len(src)
    c0 = src.mean(1)
    R_acc = torch.eye(3, dtype=src.dtype, device=src.device).repeat(B, 1, 1)
    t_acc = torch.zeros(B, 3, dtype=src.dtype, device=src.device)
    cur = src
    for k in range(iterations):
        if k == 0 and first is not None:
            J, r, dist = first
        else:
            with section("plane_terms"):
                J, r, dist = plane_terms(cur, target)[1:]
        with section("solve"):
            x = gauss_newton_step(J, r, weights * robust_weights(dist))
        R = euler_to_matrix(x[:, :3])
        c = cur.mean(1)
        t = c - (R @ c.unsqueeze(-1)).squeeze(-1) + x[:, 3:]
        cur = cur @ R.transpose(1, 2) + t.unsqueeze(1)
        R_acc, t_acc = R @ R_acc, (R @ t_acc.unsqueeze(-1)).squeeze(-1) + t
    trans = (R_acc @ c0.unsqueeze(-1)).squeeze(-1) + t_acc - c0
    return torch.cat([matrix_to_euler(R_acc), trans], -1)


def solve_terms(src: torch.Tensor, target) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """The (J, r, dist) of ``plane_terms`` alone (same values), without the encoder features."""
    q, n = correspondences(src, target)
    p = src - src.mean(1, keepdim=True)
    d = q - src
    r = (d * n).sum(-1)
    return torch.cat([torch.cross(p, n, dim=-1), n], -1), r, d.norm(dim=-1)


@torch.no_grad()
def icp_step_joint(src: torch.Tensor, targets: list, weights: torch.Tensor, iterations: int = 3,
                   firsts: list | None = None) -> list[torch.Tensor]:
    """``icp_step`` of one (B, N, 3) source against E targets at once: the E x B alignments are
    one batch of (E B, 6, 6) systems per iteration (one solve, one motion update), only the
    correspondences are found per target. Returns E (B, 6) steps, each what ``icp_step(src,
    targets[e], weights, iterations, firsts[e])`` returns (to float rounding: tested to 1e-6).
    ``firsts``: each target's (J, r, dist) of ``plane_terms`` at ``src``."""
    E, B = len(targets), len(src)
    cur = src.repeat(E, 1, 1) if E > 1 else src
    w = weights.repeat(E, 1) if E > 1 else weights
    c0 = cur.mean(1)
    R_acc = t_acc = None
    for k in range(iterations):
        if k == 0 and firsts is not None:
            parts = firsts
        else:
            with _mark("plane_terms"):
                parts = [solve_terms(cur[e * B:(e + 1) * B], tgt) for e, tgt in enumerate(targets)]
        J, r, dist = (torch.cat(x) for x in zip(*parts)) if E > 1 else parts[0]
        with _mark("solve"):
            x = gauss_newton_step(J, r, w * robust_weights(dist))
        R = euler_to_matrix(x[:, :3])
        c = cur.mean(1)
        t = c - (R @ c.unsqueeze(-1)).squeeze(-1) + x[:, 3:]
        if k + 1 < iterations:
            cur = cur @ R.transpose(1, 2) + t.unsqueeze(1)
        if R_acc is None:
            R_acc, t_acc = R, t
        else:
            R_acc, t_acc = R @ R_acc, (R @ t_acc.unsqueeze(-1)).squeeze(-1) + t
    if R_acc is None:
        return [torch.zeros(B, 6, dtype=src.dtype, device=src.device) for _ in targets]
    trans = (R_acc @ c0.unsqueeze(-1)).squeeze(-1) + t_acc - c0
    return list(torch.cat([matrix_to_euler(R_acc), trans], -1).split(B))


def gn_features(step: torch.Tensor) -> torch.Tensor:
    """(B, 6) Gauss-Newton step -> (B, 12) policy inputs: linear (x ``STEP_LINEAR``) and log-like
    (asinh(x / ``STEP_ASINH``)), because the action classes are log-spaced (0.00066 ... 0.054)."""
    return torch.cat([STEP_LINEAR * step, torch.asinh(step / STEP_ASINH)], -1)
