"""Pose error metrics and their area-under-curve summaries, matched to the references.

* ADD (Hinterstoisser et al., ACCV 2012): mean distance between the model points under the
  estimated and the GT pose. ADI / ADD-S: mean distance from each GT-posed point to the
  *nearest* estimate-posed point. Both as bop_toolkit's ``pose_error.add`` / ``adi`` and the
  YCB-Video toolbox's ``add`` / ``adi`` (``evaluate_poses_keyframe.m``); ``tests/test_metrics.py``
  checks the per-sample agreement to 0.0005 mm against reference implementations.
* ADD(-S): ADI for the objects the DenseFusion / PVN3D line of YCB-V papers counts as
  symmetric (``ADDS_SYMMETRIC_IDS``: bowl, wood block, both large clamps, foam brick), ADD for
  the others.
* Points: errors are computed on ``EVAL_POINTS`` = 2,620 points per object
  (``evaluation_points``), the size of the YCB-Video models' ``points.xyz`` that the toolbox
  and DenseFusion evaluate on. ADI depends on the density (denser points, smaller
  nearest-neighbour distances), so the count is part of the protocol.
* AUC over thresholds (0, 0.1 m], in percent, two ways: ``auc`` is the exact area under the
  accuracy-vs-threshold step curve (closed form: mean of ``1 - min(e / 0.1 m, 1)``);
  ``vocap_auc`` is the YCB-Video toolbox's ``VOCap`` (``plot_accuracy_keyframe.m``), the number
  PoseCNN and the papers after it report. VOCap takes the accuracy at the right end of every
  step, so it exceeds the exact area by ``100 * d / (0.1 m * n)`` points, d the largest error
  under 0.1 m and n the sample count (negligible pooled over thousands of samples, up to half a
  point for one object of a short sequence). See ``docs/metrics.md``.
"""

from __future__ import annotations

import functools
import math

import numpy as np

from trackagent.data.objects import surface_points
from trackagent.geometry import transform_points

__all__ = ["add_error", "adi_error", "pose_errors_mm", "add_s_errors", "auc", "auc_scores", "vocap_auc", "auc_curve", "evaluation_points",
           "AUC_MAX_THRESHOLD", "EVAL_POINTS", "ADDS_SYMMETRIC_IDS"]

AUC_MAX_THRESHOLD = 0.1
"""Upper end of the AUC threshold range, metres."""
EVAL_POINTS = 2620
"""Model points per object for ADD / ADI: the size of the YCB-Video models' points.xyz."""
ADDS_SYMMETRIC_IDS = frozenset({13, 16, 19, 20, 21})
"""YCB-V (BOP) ids scored with ADI in ADD(-S): 024_bowl, 036_wood_block, 051_large_clamp,
052_extra_large_clamp, 061_foam_brick (DenseFusion's and PVN3D's symmetric list)."""


def _check(pts: np.ndarray, *poses: np.ndarray) -> None:
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise ValueError(f"model points must be (N, 3), got {pts.shape}")
    for T in poses:
        if T.shape != (4, 4):
            raise ValueError(f"poses must be (4, 4), got {T.shape}")


def add_error(pts_in_model: np.ndarray, cam_from_model_est: np.ndarray,
              cam_from_model_gt: np.ndarray) -> float:
    """ADD in metres for (N, 3) model points."""
    _check(pts_in_model, cam_from_model_est, cam_from_model_gt)
    est = transform_points(cam_from_model_est, pts_in_model)
    gt = transform_points(cam_from_model_gt, pts_in_model)
    return float(np.linalg.norm(est - gt, axis=1).mean())


def adi_error(pts_in_model: np.ndarray, cam_from_model_est: np.ndarray,
              cam_from_model_gt: np.ndarray) -> float:
    """ADI (ADD-S) in metres for (N, 3) model points."""
    _check(pts_in_model, cam_from_model_est, cam_from_model_gt)
    est = transform_points(cam_from_model_est, pts_in_model)
    gt = transform_points(cam_from_model_gt, pts_in_model)
    from scipy.spatial import cKDTree  # local: scipy.spatial costs ~1 s to import; the CLI imports this module at start

    dist, _ = cKDTree(est).query(gt, k=1)
    return float(dist.mean())


def add_s_errors(obj_ids, add, adi) -> np.ndarray:
    """ADD(-S) per sample: ``adi`` where the object id is in ``ADDS_SYMMETRIC_IDS``, else
    ``add``; (n,) inputs (any length unit), (n,) float64 output."""
    sym = np.isin(np.asarray(obj_ids).reshape(-1), list(ADDS_SYMMETRIC_IDS))
    return np.where(sym, np.asarray(adi, dtype=np.float64).reshape(-1), np.asarray(add, dtype=np.float64).reshape(-1))


@functools.lru_cache(maxsize=128)
def evaluation_points(model) -> np.ndarray:
    """(EVAL_POINTS, 3) metric points of an ``ObjectModel``, metres: area-uniform surface
    samples with a fixed seed per object (cached per model)."""

    pts = surface_points(model.vertices, model.faces, EVAL_POINTS, seed=10_000 + int(model.obj_id))
    pts.setflags(write=False)
    return pts


def pose_errors_mm(model, cam_from_model_est: np.ndarray, cam_from_model_gt: np.ndarray | None) -> tuple[float, float]:
    """(ADD, ADI) of one estimate in millimetres on the model's ``evaluation_points``: NaN
    without ground truth, inf for a non-finite estimate (a lost track counts as a miss).
    The same distances as ``add_error`` / ``adi_error`` (``tests/test_metrics.py``), searched
    by ``_indexed_errors``."""
    if cam_from_model_gt is None:
        return math.nan, math.nan
    if not np.isfinite(cam_from_model_est).all():
        return math.inf, math.inf
    add, adi = _indexed_errors(_error_index(model), cam_from_model_est, cam_from_model_gt)
    return 1000 * add, 1000 * adi


