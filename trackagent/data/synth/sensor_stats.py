"""Depth-sensor statistics of observed depth against depth rendered at the ground truth: the
table of ``shared/data/ycbv/README.md`` (residual median and robust sigma, large residuals,
missing depth in the silhouette's interior and in its 3-px band, edge-band outliers, missing
depth over the whole image), for real frames and for the sensor model alike
(``benchmarks/depth_stats.py``), so the model can be calibrated against real depth.

Counts are accumulated per distance bin (``SensorStats``) and turned into the figures once
(``SensorStats.figures``): every pixel of every object in a bin weighs the same, as in the
README's pooled table.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy import ndimage

__all__ = ["SensorStats", "object_regions", "STAT_KEYS", "OUTLIER_M", "BAND_PX"]

OUTLIER_M = 0.020
"""A residual larger than this (absolute, metres) counts as an outlier (README: > 20 mm)."""

BAND_PX = 3
"""Width of the band inside the silhouette, pixels (README: the 3-pixel band)."""

STAT_KEYS = ("residual_median_mm", "residual_robust_sigma_mm", "outlier_fraction", "missing_interior",
             "missing_band", "band_outlier_fraction", "missing_image")
"""The figures, in the README's row order (fractions in [0, 1])."""


def object_regions(silhouette: np.ndarray, band_px: int = BAND_PX) -> tuple[np.ndarray, np.ndarray]:
    """(interior, band) of an (H, W) bool silhouette: the band is the silhouette's pixels
    within ``band_px`` pixels (8-connected) of a pixel outside it, the interior the rest.
    The image border counts as outside."""
    inner = ndimage.binary_erosion(silhouette, structure=np.ones((3, 3), bool), iterations=band_px,
                                   border_value=0)
    return inner, silhouette & ~inner


@dataclass
class SensorStats:
    """Pooled counts of one distance bin (or of everything)."""

    residuals: list[np.ndarray] = field(default_factory=list)
    """Observed - rendered on object pixels with depth, metres (one array per object)."""
    counts: dict[str, int] = field(default_factory=lambda: dict.fromkeys(
        ("interior", "interior_missing", "band", "band_missing", "band_valid", "band_outliers",
         "band_outliers_behind", "image", "image_missing", "objects", "frames"), 0))

    def add_object(self, observed: np.ndarray, rendered: np.ndarray, silhouette: np.ndarray) -> None:
        """One object: (H, W) observed and rendered depth (metres, 0 = none) and its (H, W)
        bool rendered silhouette."""
        interior, band = object_regions(silhouette)
        has = observed > 0
        on = silhouette & has
        self.residuals.append((observed[on] - rendered[on]).astype(np.float64))
        c = self.counts
        c["interior"] += int(interior.sum())
        c["interior_missing"] += int((interior & ~has).sum())
        c["band"] += int(band.sum())
        c["band_missing"] += int((band & ~has).sum())
        bv = band & has
        c["band_valid"] += int(bv.sum())
        rb = observed[bv] - rendered[bv]
        c["band_outliers"] += int((np.abs(rb) > OUTLIER_M).sum())
        c["band_outliers_behind"] += int((rb > OUTLIER_M).sum())
        c["objects"] += 1

    def add_image(self, observed: np.ndarray) -> None:
        """The whole (H, W) observed image, for its missing-depth share."""
        self.counts["image"] += observed.size
        self.counts["image_missing"] += int((observed <= 0).sum())
        self.counts["frames"] += 1

    def figures(self) -> dict:
        """``STAT_KEYS`` (NaN where nothing was counted), two diagnostics and the counts:
        ``residual_sigma_about_object_median_mm`` (the robust sigma with each object's residuals
        about its own median: per-object offsets, e.g. GT errors, left out) and
        ``band_outliers_behind`` (the share of the band's outliers that lie behind the rendered
        surface: background seen inside the silhouette)."""
        r = np.concatenate(self.residuals) if self.residuals else np.zeros(0)
        c = self.counts
        ratio = lambda a, b: c[a] / c[b] if c[b] else float("nan")  # noqa: E731
        med = float(np.median(r)) if len(r) else float("nan")
        centred = np.concatenate([x - np.median(x) for x in self.residuals if len(x)]) if len(r) else r
        return {
            "residual_median_mm": 1000 * med,
            "residual_robust_sigma_mm": 1000 * 1.4826 * float(np.median(np.abs(r - med))) if len(r) else float("nan"),
            "outlier_fraction": float((np.abs(r) > OUTLIER_M).mean()) if len(r) else float("nan"),
            "missing_interior": ratio("interior_missing", "interior"),
            "missing_band": ratio("band_missing", "band"),
            "band_outlier_fraction": ratio("band_outliers", "band_valid"),
            "missing_image": ratio("image_missing", "image"),
            "residual_sigma_about_object_median_mm": 1000 * 1.4826 * float(np.median(np.abs(centred)))
            if len(r) else float("nan"),
            "band_outliers_behind": ratio("band_outliers_behind", "band_outliers"),
            "object_pixels_with_depth": int(len(r)),
            **{k: c[k] for k in ("objects", "frames")},
        }
