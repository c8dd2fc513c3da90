"""The agent's object-centric space, shared by tracking and training.

Every object gets a normalised model frame: origin at its bounding-box centre, unit = half
its diameter (``norm_from_model``). The observed segment is moved into that frame by the
frame's start estimate; the accumulated step transform ``A`` (B, 4, 4) moves it further, and
the refined pose is ``cam_from_model = est0 · N⁻¹ · A⁻¹ · N``.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from typing import Sequence

import numpy as np
import torch

from trackagent.agent.geo import GRID_EXTENT, GridTarget, surface_grid
from trackagent.agent.symmetry import (
    closest_symmetric_pose,
    symmetry_axis,
    symmetry_transforms,
)
from trackagent.data.objects import ObjectModel, model_point_normals
from trackagent.data.paths import cache_root
from trackagent.files import cached_arrays

__all__ = ["norm_from_model", "ObjectBank", "apply_transform", "to_normalised", "refined_pose", "clouds"]


def norm_from_model(model: ObjectModel) -> np.ndarray:
    """(4, 4) similarity: model frame (metres) -> normalised model frame."""
    s = 2.0 / model.diameter
    N = np.eye(4)
    N[:3, :3] *= s
    N[:3, 3] = -s * model.center
    return N


@dataclass(frozen=True, eq=False)
class ObjectEntry:
    norm: np.ndarray
    """(4, 4) norm_from_model."""
    points: np.ndarray
    """(M, 3) model points in the normalised frame (fixed subsample: O_t)."""
    symmetries: np.ndarray
    """(S, 4, 4) model-frame symmetry transforms (identity first)."""
    normals: np.ndarray
    """(M, 3) unit surface normals of ``points`` (from the mesh)."""
    axis: np.ndarray | None
    """(3,) model-frame axis of a continuous shape symmetry (through ``centre``), or None."""
    centre: np.ndarray
    """(3,) bounding-box centre, model frame, metres."""
    check_points: np.ndarray
    """(K, 3) model points (metres) that pick the closest symmetric ground-truth variant."""

    def target_pose(self, cam_from_model_gt: np.ndarray, cam_from_model_est: np.ndarray) -> np.ndarray:
        """The ground-truth variant the expert steers to: closest to the estimate among the
        discrete symmetries, turned about the continuous axis to match the estimate."""
        return closest_symmetric_pose(cam_from_model_gt, cam_from_model_est, self.symmetries, self.check_points,
                                      self.axis, self.centre)

    @functools.cached_property
    def points_normals(self) -> np.ndarray:
        """(M, 6) O_t as the network takes it: points and normals (built once per object)."""
        return np.concatenate([self.points, self.normals], 1)


_GRIDS: dict[tuple, np.ndarray] = {}
"""Surface grids by (object id, name, vertex count, resolution): built once per process,
shared by every updater and trainer."""


def _model_grid(model: ObjectModel, resolution: int) -> np.ndarray:
    """The object's surface grid, kept on disk under ``cache_root()/grids`` (keyed by the
    normalised points, normals, resolution and extent): a 96^3 grid took 2.3 s to build for
    one YCB-V object (13.7 s for a synthetic scene's five on this 2-core machine, paid by every
    `track` start), 24 ms to read back (10.6 MB per object)."""
    key = (model.obj_id, model.name, len(model.vertices), resolution)
    if key not in _GRIDS:
        N = norm_from_model(model)
        pts = model.points @ N[:3, :3].T + N[:3, 3]
        normals = model_point_normals(model)
        content = (f"surface grid {resolution} {GRID_EXTENT} ".encode()
                   + np.ascontiguousarray(pts, np.float64).tobytes() + np.ascontiguousarray(normals, np.float64).tobytes())
        _GRIDS[key] = cached_arrays(cache_root() / "grids", content,
                                    lambda: {"grid": surface_grid(pts, normals, resolution)})["grid"]
    return _GRIDS[key]


class ObjectBank:
    """Per-object constants of the agent (normalisation, O_t samples, symmetries, surface
    grids), cached."""

    def __init__(self, target_points: int, grid_resolution: int = 0, flat_grids: bool = False):
        self.target_points = target_points
        self.grid_resolution = grid_resolution
        self.flat_grids = flat_grids
        """Also keep the grids as one contiguous float32 table (``GridTarget.flat``): faster
        lookups, twice the memory of the float16 grids (21 MB per object at 96^3)."""
        self._flat: torch.Tensor | None = None
        self._entries: dict[int, ObjectEntry] = {}
        self._grids: list[np.ndarray] = []
        self._slots: dict[int, int] = {}
        self._stack: torch.Tensor | None = None

    def grid_target(self, models: Sequence[ObjectModel], device: torch.device | str = "cpu") -> GridTarget | None:
        """The dense O_t of ``models`` (one per batch row) as surface grids, or None when the
        bank has no grid resolution."""
        if not self.grid_resolution:
            return None
        for m in models:
            if m.obj_id not in self._slots:
                self._slots[m.obj_id] = len(self._grids)
                self._grids.append(_model_grid(m, self.grid_resolution))
                self._stack = None
        slots = torch.as_tensor([self._slots[m.obj_id] for m in models], dtype=torch.long, device=device)
        return self.grid_of_slots(slots)

    def grid_of_slots(self, slots: torch.Tensor) -> GridTarget:
        """The surface grids of objects already in the bank, by their (B,) slots (as stored
        with replayed transitions)."""
        if self._stack is None or self._stack.device != slots.device:
            self._stack = torch.as_tensor(np.stack(self._grids), device=slots.device)
            self._flat = (self._stack.reshape(-1, self._stack.shape[-1]).float().contiguous()
                          if self.flat_grids else None)
        return GridTarget(self._stack, slots, self._flat)

    def get(self, model: ObjectModel) -> ObjectEntry:
        e = self._entries.get(model.obj_id)
        if e is None:
            N = norm_from_model(model)
            rng = np.random.default_rng(model.obj_id)
            idx = rng.choice(len(model.points), self.target_points, replace=len(model.points) < self.target_points)
            pts = model.points[idx] @ N[:3, :3].T + N[:3, 3]
            normals = model_point_normals(model)[idx]  # N is a scaling: normals do not change
            e = ObjectEntry(N, pts.astype(np.float32), symmetry_transforms(model), normals.astype(np.float32),
                            symmetry_axis(model), model.center, model.points[::8])
            self._entries[model.obj_id] = e
        return e


def apply_transform(T: torch.Tensor, pts: torch.Tensor) -> torch.Tensor:
    """(B, 4, 4) transforms applied to (B, N, 3) points."""
    return pts @ T[:, :3, :3].transpose(1, 2) + T[:, None, :3, 3]


def to_normalised(norm: np.ndarray, cam_from_model: np.ndarray, pts_in_cam: np.ndarray) -> np.ndarray:
    """(N, 3) camera points -> normalised model frame under the pose ``cam_from_model``."""
    R, t = cam_from_model[:3, :3], cam_from_model[:3, 3]
    pts_in_model = (pts_in_cam - t) @ R
    return pts_in_model @ norm[:3, :3].T + norm[:3, 3]


def refined_pose(est0: np.ndarray, norm: np.ndarray, A: np.ndarray) -> np.ndarray:
    """cam_from_model after the accumulated step ``A`` (4, 4) of the normalised frame."""
    return est0 @ np.linalg.inv(norm) @ np.linalg.inv(A) @ norm


def _resample(pts: np.ndarray, n: int, rng: np.random.Generator) -> np.ndarray:
    return pts if len(pts) == n else pts[rng.choice(len(pts), n, replace=len(pts) < n)]


def clouds(entry: ObjectEntry, est: np.ndarray, segment: np.ndarray, prev_segment: np.ndarray | None,
           source_points: int, rng: np.random.Generator, dense_points: int = 0,
           prev_dense: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """The agent's inputs for one object under the start pose ``est`` (4, 4): P_t
    (source_points, 3) and P_{t-1}, in the normalised model frame.

    P_{t-1} is a (source_points, 3) resample of ``prev_segment`` (the network estimates its
    normals from its neighbourhoods, so it must not hold repeated points beyond what the
    segment itself repeats); with ``dense_points`` (``AgentConfig.dense_prev``) it is
    (dense_points, 6): ``prev_dense``, the previous frame's points with pixel-grid normals,
    resampled. Without a previous segment (after a (re)init) it is the model's own points
    (with their mesh normals when dense): registration against O_t."""
    src = to_normalised(entry.norm, est, _resample(segment, source_points, rng))
    if dense_points:
        if prev_dense is None or not len(prev_dense):
            pn = entry.points_normals
            return src, pn[:dense_points] if len(pn) >= dense_points else _resample(pn, dense_points, rng)
        pn = _resample(prev_dense, dense_points, rng)
        normals = pn[:, 3:] @ est[:3, :3] @ entry.norm[:3, :3].T  # camera -> model -> normalised (a rotation x scale)
        normals /= np.maximum(np.linalg.norm(normals, axis=1, keepdims=True), 1e-12)
        return src, np.concatenate([to_normalised(entry.norm, est, pn[:, :3]), normals], 1)
    if prev_segment is None or not len(prev_segment):
        pts = entry.points
        return src, pts[:source_points] if len(pts) >= source_points else _resample(pts, source_points, rng)
    return src, to_normalised(entry.norm, est, _resample(prev_segment, source_points, rng))
