"""Baseline pose updaters: ICP (open3d legacy point-to-plane, frame-to-model).

Open3D (Zhou, Park, Koltun, 2018), ``o3d.pipelines.registration.registration_icp``; the
legacy pipeline is used because the tensor ICP is ~30x slower on this CPU.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Sequence

import numpy as np

from trackagent.data.objects import ObjectModel
from trackagent.geometry import invert_transform
from trackagent.timing import section
from trackagent.track.tracing import IterationRecord
from trackagent.track.updater import UpdateRequest, UpdateResult

__all__ = ["IcpConfig", "IcpUpdater"]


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

    def build(self) -> "IcpUpdater":
        """The updater these settings describe."""
        return IcpUpdater(self)


class IcpUpdater:
    """Frame-to-model ICP: aligns each segment to its model, objects handled one by one."""

    name = "icp"
    points_per_segment = None  # ICP takes the loop's TrackerConfig.points_per_segment

    def __init__(self, config: IcpConfig | None = None):
        import open3d as o3d  # local: open3d (~1 s to import) only for ICP

        self.config = config or IcpConfig()
        self._targets: dict[int, object] = {}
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

    def _update_one(self, req: UpdateRequest) -> UpdateResult:
        import open3d as o3d  # local: open3d (~1 s to import) only for ICP

        reg = o3d.pipelines.registration
        src = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(req.segment.astype(np.float64)))
        tgt = self._target(req.model)
        model_from_cam = invert_transform(req.cam_from_model)
        fitness, rmse, corr = 0.0, float("nan"), None
        trace: list[IterationRecord] = []
        steps = self.config.iterations if self.config.trace_iterations else 1
        per_call = 1 if self.config.trace_iterations else self.config.iterations
        for stage, dist in enumerate(self.config.max_correspondence):
            ok = True
            for _ in range(steps):
                with section("open3d_icp"):
                    res = reg.registration_icp(
                        src, tgt, dist, model_from_cam, reg.TransformationEstimationPointToPlane(),
                        reg.ICPConvergenceCriteria(max_iteration=per_call))
                if res.fitness < self.config.min_fitness or not np.isfinite(res.transformation).all():
                    ok = False
                    break
                model_from_cam = np.asarray(res.transformation)
                fitness, rmse, corr = float(res.fitness), float(res.inlier_rmse), res.correspondence_set
                if self.config.trace_iterations:
                    trace.append(IterationRecord(len(trace), invert_transform(model_from_cam),
                                                 {"stage": stage, "max_correspondence_m": dist,
                                                  "fitness": fitness, "rmse_m": rmse}))
            if not ok:
                break
        inliers = None
        if corr is not None:
            inliers = np.zeros(len(req.segment), dtype=bool)
            inliers[np.asarray(corr)[:, 0]] = True
        return UpdateResult(invert_transform(model_from_cam), tuple(trace),
                            {"fitness": fitness, "rmse": rmse}, inliers)
