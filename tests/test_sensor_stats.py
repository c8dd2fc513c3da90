"""trackagent.data.synth.sensor_stats: the README's depth-sensor statistics, on hand-made images."""

from __future__ import annotations

import numpy as np
import pytest

from trackagent.data.synth.sensor_stats import SensorStats, object_regions


def _square(n: int = 20, side: int = 10) -> np.ndarray:
    sil = np.zeros((n, n), bool)
    sil[5:5 + side, 5:5 + side] = True
    return sil


def test_the_band_is_the_three_pixels_inside_the_silhouette():
    interior, band = object_regions(_square())
    assert interior.sum() == 4 * 4 and interior[8:12, 8:12].all()
    assert band.sum() == 100 - 16 and not (band & interior).any()
    edge = np.zeros((6, 6), bool)
    edge[:, :] = True  # touching the image border: the border is outside
    assert object_regions(edge)[0].sum() == 0


def test_figures_count_missing_depth_and_outliers_where_they_are():
    sil = _square()
    interior, band = object_regions(sil)
    rendered = np.where(sil, 0.6, 0.0).astype(np.float32)
    rng = np.random.default_rng(0)
    observed = (rendered + np.where(sil, rng.normal(0.001, 0.002, sil.shape), 0.0)).astype(np.float32)
    observed[~sil] = 1.0  # the background has depth, except two pixels
    observed[0, :2] = 0.0
    bv, bu = np.nonzero(band)
    observed[bv[:21], bu[:21]] = 0.0  # 21 of the 84 band pixels missing: 25 %
    observed[bv[21:42], bu[21:42]] += 0.05  # 21 of the 63 band pixels with depth: 50 mm behind
    observed[10, 10] = 0.0  # one of the 16 interior pixels
    s = SensorStats()
    s.add_object(observed, rendered, sil)
    s.add_image(observed)
    f = s.figures()
    assert f["missing_band"] == pytest.approx(21 / 84)
    assert f["missing_interior"] == pytest.approx(1 / 16)
    assert f["band_outlier_fraction"] == pytest.approx(21 / 63)
    assert f["outlier_fraction"] == pytest.approx(21 / 78)  # of the 100 - 22 object pixels with depth
    assert f["missing_image"] == pytest.approx(24 / 400)
    assert f["residual_median_mm"] == pytest.approx(1.0, abs=1.5) and 1.0 < f["residual_robust_sigma_mm"] < 5.0
    assert f["objects"] == 1 and f["frames"] == 1 and f["object_pixels_with_depth"] == 78
    assert f["band_outliers_behind"] == 1.0  # all 21 lie 50 mm behind


def test_nothing_counted_gives_nan_not_zero():
    f = SensorStats().figures()
    assert np.isnan(f["missing_band"]) and np.isnan(f["residual_median_mm"]) and f["objects"] == 0
