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
