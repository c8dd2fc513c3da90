"""How well a pose explains the observed depth after a frame's update: the per-(frame, object)
signals a loss detector reads (``trackagent.track.detector``), computed by the tracking loop for
every updater and kept in the records (``q_*`` columns).

All are cheap (one nearest-neighbour query of the sampled segment against the model's surface
points, one projection of those surface points into the depth image) and do not touch the loop's
random stream, so poses are the same with or without them:

- ``fit_5mm``, ``fit_median_mm``: the fraction of the sampled segment points within 5 mm of the
  model surface at the new pose, and their median distance (mm, clipped at 100);
- ``proj_consistent``, ``proj_front``: of the model's surface points at the new pose that project
  into the image onto valid depth, the fraction within ``CONSISTENT_M`` of the observed depth, and
  the fraction lying more than ``FRONT_M`` in front of it (the sensor would have seen the object
  there: free-space violations, which a tracked object cannot have; self-occluded points lie
  behind the observed surface and count in neither);
- ``proj_inside``: the fraction of those surface points that project into the image onto valid depth;
- ``jump_deg``, ``jump_mm``: the rotation angle and translation of this frame's update;
- ``seg_ratio``: observed segment pixels over rendered mask pixels at the start pose.
"""

from __future__ import annotations

import functools
import math

import numpy as np

from trackagent.data.objects import ObjectModel
from trackagent.geometry import rotation_from_axis_angle

__all__ = ["QUALITY_FEATURES", "CONSISTENT_M", "FRONT_M", "STEP_WINDOW", "SIGNALS", "SurfaceIndex", "pose_quality",
           "empty_quality", "detector_signals", "SPIN_DEG", "spin_ambiguity"]

QUALITY_FEATURES = ("fit_5mm", "fit_median_mm", "proj_consistent", "proj_front", "proj_inside",
                    "jump_deg", "jump_mm", "seg_ratio")
"""The signals ``pose_quality`` returns, in this order (the records' ``q_<name>`` columns)."""

CONSISTENT_M = 0.01
"""Metres: a projected surface point agrees with the observed depth within this."""
FRONT_M = 0.02
"""Metres: a projected surface point this far in front of the observed depth is a free-space violation."""


STEP_WINDOW = 5
"""Frames over which the ``step_avg`` signal averages the updater's final step size."""

SIGNALS = ("visibility", "step", "step_avg", "log_n_points", "fit_5mm", "log_fit_median_mm",
           "proj_consistent", "proj_front", "proj_inside", "log_jump_deg", "log_jump_mm", "seg_ratio")
"""What a loss detector may read of one (frame, object), from ``detector_signals`` (the records'
``sig_<name>`` columns): the visibility score at the start pose, the updater's final step size
and its mean over the last ``STEP_WINDOW`` frames since the last reinit, log(1 + segment
pixels), and the pose-quality signals (mm and degree ones log-scaled)."""


SPIN_DEG = 20.0
"""The turn ``spin_ambiguity`` measures."""


def spin_ambiguity(model: ObjectModel) -> float:
    """How invisible a spin of the object is to a depth sensor: the smallest ratio, over its
    three principal axes, of the ADI to the ADD of a ``SPIN_DEG`` turn about that axis through
    the centroid of its surface points. Near 0 for a body of revolution (cans, a bowl: the
    shape does not change, every point moves), larger when the turn changes the shape
    (YCB-V: 0.10 bowl, 0.13–0.19 the cans, 0.26–0.29 the boxes, 0.48 the clamps)."""
    from scipy.spatial import cKDTree  # local: scipy.spatial costs ~1 s to import; only tracking needs it

    pts = model.points - model.points.mean(0)
    _, axes = np.linalg.eigh(np.cov(pts.T))
    tree = cKDTree(pts)
    best = math.inf
    for k in range(3):
        turned = pts @ rotation_from_axis_angle(axes[:, k] * math.radians(SPIN_DEG)).T
        add = float(np.linalg.norm(turned - pts, axis=1).mean())
        adi = float(tree.query(turned, k=1)[0].mean())
        best = min(best, adi / add if add > 0 else math.inf)
    return best


