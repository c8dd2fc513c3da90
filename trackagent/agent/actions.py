"""Discrete actions of the agent, their application and the expert.

The action space is ReAgent's (Bauer, Patten, Vincze, CVPR 2021) as used by TrackAgent: per
axis one rotation and one translation choice among 11 classes, ``-STEPS[::-1] | 0 | STEPS``.
Rotation steps are radians (Euler angles about the normalised model frame's axes, extrinsic
x-y-z), translation steps are in normalised units (model half-diameter). A step rotates the
source cloud about its centroid and then translates it; steps accumulate over the
iterations of a frame into one transform of the normalised model frame.
"""

from __future__ import annotations

import numpy as np
import torch

__all__ = ["STEPS", "STEP_VALUES", "N_CLASSES", "ZERO_CLASS", "values_of", "euler_to_matrix",
           "matrix_to_euler", "step_transform", "motion_transform", "largest_step_classes", "expert_classes", "expected_step_size"]

STEPS = (0.00066, 0.002, 0.006, 0.018, 0.054)
"""Step sizes of ReAgent / TrackAgent (radians or normalised units)."""
STEP_VALUES = np.array([-s for s in STEPS[::-1]] + [0.0] + list(STEPS))
"""(11,) signed value of each action class, ascending; class 5 is "no move"."""
N_CLASSES = len(STEP_VALUES)
ZERO_CLASS = len(STEPS)


_VALUES: dict[str, torch.Tensor] = {}


def values_of(classes: torch.Tensor) -> torch.Tensor:
    """(..., 3) class indices -> (..., 3) signed step values."""
    key = str(classes.device)
    if key not in _VALUES:
        _VALUES[key] = torch.as_tensor(STEP_VALUES, dtype=torch.float32, device=classes.device)
    return _VALUES[key][classes]


def _elementary() -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """(3, 3, 3) constant, sine and cosine parts of the rotations about x, y and z:
    R_axis(θ) = E[axis] + sin θ · S[axis] + cos θ · C[axis]."""
    E, S, C = torch.zeros(3, 3, 3), torch.zeros(3, 3, 3), torch.zeros(3, 3, 3)
    for axis in range(3):
        i, j = [k for k in range(3) if k != axis]
        E[axis, axis, axis] = C[axis, i, i] = C[axis, j, j] = 1.0
        sign = 1.0 if axis != 1 else -1.0
        S[axis, i, j], S[axis, j, i] = -sign, sign
    return E, S, C


_ELEMENTARY: dict[tuple, tuple] = {}


def euler_to_matrix(angles: torch.Tensor) -> torch.Tensor:
    """(B, 3) extrinsic x-y-z Euler angles -> (B, 3, 3) rotations R = Rz Ry Rx. Built as
    three elementary rotations and two batched matmuls: ~10 torch ops instead of ~35 for the
    expanded formula (the same values; this runs 40 times per tracked frame)."""
    key = (angles.dtype, str(angles.device))
    if key not in _ELEMENTARY:
        _ELEMENTARY[key] = tuple(x.to(angles.dtype).to(angles.device) for x in _elementary())
    E, S, C = _ELEMENTARY[key]
    shape = (*angles.shape, 1, 1)
    Rs = torch.addcmul(torch.addcmul(E, angles.sin().view(shape), S), angles.cos().view(shape), C)
    return Rs[:, 2] @ Rs[:, 1] @ Rs[:, 0]


def matrix_to_euler(R: torch.Tensor) -> torch.Tensor:
    """(B, 3, 3) rotations -> (B, 3) extrinsic x-y-z Euler angles (inverse of euler_to_matrix)."""
    b = torch.asin((-R[:, 2, 0]).clamp(-1.0, 1.0))
    a = torch.atan2(R[:, 2, 1], R[:, 2, 2])
    c = torch.atan2(R[:, 1, 0], R[:, 0, 0])
    return torch.stack([a, b, c], -1)


def step_transform(rot_classes: torch.Tensor, trans_classes: torch.Tensor,
                   centroid: torch.Tensor) -> torch.Tensor:
    """(B, 4, 4) transform of one step: rotate about ``centroid`` (B, 3), then translate."""
    return motion_transform(values_of(rot_classes), values_of(trans_classes), centroid)


def motion_transform(angles: torch.Tensor, t: torch.Tensor, centroid: torch.Tensor) -> torch.Tensor:
    """(B, 4, 4) transform of a step given by its values, not classes: (B, 3) Euler angles
    (rad) about ``centroid`` (B, 3), then the (B, 3) translation (normalised units)."""
    R = euler_to_matrix(angles)
    S = torch.eye(4, dtype=R.dtype, device=R.device).repeat(len(R), 1, 1)
    S[:, :3, :3] = R
    S[:, :3, 3] = centroid - (R @ centroid.unsqueeze(-1)).squeeze(-1) + t
    return S


def largest_step_classes(v: torch.Tensor) -> torch.Tensor:
    """(B, 3) residuals -> (B, 3) classes of the largest step not exceeding |v|, signed."""
    steps = torch.as_tensor(STEPS, dtype=v.dtype, device=v.device)
    k = (v.abs().unsqueeze(-1) >= steps).sum(-1)  # 0 = no step fits
    return torch.where(v >= 0, ZERO_CLASS + k, ZERO_CLASS - k)


_largest_step_classes = largest_step_classes  # the name older callers import


def expert_classes(residual: torch.Tensor, centroid: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Expert actions from the (B, 4, 4) residual D that maps the current source onto its
    ground-truth placement (both in the normalised model frame), for a step about
    ``centroid`` (B, 3). Returns (rotation classes, translation classes), each (B, 3) long."""
    R = residual[:, :3, :3]
    t = residual[:, :3, 3]
    rot = matrix_to_euler(R)
    trans = (R @ centroid.unsqueeze(-1)).squeeze(-1) + t - centroid
    return largest_step_classes(rot), largest_step_classes(trans)


def expected_step_size(rot_probs: torch.Tensor, trans_probs: torch.Tensor) -> torch.Tensor:
    """The agent's predicted step size: expected |step| under the (B, 3, 11) action
    distributions, summed over the six axes; (B,). Near 0 once the agent sees alignment."""
    mags = torch.as_tensor(np.abs(STEP_VALUES), dtype=rot_probs.dtype, device=rot_probs.device)
    return (rot_probs * mags).sum((-1, -2)) + (trans_probs * mags).sum((-1, -2))
