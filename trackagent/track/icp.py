"""Baseline pose updater: point-to-plane ICP, frame-to-model (the ``icp`` and ``icp-open3d`` trackers).

Two engines run the same algorithm, Open3D's (Zhou, Park, Koltun, 2018)
``o3d.pipelines.registration.registration_icp`` with ``TransformationEstimationPointToPlane``:
``compiled`` (``trackagent.track.icp_kernel``: the model's points indexed once, every iteration
of a stage in one compiled call; the ``icp`` tracker) and ``open3d`` itself (the legacy
pipeline, as the tensor ICP is ~30x slower on this CPU; the ``icp-open3d`` tracker). Both take
the same model points, sampled by Open3D.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Sequence

import numpy as np

from trackagent.data.objects import ObjectModel
from trackagent.data.paths import cache_root
from trackagent.files import cached_arrays
from trackagent.geometry import invert_transform
from trackagent.runtime import interruptible
from trackagent.timing import section
from trackagent.track.tracing import IterationRecord
from trackagent.track.updater import UpdateRequest, UpdateResult

__all__ = ["ENGINES", "IcpConfig", "IcpUpdater"]

ENGINES = ("compiled", "open3d")
GRID_SPACING = 1.0
"""The compiled engine's model index: cells of one median point spacing (``nearest.surface_grid``;
2,048 model points: 0.5-0.8 s to build, ~9 MB). Its candidate lists are 3x shorter than at
the quality signals' 2 spacings, and a point-to-plane match then costs ~0.07 ms for 1,024
points (the k-d tree Open3D builds in every call: ~0.4 ms)."""


@dataclass(frozen=True)
class IcpConfig:
    """Point-to-plane ICP from the observed segment to the object model."""

    max_correspondence: tuple[float, ...] = (0.03, 0.015, 0.0075)
    """Coarse-to-fine correspondence distance per stage, metres."""
    iterations: int = 15
    """ICP iterations per stage."""
    model_points: int = 2048
    """Model surface points (with normals) used as the target."""
    min_fitness: float = 0.05
    """Below this inlier fraction a stage's result is rejected and the stage's input kept."""
    threads: int = 1
    """Open3D CPU threads (process-wide). 1 keeps ICP bitwise reproducible: Open3D's TBB
    reductions sum in a varying order with more threads, and on near-symmetric objects the
    tiny differences grow into different tracks."""
    trace_iterations: bool = False
    """Run one ICP iteration at a time and record the pose after each (for the viewer's
    iteration level; slower)."""
    engine: str = "compiled"
    """``compiled`` (``trackagent.track.icp_kernel``) or ``open3d`` (Open3D's own
    ``registration_icp``): the same algorithm; they differ by rounding."""

    def __post_init__(self):
        if self.engine not in ENGINES:
            raise ValueError(f"IcpConfig.engine must be one of {', '.join(ENGINES)}, not {self.engine!r}")

    def build(self, name: str = "icp") -> "IcpUpdater":
        """The updater these settings describe, recording its results as tracker ``name``."""
        return IcpUpdater(self, name)


class IcpUpdater:
    """Frame-to-model ICP: aligns each segment to its model, objects handled one by one."""

    points_per_segment = None  # ICP takes the loop's TrackerConfig.points_per_segment
    reports_step_size = False  # no step size: the loop resolves ``auto`` to its visibility part

    def __init__(self, config: IcpConfig | None = None, name: str = "icp"):
        self.config = config or IcpConfig()
        self.name = name
        self._targets: dict[int, object] = {}
        self._indexed: dict[int, tuple] = {}
        if self.config.engine == "open3d":
            import open3d as o3d  # local: open3d (~1 s to import) only for this engine and new models

            o3d.utility.set_max_threads(self.config.threads)

    def config_dict(self) -> dict:
        return asdict(self.config)

    def reset(self) -> None:
        """Nothing depends on the sequence (the model targets are per object)."""

    def _target(self, model: ObjectModel):
        import open3d as o3d  # local: open3d (~1 s to import) only for ICP

        tgt = self._targets.get(model.obj_id)
        if tgt is None:
            mesh = o3d.geometry.TriangleMesh(o3d.utility.Vector3dVector(model.vertices),
                                             o3d.utility.Vector3iVector(model.faces))
            mesh.compute_triangle_normals()
            o3d.utility.random.seed(model.obj_id)
            tgt = mesh.sample_points_uniformly(self.config.model_points, use_triangle_normal=True)
            self._targets[model.obj_id] = tgt
        return tgt

    def update(self, requests: Sequence[UpdateRequest]) -> list[UpdateResult]:
        return [self._update_one(r) for r in requests]

    def _index(self, model: ObjectModel) -> tuple:
        """The compiled engine's model: its ``SurfaceGrid`` and the normals in the grid's row order,
        as the kernel's arguments after the source, pose, radius and iterations. Built once per
        machine and model (0.5-0.8 s) and kept under ``cache_root()/icp``."""
        got = self._indexed.get(model.obj_id)
        if got is None:
            key = (f"icp index v1 {self.config.model_points} {GRID_SPACING} {model.obj_id} ".encode()
                   + np.ascontiguousarray(model.vertices, np.float64).tobytes()
                   + np.ascontiguousarray(model.faces, np.int64).tobytes())
            a = cached_arrays(cache_root() / "icp", key, lambda: self._index_arrays(model))
            got = (a["normals"], a["origin"], a["dims"], float(a["cell"]), a["starts"], a["rows"],
                   np.ascontiguousarray(a["points"][a["rows"]]), a["points"], a["gstarts"], a["gorigin"], a["gdims"],
                   float(a["gcell"]))
            self._indexed[model.obj_id] = got
        return got

    def _index_arrays(self, model: ObjectModel) -> dict[str, np.ndarray]:
        from trackagent.nearest import surface_grid  # local: scipy and numba (~1.5 s) only for a new model

        tgt = self._target(model)
        sg = surface_grid(np.asarray(tgt.points), spacing=GRID_SPACING)
        g = sg.grid
        return {"normals": np.ascontiguousarray(np.asarray(tgt.normals)[g.order]), "origin": sg.origin,
                "dims": sg.dims, "cell": np.float64(sg.cell), "starts": sg.starts, "rows": sg.rows,
                "points": g.points, "gstarts": g.starts, "gorigin": g.origin, "gdims": g.dims,
                "gcell": np.float64(g.cell)}

    def _register(self, src, model: ObjectModel, dist: float, model_from_cam: np.ndarray, iterations: int):
        """One ``registration_icp`` call of the configured engine: the transformation, fitness,
        inlier RMSE and the (N,) bool inliers."""
        if self.config.engine == "compiled":
            from trackagent.track.icp_kernel import icp_point_to_plane  # local: numba (~0.5 s) only here

            T, fitness, rmse, corr, _ = interruptible(icp_point_to_plane)(src, model_from_cam, dist, iterations,
                                                                          *self._index(model))
            return T, fitness, rmse, corr >= 0
        import open3d as o3d  # local: open3d (~1 s to import) only for ICP

        reg = o3d.pipelines.registration
        res = reg.registration_icp(src, self._target(model), dist, model_from_cam,
                                   reg.TransformationEstimationPointToPlane(),
                                   reg.ICPConvergenceCriteria(max_iteration=iterations))
        inliers = np.zeros(len(src.points), dtype=bool)
        inliers[np.asarray(res.correspondence_set)[:, 0]] = True
        return np.asarray(res.transformation), float(res.fitness), float(res.inlier_rmse), inliers

    def _update_one(self, req: UpdateRequest) -> UpdateResult:
        src = np.ascontiguousarray(req.segment, dtype=np.float64)
        if self.config.engine == "open3d":
            import open3d as o3d  # local: open3d (~1 s to import) only for ICP

            src = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(src))
        model_from_cam = invert_transform(req.cam_from_model)
        fitness, rmse, inliers = 0.0, float("nan"), None
        trace: list[IterationRecord] = []
        steps = self.config.iterations if self.config.trace_iterations else 1
        per_call = 1 if self.config.trace_iterations else self.config.iterations
        if self.config.engine == "compiled" and not self.config.trace_iterations:  # every stage in one call
            from trackagent.track.icp_kernel import icp_stages  # local: numba (~0.5 s) only here

            with section("icp"):
                T, fitness, rmse, corr, kept = interruptible(icp_stages)(
                    src, model_from_cam, np.asarray(self.config.max_correspondence), self.config.iterations,
                    self.config.min_fitness, *self._index(req.model))
            return UpdateResult(invert_transform(T), (), {"fitness": fitness, "rmse": rmse},
                                corr >= 0 if kept else None)
        for stage, dist in enumerate(self.config.max_correspondence):
            ok = True
            for _ in range(steps):
                with section("icp"):
                    T, fit, err, hits = self._register(src, req.model, dist, model_from_cam, per_call)
                if fit < self.config.min_fitness or not np.isfinite(T).all():
                    ok = False
                    break
                model_from_cam, fitness, rmse, inliers = T, fit, err, hits
                if self.config.trace_iterations:
                    trace.append(IterationRecord(len(trace), invert_transform(model_from_cam),
                                                 {"stage": stage, "max_correspondence_m": dist,
                                                  "fitness": fitness, "rmse_m": rmse}))
            if not ok:
                break
        return UpdateResult(invert_transform(model_from_cam), tuple(trace),
                            {"fitness": fitness, "rmse": rmse}, inliers)
