"""``trackagent.pixels``: the compiled loops equal their numpy references bit for bit."""

import numpy as np

from trackagent.geometry import depth_to_points
from trackagent.pixels import masked_points


def test_masked_points_equal_depth_to_points():
    """Zero, negative, NaN and infinite depth skipped, any crop origin, float32 and float64
    depth, an empty mask."""
    rng = np.random.default_rng(0)
    K = np.array([[571.3, 0.0, 319.6], [0.0, 569.9, 241.2], [0.0, 0.0, 1.0]])
    for dtype in (np.float32, np.float64):
        depth = rng.uniform(0.3, 2.0, size=(61, 83)).astype(dtype)
        bad = rng.random(depth.shape)
        depth[bad < 0.05] = 0
        depth[(bad >= 0.05) & (bad < 0.08)] = -1
        depth[(bad >= 0.08) & (bad < 0.1)] = np.nan
        depth[(bad >= 0.1) & (bad < 0.12)] = np.inf
        mask = rng.random(depth.shape) < 0.7
        for origin in ((0, 0), (117, 38)):
            ref = depth_to_points(depth, K, mask, origin=origin)
            got = masked_points(depth, K, mask, origin)
            assert got.dtype == ref.dtype and len(ref) > 1000
            np.testing.assert_array_equal(got, ref)
        assert masked_points(depth, K, np.zeros_like(mask)).shape == (0, 3)
