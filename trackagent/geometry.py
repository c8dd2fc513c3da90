"""SE(3) helpers, back-projection, projection, point sampling and intrinsics scaling.

Conventions (DESIGN.md): metres, radians, OpenCV camera (x right, y down, z forward),
4x4 homogeneous transforms named ``target_from_source``.
"""

from __future__ import annotations

import numpy as np

__all__ = [
    "make_transform",
    "invert_transform",
    "transform_points",
    "rotation_from_axis_angle",
    "rotation_angle",
    "perturb_transform",
    "random_rotation",
    "depth_to_points",
    "depth_normals",
    "depth_points_normals",
    "project_points",
    "sample_points",
    "scale_intrinsics",
]


def make_transform(R: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Build a 4x4 transform from a (3, 3) rotation and a (3,) translation."""
    T = np.eye(4)
    T[:3, :3] = np.asarray(R, dtype=np.float64).reshape(3, 3)
    T[:3, 3] = np.asarray(t, dtype=np.float64).reshape(3)
    return T


def invert_transform(T: np.ndarray) -> np.ndarray:
    """Inverse of a rigid (4, 4) transform, without a general matrix inverse."""
    R, t = T[:3, :3], T[:3, 3]
    out = np.eye(4)
    out[:3, :3] = R.T
    out[:3, 3] = -R.T @ t
    return out


def transform_points(T: np.ndarray, pts: np.ndarray) -> np.ndarray:
    """Apply a (4, 4) transform to (N, 3) points; returns (N, 3)."""
    pts = np.asarray(pts)
    return pts @ T[:3, :3].T + T[:3, 3]


def rotation_from_axis_angle(rotvec: np.ndarray) -> np.ndarray:
    """(3,) axis-angle vector (radians) -> (3, 3) rotation matrix."""
    from scipy.spatial.transform import Rotation  # local: scipy.spatial costs ~1 s to import; every command imports this module

    return Rotation.from_rotvec(np.asarray(rotvec, dtype=np.float64)).as_matrix()


def rotation_angle(R: np.ndarray) -> float:
    """Geodesic angle (radians) of a (3, 3) rotation."""
    c = (np.trace(R) - 1.0) / 2.0
    return float(np.arccos(np.clip(c, -1.0, 1.0)))


def random_rotation(rng: np.random.Generator, angle: float) -> np.ndarray:
    """A rotation by exactly ``angle`` radians about a uniformly random axis."""
    axis = rng.normal(size=3)
    axis /= np.linalg.norm(axis) + 1e-12
    return rotation_from_axis_angle(axis * angle)


def perturb_transform(
    T: np.ndarray, rot_deg: float, trans_m: float, rng: np.random.Generator
) -> np.ndarray:
    """Perturb a cam_from_model pose by a rotation of ``rot_deg`` about the model origin
    (random axis) and a translation of ``trans_m`` metres (random direction).

    Used for ``--init-noise`` and for robustness tests.
    """
    out = T.copy()
    out[:3, :3] = T[:3, :3] @ random_rotation(rng, np.deg2rad(rot_deg))
    d = rng.normal(size=3)
    d /= np.linalg.norm(d) + 1e-12
    out[:3, 3] = T[:3, 3] + d * trans_m
    return out


def depth_to_points(depth: np.ndarray, K: np.ndarray, mask: np.ndarray | None = None,
                    origin: tuple[int, int] = (0, 0)) -> np.ndarray:
    """Back-project valid pixels of a (H, W) depth image (metres) into (N, 3) camera points.

    Pixels with zero, negative or non-finite depth are skipped; ``mask`` (H, W) bool
    restricts the pixels further. Pixel centres are at integer coordinates (OpenCV).
    ``origin``: (u0, v0) of ``depth`` 's top-left pixel when it is a crop of the image ``K``
    belongs to (``image[v0:, u0:]``): the same points, in the same (row-major) order, as the
    whole image with the crop's mask.
    """
    valid = np.isfinite(depth) & (depth > 0)
    if mask is not None:
        valid &= mask
    v, u = np.nonzero(valid)
    z = depth[v, u].astype(np.float64)
    if origin != (0, 0):
        u, v = u + origin[0], v + origin[1]
    x = (u - K[0, 2]) * z / K[0, 0]
    y = (v - K[1, 2]) * z / K[1, 1]
    return np.stack([x, y, z], axis=1)


def depth_normals(depth: np.ndarray, K: np.ndarray, max_jump: float = 0.02) -> np.ndarray:
    """(H, W, 3) unit surface normals of a depth image from its pixel grid: the cross product of
    the back-projected neighbours' differences along the row and the column (central where both
    neighbours are valid, else one-sided), oriented towards the camera. Zero where a pixel has
    no valid neighbour in a direction, or its neighbours lie more than ``max_jump`` metres from
    it in depth (a silhouette: no surface to take a tangent of)."""
    z = np.where(np.isfinite(depth) & (depth > 0), depth, 0.0).astype(np.float64)
    h, w = z.shape
    u, v = np.meshgrid(np.arange(w, dtype=np.float64), np.arange(h, dtype=np.float64))
    P = np.stack([(u - K[0, 2]) * z / K[0, 0], (v - K[1, 2]) * z / K[1, 1], z], -1)
    ok = z > 0

    def tangent(axis: int) -> np.ndarray:
        fwd, bwd = np.zeros_like(P), np.zeros_like(P)
        okf, okb = np.zeros_like(ok), np.zeros_like(ok)
        sl = [slice(None)] * 2
        a, b = list(sl), list(sl)
        a[axis], b[axis] = slice(0, -1), slice(1, None)
        a, b = tuple(a), tuple(b)
        fwd[a] = P[b] - P[a]
        okf[a] = ok[a] & ok[b] & (np.abs(z[b] - z[a]) <= max_jump)
        bwd[b] = P[b] - P[a]
        okb[b] = okf[a]
        both = okf & okb
        t = np.where(both[..., None], 0.5 * (fwd + bwd), np.where(okf[..., None], fwd, bwd))
        return t, okf | okb

    tu, ok_u = tangent(1)
    tv, ok_v = tangent(0)
    n = np.cross(tu, tv)
    norm = np.linalg.norm(n, axis=-1, keepdims=True)
    good = ok & ok_u & ok_v & (norm[..., 0] > 0)
    n = np.where(good[..., None], n / np.where(norm > 0, norm, 1.0), 0.0)
    flip = (n * P).sum(-1) > 0  # face the camera: the normal points against the viewing ray
    n[flip] *= -1
    return n


def depth_points_normals(depth: np.ndarray, K: np.ndarray, mask: np.ndarray, max_jump: float = 0.02) -> np.ndarray:
    """(N, 6) camera points and pixel-grid normals (``depth_normals``) of the pixels of ``mask``
    with valid depth and a valid normal; the normals are computed over the mask's bounding box
    grown by one pixel only."""
    v, u = np.nonzero(mask)
    if not len(v):
        return np.zeros((0, 6))
    v0, v1 = max(v.min() - 1, 0), min(v.max() + 2, depth.shape[0])
    u0, u1 = max(u.min() - 1, 0), min(u.max() + 2, depth.shape[1])
    Kc = np.array(K, dtype=np.float64)
    Kc[0, 2] -= u0
    Kc[1, 2] -= v0
    crop = depth[v0:v1, u0:u1]
    n = depth_normals(crop, Kc, max_jump)
    keep = mask[v0:v1, u0:u1] & (np.abs(n).sum(-1) > 0)
    return np.concatenate([depth_to_points(crop, Kc, keep), n[keep]], 1)


def project_points(pts_in_cam: np.ndarray, K: np.ndarray) -> np.ndarray:
    """Project (N, 3) camera points to (N, 2) pixel coordinates (u, v)."""
    z = pts_in_cam[:, 2:3]
    uv = pts_in_cam[:, :2] / np.where(np.abs(z) < 1e-12, 1e-12, z)
    return uv * np.array([K[0, 0], K[1, 1]]) + np.array([K[0, 2], K[1, 2]])


def sample_points(pts: np.ndarray, n: int, rng: np.random.Generator) -> np.ndarray:
    """Sample exactly ``n`` rows of (M, C) ``pts`` (without replacement when M >= n)."""
    m = len(pts)
    if m == 0:
        return np.zeros((0, 3))
    idx = rng.choice(m, size=n, replace=m < n)
    return pts[idx]


def scale_intrinsics(K: np.ndarray, src_size: tuple[int, int], dst_size: tuple[int, int]) -> np.ndarray:
    """(3, 3) intrinsics for an image resized from ``src_size`` to ``dst_size`` (w, h)
    pixels, keeping OpenCV's integer pixel centres: c' = (c + 0.5) s - 0.5."""
    sx, sy = dst_size[0] / src_size[0], dst_size[1] / src_size[1]
    K = np.asarray(K, dtype=np.float64)
    out = np.eye(3)
    out[0] = [K[0, 0] * sx, K[0, 1] * sx, (K[0, 2] + 0.5) * sx - 0.5]
    out[1] = [0.0, K[1, 1] * sy, (K[1, 2] + 0.5) * sy - 0.5]
    return out
