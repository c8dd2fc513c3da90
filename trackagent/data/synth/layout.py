"""Where things stand: stable resting poses of YCB-V objects, footprints, non-overlapping
placement on a table, and the support plane fitted under annotated objects."""

from __future__ import annotations

import functools
from collections.abc import Sequence

import numpy as np
from scipy.spatial import ConvexHull

from trackagent.data.objects import ycbv_object
from trackagent.geometry import make_transform

__all__ = ["fit_support_plane"]


def rot_z(angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


@functools.lru_cache(maxsize=64)
def hull_vertices(obj_id: int) -> np.ndarray:
    """(M, 3) convex-hull vertices of a YCB-V model, metres (cheap stand-in for the mesh)."""
    v = ycbv_object(obj_id).vertices
    return v[ConvexHull(v).vertices]


@functools.lru_cache(maxsize=64)
def _stable_rotations(obj_id: int) -> tuple[np.ndarray, np.ndarray]:
    """Stable resting rotations ``table_from_model`` (P, 3, 3) and their probabilities (P,).

    trimesh's quasi-static analysis on the convex hull snapped to a 3 mm grid (7x faster
    than on the full mesh); the centre of mass is the mesh's when it is watertight, else
    the hull's. Poses below 5 % probability are dropped. The caller re-seats the mesh so
    its lowest vertex touches the table.
    """
    import trimesh  # local: trimesh (~0.3 s to import) only for mesh I/O

    model = ycbv_object(obj_id)
    mesh = trimesh.Trimesh(model.vertices, model.faces, process=False)
    hull_pts = hull_vertices(obj_id)
    com = mesh.center_mass if mesh.is_watertight else trimesh.convex.convex_hull(hull_pts).center_mass
    snapped = np.unique(np.round(hull_pts / 0.003), axis=0) * 0.003
    transforms, probs = trimesh.poses.compute_stable_poses(trimesh.convex.convex_hull(snapped), center_mass=com)
    keep = probs >= 0.05
    if not keep.any():
        keep = probs >= probs.max()
    probs = probs[keep] / probs[keep].sum()
    return np.asarray(transforms)[keep, :3, :3], probs


def footprint_hull(pts_xy: np.ndarray) -> np.ndarray:
    """(M, 2) convex polygon (counter-clockwise) of (N, 2) points."""
    return pts_xy[ConvexHull(pts_xy).vertices]


def _overlap(a: np.ndarray, b: np.ndarray, margin: float) -> bool:
    """Do convex polygons (Na, 2) and (Nb, 2) come closer than ``margin`` (separating axes)?"""
    ca, cb = a.mean(0), b.mean(0)
    reach = np.linalg.norm(a - ca, axis=1).max() + np.linalg.norm(b - cb, axis=1).max() + margin
    if np.sum((ca - cb) ** 2) > reach ** 2:  # bounding circles apart
        return False
    for poly in (a, b):
        e = np.roll(poly, -1, axis=0) - poly
        n = np.stack([e[:, 1], -e[:, 0]], axis=1)
        n /= np.linalg.norm(n, axis=1, keepdims=True) + 1e-12
        pa, pb = a @ n.T, b @ n.T
        if np.any(pa.max(0) + margin < pb.min(0)) or np.any(pb.max(0) + margin < pa.min(0)):
            return False
    return True


def place_footprint(rng: np.random.Generator, footprint: np.ndarray, placed: list[np.ndarray], centre: np.ndarray,
           radius: float, margin: float, inside=None, tries: int = 200, grow: float = 0.0):
    """Rejection-sample a yaw and an xy position for ``footprint`` (M, 2, centred) in a disk
    of ``radius`` metres (growing by ``grow`` every 20 tries) around ``centre``, clear of
    ``placed`` polygons. Returns (yaw, xy, polygon) or None."""
    for k in range(tries):
        r = radius + grow * (k // 20)
        yaw = rng.uniform(-np.pi, np.pi)
        rho, phi = r * np.sqrt(rng.random()), rng.uniform(-np.pi, np.pi)
        xy = centre + rho * np.array([np.cos(phi), np.sin(phi)])
        poly = footprint @ rot_z(yaw)[:2, :2].T + xy
        if inside is not None and not inside(poly):
            continue
        if not any(_overlap(poly, p, margin) for p in placed):
            return yaw, xy, poly
    return None


def object_layout(rng: np.random.Generator, obj_ids: Sequence[int], margin: float) -> list[tuple[int, np.ndarray]]:
    """Stable, non-overlapping resting poses on the table: [(obj_id, world_from_model)]."""
    items = []
    for oid in obj_ids:
        rots, probs = _stable_rotations(oid)
        R = rots[rng.choice(len(rots), p=probs)]
        fp = footprint_hull((hull_vertices(oid) @ R.T)[:, :2])
        c = 0.5 * (fp.min(0) + fp.max(0))
        items.append((oid, R, fp - c, c))
    items.sort(key=lambda it: -np.ptp(it[2], axis=0).prod())  # largest footprint first
    placed, poses = [], {}
    for oid, R, fp, c in items:
        spot = place_footprint(rng, fp, placed, np.zeros(2), 0.06, margin, tries=600, grow=0.015)
        if spot is None:  # pragma: no cover - the disk grows to 0.5 m
            raise RuntimeError(f"could not place object {oid} without overlap (600 tries)")
        yaw, xy, poly = spot
        Rz = rot_z(yaw)
        t = np.append(xy, 0.0) - Rz @ np.append(c, 0.0)
        t[2] = -(ycbv_object(oid).vertices @ R[2]).min()  # the lowest vertex touches z = 0
        placed.append(poly)
        poses[oid] = make_transform(Rz @ R, t)
    return [(oid, poses[oid]) for oid in obj_ids]


def fit_support_plane(pts_per_object: Sequence[np.ndarray], up_hint: np.ndarray,
                      stack_gap_m: float = 0.02, contact_m: float = 0.003) -> np.ndarray:
    """``world_from_table`` (4, 4) of the plane the objects rest on (table z = 0, z up).

    ``pts_per_object``: per object (N_i, 3) world points (e.g. hull vertices); ``up_hint``
    (3,) rough world up. Objects whose lowest point is more than ``stack_gap_m`` above the
    lowest object are treated as stacked and ignored; the plane is fitted (SVD) through the
    contact points (within ``contact_m`` of each object's lowest point) and re-iterated with
    the new normal; a fit tilted > 20 deg from the hint or degenerate keeps the hint.
    """
    hint = np.asarray(up_hint, dtype=np.float64)
    hint /= np.linalg.norm(hint)
    up = hint
    for _ in range(3):
        lows = np.array([(p @ up).min() for p in pts_per_object])
        support = [i for i, h in enumerate(lows) if h <= lows.min() + stack_gap_m]
        contact = np.concatenate([pts_per_object[i][pts_per_object[i] @ up <= lows[i] + contact_m]
                                  for i in support])
        if len(contact) < 3:
            break
        _, s, vt = np.linalg.svd(contact - contact.mean(0), full_matrices=False)
        n = vt[2] * np.sign(vt[2] @ hint)
        if s[1] < 0.1 * s[0] or np.degrees(np.arccos(min(1.0, float(n @ hint)))) > 20:
            break  # collinear contacts or implausible tilt: keep the current normal
        up = n
    lows = np.array([(p @ up).min() for p in pts_per_object])
    height = float(np.median(lows[lows <= lows.min() + stack_gap_m]))
    centre = np.concatenate(pts_per_object).mean(0)
    origin = centre - (centre @ up - height) * up
    x = np.cross([0.0, 1.0, 0.0], up) if abs(up[0]) > 0.9 else np.array([1.0, 0.0, 0.0]) - up[0] * up
    x /= np.linalg.norm(x)
    return make_transform(np.stack([x, np.cross(up, x), up], axis=1), origin)
