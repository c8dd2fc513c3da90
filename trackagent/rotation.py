"""Rotations in compiled loops (numba), shared by the agent's kernel and the compiled ICP."""

from __future__ import annotations

import math

from numba import njit

__all__ = ["fill_rotation_zyx"]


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
