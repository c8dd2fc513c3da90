"""Table, floor, back wall and clutter around the objects: rendered, never in the GT."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from trackagent.data.synth.layout import place_footprint, rot_z
from trackagent.geometry import make_transform

__all__ = ["BackgroundConfig"]


@dataclass(frozen=True)
class BackgroundConfig:
    """Table, floor, back wall and clutter around the objects (all rendered, none in GT)."""

    clutter: tuple[int, int] = (2, 5)
    """Number of clutter primitives (boxes / cylinders), inclusive range."""
    clutter_size_m: tuple[float, float] = (0.03, 0.12)
    """Footprint side / diameter of a clutter primitive, metres."""
    clutter_height_m: tuple[float, float] = (0.02, 0.15)
    """Height of a clutter primitive, metres."""
    clutter_ring_m: float = 0.25
    """Clutter lies within this distance beyond the objects' region, metres."""
    table_size_m: tuple[float, float, float, float] = (1.0, 1.8, 0.7, 1.1)
    """Table top length range and width range (min_l, max_l, min_w, max_w), metres."""
    table_height_m: float = 0.74
    """Table top above the floor, metres."""
    wall_prob: float = 0.7
    """Probability of a back wall behind the objects (seen from the cameras)."""
    wall_distance_m: tuple[float, float] = (0.5, 1.2)
    """Distance of the back wall from the objects' centre, metres."""
    margin_m: float = 0.005
    """Minimum gap between footprints on the table, metres."""


@dataclass(frozen=True, eq=False)
class Part:
    """A background primitive: a unit mesh under an affine ``world_from_part`` (scaled)."""

    key: str
    world_from_part: np.ndarray
    occluder: bool
    """False when it cannot hide an object: support planes seen from above, a wall behind."""


def unit_meshes() -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """Unit primitives: box and cylinder with base at z = 0 (1 x 1 x 1), quad in z = 0."""
    import trimesh  # local: trimesh (~0.3 s to import) only for mesh I/O

    box = trimesh.creation.box(extents=(1.0, 1.0, 1.0))
    cyl = trimesh.creation.cylinder(radius=0.5, height=1.0, sections=24)
    quad_v = np.array([[-0.5, -0.5, 0.0], [0.5, -0.5, 0.0], [0.5, 0.5, 0.0], [-0.5, 0.5, 0.0]])
    lift = np.array([0.0, 0.0, 0.5])
    return {
        "prim:box": (np.asarray(box.vertices) + lift, np.asarray(box.faces)),
        "prim:cylinder": (np.asarray(cyl.vertices) + lift, np.asarray(cyl.faces)),
        "prim:quad": (quad_v, np.array([[0, 1, 2], [0, 2, 3]])),
    }


def _affine(R: np.ndarray, t: np.ndarray, scale: Sequence[float]) -> np.ndarray:
    T = make_transform(R, t)
    T[:3, :3] = T[:3, :3] * np.asarray(scale, dtype=np.float64)[None, :]
    return T


def make_background(rng: np.random.Generator, cfg: BackgroundConfig, obstacles: list[np.ndarray],
                cam_xy: np.ndarray) -> list[Part]:
    """Floor, table, clutter and an optional back wall, in the table frame (z up, top z = 0).

    ``obstacles``: footprints (M, 2) of the objects; ``cam_xy`` (N, 2) camera positions
    projected on the table (the wall goes behind the objects, away from every camera).
    """
    pts = np.concatenate(obstacles)
    centre = 0.5 * (pts.min(0) + pts.max(0))
    r_obj = float(np.linalg.norm(pts - centre, axis=1).max())
    floor = Part("prim:quad", _affine(np.eye(3), [0, 0, -cfg.table_height_m], (20.0, 20.0, 1.0)), False)
    parts: list[Part] = []

    l0, l1, w0, w1 = cfg.table_size_m
    size = np.maximum([rng.uniform(l0, l1), rng.uniform(w0, w1)], 2 * r_obj + 0.1)
    R_tab = rot_z(rng.uniform(-np.pi, np.pi))
    slack = np.maximum(size / 2 - r_obj - 0.05, 0.0)
    t_centre = centre + R_tab[:2, :2] @ (rng.uniform(-1, 1, 2) * slack)
    parts.append(Part("prim:quad", _affine(R_tab, [*t_centre, 0.0], (*size, 1.0)), False))

    def on_table(poly: np.ndarray) -> bool:
        return bool(np.all(np.abs((poly - t_centre) @ R_tab[:2, :2]) < size / 2))

    placed = list(obstacles)
    square = np.array([[-0.5, -0.5], [0.5, -0.5], [0.5, 0.5], [-0.5, 0.5]])
    angles = np.linspace(0, 2 * np.pi, 16, endpoint=False)
    circle = 0.5 * np.stack([np.cos(angles), np.sin(angles)], 1)
    for _ in range(int(rng.integers(cfg.clutter[0], cfg.clutter[1] + 1))):
        is_box = rng.random() < 0.5
        sx, sy = rng.uniform(*cfg.clutter_size_m, size=2)
        sy = sy if is_box else sx
        h = rng.uniform(*cfg.clutter_height_m)
        fp = square * [sx, sy] if is_box else circle * sx
        spot = place_footprint(rng, fp, placed, centre, r_obj + cfg.clutter_ring_m, 2 * cfg.margin_m, inside=on_table)
        if spot is not None:
            yaw, xy, poly = spot
            placed.append(poly)
            parts.append(Part("prim:box" if is_box else "prim:cylinder",
                               _affine(rot_z(yaw), [*xy, 0.0], (sx, sy, h)), True))

    toward = cam_xy.mean(0) - centre if len(cam_xy) else np.zeros(2)
    if rng.random() < cfg.wall_prob and np.linalg.norm(toward) > 1e-6:
        a = toward / np.linalg.norm(toward)
        dist = max(rng.uniform(*cfg.wall_distance_m), r_obj + 0.1)
        if np.all((cam_xy - centre) @ a > -dist + 0.3):  # every camera well in front of it
            R = np.stack([[-a[1], a[0], 0.0], [0.0, 0.0, 1.0], [a[0], a[1], 0.0]], axis=1)
            height = 2.5
            origin = [*(centre - dist * a), -cfg.table_height_m + height / 2]
            # Every object is on the cameras' side of the wall plane: it can never hide one.
            parts.append(Part("prim:quad", _affine(R, origin, (4.0, height, 1.0)), False))
    return parts + [floor]  # drawn last: mostly hidden, so early depth test rejects it