@functools.lru_cache(maxsize=128)
def _error_index(model):
    """``_point_index`` of ``evaluation_points(model)`` (built once per model)."""
    return _point_index(evaluation_points(model))


ERROR_NEIGHBOURS = 128
"""Neighbours per point in the error index's table: a row then reaches ~10 mm on a YCB-V model,
so it settles most of ADI at the errors of a drifting track (2 degrees / 8 mm: ~2 ms per object,
where 32 neighbours and the x-sorted search took 4-5 ms; 5.4 MB per model)."""


def _point_index(pts: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(N, 3) points as float64 with their ``trackagent.nearest.neighbour_table``."""
    from trackagent.nearest import neighbour_table  # local: numba (~0.5 s) not at the CLI's start

    pts = np.ascontiguousarray(pts, dtype=np.float64)
    return (pts, *neighbour_table(pts, ERROR_NEIGHBOURS))


def _indexed_errors(index, cam_from_model_est: np.ndarray, cam_from_model_gt: np.ndarray) -> tuple[float, float]:
    """(ADD, ADI) in metres of the points of a ``_point_index``. Paid for every tracked object
    in every frame with ground truth, so searched, not brute-forced: ``nearest.posed_errors``
    settles a point from the ``ERROR_NEIGHBOURS`` neighbours of its own copy when the pose error
    there is small enough (all of them at tracking errors); the rest by a grid of the est-posed
    points and the x-sorted search, bounded by the nearest point found; all in one compiled call
    (``nearest.pose_error_terms``).
    0.2-0.3 ms for 2,620 points at 1-2 degree / 2 mm errors, where the k-d tree took 5-7 ms
    with its build (2-core dev machine)."""
    from trackagent.nearest import pose_error_terms  # local: as above

    pts, table, reach = index
    add, near = pose_error_terms(pts, np.ascontiguousarray(cam_from_model_est, dtype=np.float64),
                                 np.ascontiguousarray(cam_from_model_gt, dtype=np.float64), table, reach)
    return float(add), float(near.mean())


def _errors(errors) -> np.ndarray:
    e = np.asarray(errors, dtype=np.float64).reshape(-1)
    return np.where(np.isfinite(e), e, np.inf)  # a lost track (inf / NaN pose) is a failure


def auc(errors, max_threshold: float = AUC_MAX_THRESHOLD) -> float:
    """Exact area under accuracy-vs-threshold on (0, max_threshold], in percent.

    Closed form of the step curve: mean over samples of ``1 - min(e / max, 1)``. Non-finite
    errors (a lost track) count as failures. Empty input gives NaN. (Not the YCB-Video
    toolbox's number: see ``vocap_auc``.)
    """
    scores = auc_scores(errors, max_threshold)
    if scores.size == 0:
        return float("nan")
    return float(100.0 * np.mean(scores))


def auc_scores(errors, max_threshold: float = AUC_MAX_THRESHOLD) -> np.ndarray:
    """Each sample's share of the exact AUC, ``1 - min(e / max, 1)`` in [0, 1] (non-finite
    errors score 0): ``auc`` is 100 x their mean, so a pooled AUC is a ratio of sums and
    bootstraps over groups of samples (``trackagent.score.stats``). (n,) -> (n,) float64."""
    return 1.0 - np.minimum(_errors(errors) / max_threshold, 1.0)


def vocap_auc(errors, max_threshold: float = AUC_MAX_THRESHOLD) -> float:
    """The YCB-Video toolbox's AUC (``VOCap`` of ``plot_accuracy_keyframe.m``), in percent.

    As the toolbox: errors above ``max_threshold`` (and non-finite ones) fail; the finite
    errors d_1 <= ... <= d_m are the recall points with accuracy k / n (n = all samples);
    ``mrec = [0, d_1..d_m, max]``, ``mpre = [0, 1/n..m/n, m/n]`` made non-decreasing; the area
    sums ``(mrec[i] - mrec[i-1]) * mpre[i]`` where ``mrec`` changes, divided by ``max``.
    Empty input gives NaN; no error under ``max_threshold`` gives 0 (the toolbox fails there).
    """
    e = _errors(errors)
    n = e.size
    if n == 0:
        return float("nan")
    d = np.sort(np.where(e <= max_threshold, e, np.inf))
    acc = np.arange(1, n + 1, dtype=np.float64) / n
    finite = np.isfinite(d)
    if not finite.any():
        return 0.0
    rec, prec = d[finite], acc[finite]
    mrec = np.concatenate([[0.0], rec, [max_threshold]])
    mpre = np.maximum.accumulate(np.concatenate([[0.0], prec, [prec[-1]]]))
    i = np.nonzero(mrec[1:] != mrec[:-1])[0] + 1
    return float(100.0 * np.sum((mrec[i] - mrec[i - 1]) * mpre[i]) / max_threshold)


def auc_curve(errors, max_threshold: float = AUC_MAX_THRESHOLD, steps: int = 1000):
    """Accuracy curve for plots: ``(thresholds (steps,), accuracy (steps,))`` in metres / [0, 1]."""
    e = np.asarray(errors, dtype=np.float64).reshape(-1)
    thr = np.linspace(max_threshold / steps, max_threshold, steps)
    acc = (e[None, :] <= thr[:, None]).mean(axis=1) if e.size else np.zeros(steps)
    return thr, acc