class SurfaceIndex:
    """Nearest-neighbour queries against each model's surface points: a ``nearest.SurfaceGrid``
    built once per model (0.1-0.4 s) and kept for the process. 0.2-0.3 ms for a 1,024-point
    segment against 2,048 points, where a k-d tree query took 1.7-2.5 ms (2-core dev machine)."""

    def grid(self, model: ObjectModel):
        """The model's ``nearest.SurfaceGrid`` (built on first use)."""
        return _surface_grid(model)

    def distances(self, model: ObjectModel, pts_in_model: np.ndarray) -> np.ndarray:
        """(N,) distance (metres) of each point to the nearest of the model's surface points."""
        from trackagent.nearest import surface_distances  # local: numba (~0.5 s) not at the CLI's start

        return surface_distances(pts_in_model, _surface_grid(model))


@functools.lru_cache(maxsize=64)
def _surface_grid(model: ObjectModel):
    from trackagent.nearest import surface_grid  # local: as above

    return surface_grid(model.points)


def empty_quality() -> dict[str, float]:
    """The signals of an object the updater did not update (all NaN)."""
    return {k: math.nan for k in QUALITY_FEATURES}


def pose_quality(model: ObjectModel, pose: np.ndarray, start: np.ndarray, segment: np.ndarray,
                 depth: np.ndarray, K: np.ndarray, n_points: int, mask_pixels: int,
                 index: SurfaceIndex) -> dict[str, float]:
    """The signals of one updated object (see the module docstring), in compiled loops
    (``score.kernels``: numpy's dozen small array operations had cost ~1 ms per object and
    frame): ``pose`` the new
    cam_from_model, ``start`` the pose the frame started from, ``segment`` the (N, 3) sampled
    observed points (camera frame, metres), ``depth`` the (H, W) observed depth (metres, 0 =
    none), ``n_points`` / ``mask_pixels`` the segment's and the rendered mask's pixel counts."""
    q = empty_quality()
    if not np.isfinite(pose).all():
        return q
    from trackagent.score.kernels import fit_numbers, jump, projection_counts  # local: numba (~0.5 s) not at the CLI's start

    pose = np.ascontiguousarray(pose, dtype=np.float64)
    if len(segment):
        sg = index.grid(model)
        g = sg.grid
        fit, median = fit_numbers(pose, np.ascontiguousarray(segment, dtype=np.float64), sg.origin, sg.dims, sg.cell,
                                  sg.starts, sg.rows, sg.cands, g.points, g.starts, g.origin, g.dims, g.cell, 0.005)
        q["fit_5mm"] = float(fit)
        q["fit_median_mm"] = float(min(median * 1000.0, 100.0))
    points = _model_points(model)
    n_valid, n_consistent, n_front = projection_counts(pose, points, depth, np.ascontiguousarray(K, dtype=np.float64),
                                                       CONSISTENT_M, FRONT_M)
    q["proj_inside"] = n_valid / len(points) if len(points) else math.nan
    if n_valid:
        q["proj_consistent"] = n_consistent / n_valid
        q["proj_front"] = n_front / n_valid
    q["jump_deg"], q["jump_mm"] = jump(np.ascontiguousarray(start, dtype=np.float64), pose)
    q["seg_ratio"] = float(n_points / mask_pixels) if mask_pixels > 0 else math.nan
    return q


@functools.lru_cache(maxsize=64)
def _model_points(model: ObjectModel) -> np.ndarray:
    return np.ascontiguousarray(model.points, dtype=np.float64)


def detector_signals(visibility: float, step: float | None, step_avg: float | None, n_points: int,
                     quality: dict[str, float]) -> dict[str, float]:
    """The loss detector's inputs of one (frame, object) (``SIGNALS``): NaN where the loop has no value."""
    def num(v):
        return math.nan if v is None else float(v)

    q = {k: num(quality.get(k)) for k in QUALITY_FEATURES}
    return {"visibility": num(visibility), "step": num(step), "step_avg": num(step_avg),
            "log_n_points": math.log1p(max(int(n_points), 0)),
            "fit_5mm": q["fit_5mm"], "log_fit_median_mm": math.log1p(q["fit_median_mm"]),
            "proj_consistent": q["proj_consistent"], "proj_front": q["proj_front"],
            "proj_inside": q["proj_inside"], "log_jump_deg": math.log1p(q["jump_deg"]),
            "log_jump_mm": math.log1p(q["jump_mm"]), "seg_ratio": q["seg_ratio"]}
