"""Rigid 6-DoF updates in compiled loops (numba), shared by the agent's kernel and the compiled ICP:
the Euler rotation of a step and the 6x6 Cholesky solve of a point-to-plane system."""

from __future__ import annotations

import math

import numpy as np
from numba import njit

__all__ = ["fill_rotation_zyx", "cholesky_solve6"]


@njit(cache=True)
def fill_rotation_zyx(ax, ay, az, R):
    """R[:3, :3] = Rz(az) Ry(ay) Rx(ax): extrinsic x-y-z Euler angles (the agent's actions,
    ``agent.actions.euler_to_matrix``; Open3D's ``TransformVector6dToMatrix4d`` for ICP). Computed
    in the angles' precision, stored in R's dtype."""
    cx, sx, cy, sy, cz, sz = math.cos(ax), math.sin(ax), math.cos(ay), math.sin(ay), math.cos(az), math.sin(az)
    R[0, 0] = cz * cy
    R[0, 1] = cz * sy * sx - sz * cx
    R[0, 2] = cz * sy * cx + sz * sx
    R[1, 0] = sz * cy
    R[1, 1] = sz * sy * sx + cz * cx
    R[1, 2] = sz * sy * cx - cz * sx
    R[2, 0] = -sy
    R[2, 1] = cy * sx
    R[2, 2] = cy * cx


@njit(cache=True)
def cholesky_solve6(H, g, x, floor):
    """x = H^-1 g for a symmetric 6x6 H (its lower triangle is read) by Cholesky, in float64;
    ``x`` is written in its own dtype, and the back substitution reads it back in that dtype.
    A pivot below ``floor`` is raised to it when ``floor`` > 0; with ``floor`` = 0 a pivot <= 0
    stops the solve. Returns det H (the pivots' product), 0 when stopped."""
    L = np.zeros((6, 6))
    det = 1.0
    for a in range(6):
        for b in range(a + 1):
            v = H[a, b]
            for k in range(b):
                v -= L[a, k] * L[b, k]
            if a == b:
                if floor > 0:
                    v = max(v, floor)
                elif v <= 0.0:
                    return 0.0
                det *= v
                L[a, b] = math.sqrt(v)
            else:
                L[a, b] = v / L[b, b]
    y = np.zeros(6)
    for a in range(6):
        v = g[a]
        for k in range(a):
            v -= L[a, k] * y[k]
        y[a] = v / L[a, a]
    for a in range(5, -1, -1):
        v = y[a]
        for k in range(a + 1, 6):
            v -= L[k, a] * x[k]
        x[a] = v / L[a, a]
    return det
