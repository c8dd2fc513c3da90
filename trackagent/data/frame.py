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
    """(H, W) float32 metres, 0 where the sensor gave no depth."""
    gt: tuple[ObjectAnnotation, ...] = ()
    """Ground truth, in ``scene_gt.json`` order (empty when unknown)."""
    stamp: float | None = None
    """Capture time, seconds (a sensor's or a bag's header stamp; None for datasets)."""
    color: np.ndarray | None = field(default=None, repr=False)
    """(H, W, 3) uint8 colour image beside the depth, shown by viewers, never used to track."""

    @property
    def K(self) -> np.ndarray:
        return self.camera.K
