"""``trackagent.pixels``: the compiled loops equal their numpy references bit for bit."""

import numpy as np

from trackagent.geometry import depth_to_points
from trackagent.geometry import make_transform, rotation_from_axis_angle
from trackagent.pixels import masked_points, pose_box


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


def _numpy_box(V, T, K, near, width, height):
    """The pixel-box rule of ``Renderer.boxes`` in numpy (its earlier implementation)."""
    cam = V @ T[:3, :3].T + T[:3, 3]
    if not len(cam):
        return (0, 0, 0, 0)
    z = cam[:, 2]
    if not z.min() > 2 * near:
        return (0, 0, width, height)
    u = (K[0, 0] * cam[:, 0] + K[0, 1] * cam[:, 1]) / z + K[0, 2]
    v = K[1, 1] * cam[:, 1] / z + K[1, 2]
    u0, u1 = np.clip([np.floor(u.min()) - 1, np.ceil(u.max()) + 2], 0, width)
    v0, v1 = np.clip([np.floor(v.min()) - 1, np.ceil(v.max()) + 2], 0, height)
    return (int(u0), int(v0), int(u1), int(v1)) if u0 < u1 and v0 < v1 else (0, 0, 0, 0)


def test_pose_box_equals_the_numpy_rule():
    """Inside the image, cut by its borders, missing it, behind / at the near plane, a skewed K,
    no vertices."""
    rng = np.random.default_rng(1)
    K = np.array([[571.3, 0.7, 319.6], [0.0, 569.9, 241.2], [0.0, 0.0, 1.0]])
    V = rng.uniform(-0.06, 0.06, size=(300, 3))
    out = np.empty(4, dtype=np.int64)
    kinds = set()
    for _ in range(400):
        T = make_transform(rotation_from_axis_angle(rng.normal(size=3)),
                           [rng.uniform(-0.6, 0.6), rng.uniform(-0.5, 0.5), rng.uniform(-0.2, 1.5)])
        want = _numpy_box(V, T, K, 0.05, 640, 480)
        pose_box(V, T, K, 0.05, 640, 480, out)
        assert tuple(out) == want, (T, want, out)
        kinds.add("whole" if want == (0, 0, 640, 480) else "miss" if want[0] == want[2] else
                  "cut" if 0 in want[:2] or 640 == want[2] or 480 == want[3] else "inside")
    assert kinds == {"whole", "miss", "cut", "inside"}
    pose_box(V[:0], np.eye(4), K, 0.05, 640, 480, out)
    assert tuple(out) == (0, 0, 0, 0)
