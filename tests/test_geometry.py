import numpy as np

from trackagent import geometry as g


def test_transform_inverse_roundtrip():
    rng = np.random.default_rng(0)
    T = g.make_transform(g.random_rotation(rng, 0.7), [0.1, -0.2, 0.9])
    pts = rng.normal(size=(50, 3))
    back = g.transform_points(g.invert_transform(T), g.transform_points(T, pts))
    assert np.allclose(back, pts)
    assert np.allclose(g.invert_transform(T) @ T, np.eye(4))


def test_rotation_angle_and_perturbation():
    rng = np.random.default_rng(1)
    assert np.isclose(g.rotation_angle(g.random_rotation(rng, 0.3)), 0.3)
    T = g.make_transform(np.eye(3), [0, 0, 1.0])
    P = g.perturb_transform(T, 10.0, 0.02, rng)
    assert np.isclose(np.rad2deg(g.rotation_angle(T[:3, :3].T @ P[:3, :3])), 10.0)
    assert np.isclose(np.linalg.norm(P[:3, 3] - T[:3, 3]), 0.02)


def test_depth_to_points_projects_back():
    K = np.array([[500.0, 0, 31.5], [0, 500.0, 23.5], [0, 0, 1]])
    depth = np.full((48, 64), 0.8, dtype=np.float32)
    depth[0, 0] = 0.0
    depth[1, 1] = np.nan
    pts = g.depth_to_points(depth, K)
    assert len(pts) == 48 * 64 - 2
    uv = g.project_points(pts, K)
    assert np.allclose(uv.min(0), [0, 0], atol=1e-9) and np.allclose(uv.max(0), [63, 47])
    mask = np.zeros_like(depth, dtype=bool)
    mask[10:12, 20:25] = True
    assert len(g.depth_to_points(depth, K, mask)) == 10


def test_sampling():
    rng = np.random.default_rng(2)
    a = rng.normal(size=(100, 3))
    assert g.sample_points(a, 250, rng).shape == (250, 3)
    assert len(np.unique(g.sample_points(a, 60, rng), axis=0)) == 60
    assert g.sample_points(np.zeros((0, 3)), 5, rng).shape == (0, 3)
