"""The observation records every source yields and the tracker consumes: ``Frame`` (depth in
metres, intrinsics, optional GT), with the camera and GT records it carries."""

from __future__ import annotations

import logging
from dataclasses import dataclass, field

import numpy as np

log = logging.getLogger("trackagent")


@dataclass(frozen=True)
class CameraInfo:
    """Per-image camera data (``scene_camera.json``)."""

    K: np.ndarray
    """(3, 3) OpenCV intrinsics, pixels."""
    depth_scale: float
    """Millimetres per depth-PNG unit (BOP convention; YCB-V uses 0.1)."""
    cam_from_world: np.ndarray | None = None
    """(4, 4) metres, when the dataset gives ``cam_R_w2c``/``cam_t_w2c``."""

    def __post_init__(self):
        problem = intrinsics_problem(self.K)
        if problem:
            raise ValueError(problem)


def intrinsics_problem(K) -> str | None:
    """The one line saying why ``K`` cannot be (3, 3) OpenCV intrinsics in pixels, or None:
    it must be [[fx, s, cx], [0, fy, cy], [0, 0, 1]] with finite, positive fx and fy and a
    finite principal point (the checks of an intrinsics file, ``read_intrinsics``)."""
    try:
        K = np.asarray(K, dtype=np.float64)
    except (TypeError, ValueError):
        return "intrinsics: K must be a (3, 3) matrix of numbers"
    if K.shape != (3, 3):
        return f"intrinsics: K must be (3, 3), got shape {K.shape}"
    fx, fy, cx, cy = (float(v) for v in (K[0, 0], K[1, 1], K[0, 2], K[1, 2]))
    if not (np.isfinite(fx) and np.isfinite(fy) and fx > 0 and fy > 0):
        return f"intrinsics: focal lengths must be positive and finite, got fx={fx:g} fy={fy:g}"
    if not (np.isfinite(cx) and np.isfinite(cy)):
        return f"intrinsics: the principal point must be finite, got cx={cx:g} cy={cy:g}"
    if not np.isfinite(K).all():
        return f"intrinsics: K must be finite, got {K.tolist()}"
    if K[1, 0] != 0 or K[2, 0] != 0 or K[2, 1] != 0 or K[2, 2] != 1:
        return (f"intrinsics: K must be [[fx, 0, cx], [0, fy, cy], [0, 0, 1]], got last rows {K[1].tolist()}, "
                f"{K[2].tolist()} (a transposed K?); give K row by row")
    return None


@dataclass(frozen=True)
class ObjectAnnotation:
    """One ground-truth object instance of one image (``scene_gt.json``)."""

    obj_id: int
    cam_from_model: np.ndarray
    """(4, 4) metres."""
    visib_fract: float | None = None
    """Visible fraction from ``scene_gt_info.json`` when present."""


@dataclass(frozen=True, eq=False)
class Frame:
    """One observed image of a scene, ready for tracking (metres)."""

    scene_id: int
    im_id: int
    camera: CameraInfo
    depth: np.ndarray = field(repr=False)
    """(H, W) float32 metres, 0 where the sensor gave no depth. Validated once, here: any
    real array is converted to float32 and its NaN, infinite and negative values become 0
    (no depth), so nothing downstream cleans it again."""
    gt: tuple[ObjectAnnotation, ...] = ()
    """Ground truth, in ``scene_gt.json`` order (empty when unknown)."""
    stamp: float | None = None
    """Capture time, seconds (a sensor's or a bag's header stamp; None for datasets)."""
    color: np.ndarray | None = field(default=None, repr=False)
    """(H, W, 3) uint8 colour image beside the depth, shown by viewers, never used to track."""

    def __post_init__(self):
        object.__setattr__(self, "depth", clean_depth(self.depth))

    @property
    def K(self) -> np.ndarray:
        return self.camera.K


def clean_depth(depth) -> np.ndarray:
    """(H, W) depth as float32 metres with every invalid value (NaN, +-inf, negative) set to 0;
    the input array itself is returned when it is already clean float32. ValueError for an
    array that is not 2-D."""
    d = np.asarray(depth)
    if d.ndim != 2:
        raise ValueError(f"depth must be an (H, W) image, got shape {d.shape}")
    if d.dtype != np.float32:
        d = d.astype(np.float32)
    bad = ~(d >= 0) | np.isinf(d)  # NaN compares False
    if bad.any():
        d = d.copy() if d is depth else d
        d[bad] = 0.0
    return d
