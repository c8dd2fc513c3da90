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


def test_depth_normals_of_a_tilted_plane_and_at_a_silhouette():
    """Pixel-grid normals recover a plane's normal (facing the camera) everywhere, one-sided
    at a depth jump, zero where a pixel has no valid neighbour; the masked version equals the
    full image's rows."""
    K = np.array([[500.0, 0, 79.5], [0, 500.0, 59.5], [0, 0, 1]])
    u, v = np.meshgrid(np.arange(160), np.arange(120))
    depth = 1.0 / (1.0 - 0.3 * (u - 79.5) / 500.0)  # the plane z = 1 + 0.3 x
    true = np.array([0.3, 0.0, -1.0]) / np.linalg.norm([0.3, 0.0, -1.0])
    n = g.depth_normals(depth, K)
    assert np.allclose(n.reshape(-1, 3) @ true, 1.0, atol=1e-9)
    jump = depth.copy()
    jump[:, 100:] += 0.5  # a second surface behind: the columns next to the jump use one side only
    nj = g.depth_normals(jump, K)
    assert np.allclose(nj[:, 99] @ true, 1.0, atol=1e-9)
    hole = depth.copy()
    hole[60, 80] = 0.0
    hole[60, 81] = hole[60, 79] = 0.0  # no row neighbour either side
    nh = g.depth_normals(hole, K)
    assert not nh[60, 80].any() and np.allclose(nh[59, 80] @ true, 1.0, atol=1e-9)
    mask = np.zeros((120, 160), bool)
    mask[30:60, 40:90] = True
    mask[60, 80] = True
    pn = g.depth_points_normals(hole, K, mask)
    keep = mask & (np.abs(nh).sum(-1) > 0)
    assert pn.shape == (keep.sum(), 6)
    assert np.allclose(pn[:, :3], g.depth_to_points(hole, K, keep)) and np.allclose(pn[:, 3:], nh[keep])
