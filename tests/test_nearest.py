"""``trackagent.nearest``: the grid search and the neighbour table against brute force."""

import numpy as np
import pytest

from trackagent.nearest import grid_index, grid_nearest, neighbour_table


def _brute(queries, points):
    d2 = ((queries[:, None, :] - points[None, :, :]) ** 2).sum(-1)
    return np.sqrt(d2.min(1)), d2.argmin(1)


def _shell(rng, n):
    """Points on a flattened ellipsoid shell: a surface, as the models' points are."""
    v = rng.normal(size=(n, 3))
    return v / np.linalg.norm(v, axis=1, keepdims=True) * [0.06, 0.04, 0.02]


@pytest.mark.parametrize("cell", [0.003, 0.01, 0.05, 1.0])
def test_grid_nearest_equals_brute_force(cell):
    """Exact for queries on the surface, off it, far outside the grid (every side) and for one
    cell holding every point (cell larger than the set)."""
    rng = np.random.default_rng(0)
    pts = _shell(rng, 500)
    grid = grid_index(pts, cell)
    queries = np.concatenate([pts[:50] + rng.normal(scale=0.002, size=(50, 3)),
                              rng.uniform(-0.1, 0.1, size=(100, 3)),
                              rng.normal(size=(20, 3)),  # mostly far outside the grid
                              pts[50:60]])  # on points exactly: distance 0
    got = np.sqrt([grid_nearest(*grid[:5], *q)[1] for q in queries])
    np.testing.assert_allclose(got, _brute(queries, pts)[0], rtol=0, atol=1e-15)


def test_grid_nearest_row_and_bound():
    """The row is the nearest point's (in the grid's own order); a bound that no point beats
    gives row -1 and the bound back."""
    rng = np.random.default_rng(1)
    pts = _shell(rng, 300)
    grid = grid_index(pts, 0.01)
    q = np.array([0.07, 0.0, 0.0])
    row, d2 = grid_nearest(*grid[:5], *q)
    ref_d, ref_i = _brute(q[None], pts)
    assert np.sqrt(d2) == pytest.approx(ref_d[0], abs=1e-15)
    np.testing.assert_array_equal(grid.points[row], pts[ref_i[0]])
    row, d2 = grid_nearest(*grid[:5], *q, 0.5 * ref_d[0] ** 2)
    assert row == -1 and d2 == 0.5 * ref_d[0] ** 2


def test_grid_index_buckets_every_point_once():
    rng = np.random.default_rng(2)
    pts = _shell(rng, 200)
    grid = grid_index(pts, 0.007)
    assert grid.starts[0] == 0 and grid.starts[-1] == len(pts) and np.all(np.diff(grid.starts) >= 0)
    assert len(grid.starts) == np.prod(grid.dims) + 1
    np.testing.assert_array_equal(np.sort(grid.points, axis=0), np.sort(pts, axis=0))
    np.testing.assert_array_equal(grid.points, pts[grid.order])


def test_neighbour_table_rows_are_the_k_nearest_others():
    rng = np.random.default_rng(3)
    pts = _shell(rng, 120)
    table, reach = neighbour_table(pts, 8)
    d = np.linalg.norm(pts[:, None] - pts[None], axis=-1)
    np.fill_diagonal(d, np.inf)
    np.testing.assert_array_equal(np.sort(table, 1), np.sort(np.argsort(d, 1)[:, :8], 1))
    np.testing.assert_allclose(reach, np.sort(d, 1)[:, :8], rtol=1e-12)
    assert np.all(np.diff(reach, axis=1) >= 0)


@pytest.mark.parametrize("spacing,band", [(2.0, 3.0), (1.0, 1.0), (4.0, 0.5)])
def test_surface_distances_equal_brute_force(spacing, band):
    """The cells' candidate lists hold each query's nearest point: queries on, near and off the
    surface, inside the shell (cells away from it: the ring search) and far outside the grid."""
    from trackagent.nearest import surface_distances, surface_grid

    rng = np.random.default_rng(4)
    pts = _shell(rng, 800)
    sg = surface_grid(pts, spacing, band)
    assert sg.starts[-1] == len(sg.rows) and (np.diff(sg.starts) >= 0).all()
    queries = np.concatenate([pts[:100] + rng.normal(scale=0.002, size=(100, 3)),
                              pts[100:120],
                              rng.uniform(-0.07, 0.07, size=(300, 3)),
                              rng.normal(scale=0.3, size=(30, 3))])
    np.testing.assert_allclose(surface_distances(queries, sg), _brute(queries, pts)[0], rtol=0, atol=1e-15)


def test_bucket_cells_hold_their_points():
    """``bucket``: every point once, each in the cell of its coordinates; the cell edge grows to
    keep at most 64 cells along an axis; a flat set (one axis without extent) has one layer."""
    from trackagent.nearest import bucket

    rng = np.random.default_rng(2)
    for pts, cell in ((_shell(rng, 400), 0.004), (_shell(rng, 50), 1e-6), (_shell(rng, 80) * [1, 1, 0], 0.01)):
        out, starts, origin, dims, used = bucket(pts, cell)
        assert used >= cell and dims.max() <= 65 and starts[-1] == len(pts)
        assert sorted(map(tuple, out)) == sorted(map(tuple, pts))
        ijk = np.floor((out - origin) / used).astype(int)
        flat = (ijk[:, 0] * dims[1] + ijk[:, 1]) * dims[2] + ijk[:, 2]
        for c in np.flatnonzero(np.diff(starts)):
            assert (flat[starts[c]:starts[c + 1]] == c).all()


def test_pose_error_terms_equal_brute_force():
    """ADD and ADI's terms (the neighbour table, its rows' bound, the grid, the x-sorted search
    where the grid's rings cannot settle a point) equal brute force to float rounding at small
    errors (the table settles all), a few millimetres (the rows' bound), a spin about the
    symmetry axis (every point open, near the surface) and a far estimate (beyond the rings)."""
    from trackagent.geometry import make_transform, rotation_from_axis_angle
    from trackagent.nearest import pose_error_terms, posed_errors

    rng = np.random.default_rng(4)
    ang = rng.uniform(0, 2 * np.pi, 1500)
    can = np.stack([0.05 * np.cos(ang), 0.05 * np.sin(ang), rng.uniform(-0.06, 0.06, 1500)], 1)
    table, reach = neighbour_table(can)
    gt = make_transform(rotation_from_axis_angle(np.array([0.3, -0.2, 0.5])), [0.02, 0.01, 0.8])
    opened = []
    for axis_angle, shift in (([0, 0, 0.002], 0.0005), ([0.05, 0.02, 0], 0.003), ([0, 0, 0.5], 0.001),
                              ([2.0, 0, 0], 0.3)):
        est = gt @ make_transform(rotation_from_axis_angle(np.array(axis_angle)), [shift, 0, 0])
        add, near = pose_error_terms(can, est, gt, table, reach)
        _, _, open_, y, g, _ = posed_errors(can, est, gt, table, reach, 1.0)
        opened.append(open_.mean())
        assert add == pytest.approx(np.linalg.norm(g - y, axis=1).mean(), rel=1e-12)
        np.testing.assert_allclose(near, _brute(g, y)[0], rtol=1e-12, atol=1e-15)
    assert opened[0] == 0 and opened[2] > 0.9 and opened[3] == 1  # each path ran
