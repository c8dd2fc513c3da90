import numpy as np
import pytest

from trackagent.geometry import make_transform, rotation_from_axis_angle
from trackagent.score.metrics import add_error, adi_error, auc, auc_curve


def test_add_translation_is_exact():
    pts = np.random.default_rng(0).normal(size=(200, 3))
    T = np.eye(4)
    assert add_error(pts, make_transform(np.eye(3), [0.003, 0.004, 0]), T) == pytest.approx(0.005)
    assert adi_error(pts, T, T) == 0.0


def test_adi_ignores_symmetry_rotation():
    # points on a circle about z: rotating about z maps the set onto itself
    ang = np.linspace(0, 2 * np.pi, 360, endpoint=False)
    pts = np.stack([np.cos(ang), np.sin(ang), np.zeros_like(ang)], 1) * 0.05
    R = make_transform(rotation_from_axis_angle([0, 0, np.deg2rad(5)]), [0, 0, 0])
    assert add_error(pts, R, np.eye(4)) > 0.004
    assert adi_error(pts, R, np.eye(4)) < 1e-4


def test_adi_matches_brute_force():
    rng = np.random.default_rng(3)
    pts = rng.normal(size=(80, 3)) * 0.05
    est = make_transform(rotation_from_axis_angle([0.1, 0.2, -0.1]), [0.01, 0, 0.02])
    e = pts @ est[:3, :3].T + est[:3, 3]
    brute = np.min(np.linalg.norm(pts[:, None] - e[None], axis=-1), axis=1).mean()
    assert adi_error(pts, est, np.eye(4)) == pytest.approx(brute)


def test_auc_hand_computed_and_brute_force():
    assert auc([0.0]) == pytest.approx(100.0)
    assert auc([0.05]) == pytest.approx(50.0)
    assert auc([0.2, np.inf, np.nan]) == 0.0
    assert auc([0.0, 0.1]) == pytest.approx(50.0)
    assert np.isnan(auc([]))
    errors = np.random.default_rng(4).uniform(0, 0.15, size=500)
    thr, acc = auc_curve(errors, steps=20000)
    assert 100 * np.trapezoid(acc, thr) / 0.1 == pytest.approx(auc(errors), abs=0.05)


def test_bad_shapes_rejected():
    with pytest.raises(ValueError, match=r"\(N, 3\)"):
        add_error(np.zeros((4, 2)), np.eye(4), np.eye(4))


# ------------------------------------------------------------------ parity with the references
# Reference implementations written from the published formulas, in the references' own
# conventions: bop_toolkit_lib/pose_error.py (R, t with t (3, 1), points (n, 3)) and the YCB-Video
# toolbox's evaluate_poses_keyframe.m / plot_accuracy_keyframe.m (RT (3, 4), points (3, n)).

def _bop_transform(pts, R, t):
    return (R @ pts.T + t.reshape(3, 1)).T


def _bop_add(R_e, t_e, R_g, t_g, pts):
    return np.linalg.norm(_bop_transform(pts, R_e, t_e) - _bop_transform(pts, R_g, t_g), axis=1).mean()


def _bop_adi(R_e, t_e, R_g, t_g, pts):
    from scipy.spatial import cKDTree

    dist, _ = cKDTree(_bop_transform(pts, R_e, t_e)).query(_bop_transform(pts, R_g, t_g), k=1)
    return dist.mean()


def _toolbox_add(RT_e, RT_g, pts_3n):
    hom = np.vstack([pts_3n, np.ones((1, pts_3n.shape[1]))])
    diff = RT_e @ hom - RT_g @ hom
    return np.mean(np.sqrt(np.sum(diff ** 2, axis=0)))


def _toolbox_adi(RT_e, RT_g, pts_3n):
    hom = np.vstack([pts_3n, np.ones((1, pts_3n.shape[1]))])
    est, gt = (RT_e @ hom).T, (RT_g @ hom).T
    d2 = ((gt[:, None, :] - est[None, :, :]) ** 2).sum(-1)  # exhaustive nearest neighbour
    return np.mean(np.sqrt(d2.min(axis=1)))


def _toolbox_vocap(errors, max_distance=0.1):
    """plot_accuracy_keyframe.m, line by line: D(D > max) = inf; d = sort(D); accuracy =
    cumsum(ones)/n; VOCap(d, accuracy) * 100 (MATLAB's 1-based loops kept as written)."""
    D = [float(x) if np.isfinite(x) else np.inf for x in errors]
    D = [np.inf if x > max_distance else x for x in D]
    d = sorted(D)
    n = len(d)
    accuracy = [(k + 1) / n for k in range(n)]
    rec = [x for x in d if np.isfinite(x)]
    prec = [a for x, a in zip(d, accuracy) if np.isfinite(x)]
    mrec = [0.0] + rec + [0.1]
    mpre = [0.0] + prec + [prec[-1]]
    for i in range(2, len(mpre) + 1):  # for i = 2:numel(mpre)
        mpre[i - 1] = max(mpre[i - 1], mpre[i - 2])
    idx = [i + 1 for i in range(1, len(mrec)) if mrec[i] != mrec[i - 1]]  # find(...) + 1, 1-based
    ap = sum((mrec[i - 1] - mrec[i - 2]) * mpre[i - 1] for i in idx) * 10
    return ap * 100


def _random_poses(rng, n):
    from trackagent.geometry import rotation_from_axis_angle

    for _ in range(n):
        gt = make_transform(rotation_from_axis_angle(rng.normal(size=3)), rng.uniform(-0.2, 0.2, 3) + [0, 0, 0.8])
        d = make_transform(rotation_from_axis_angle(rng.normal(scale=0.2, size=3)), rng.normal(scale=0.02, size=3))
        yield gt @ d, gt


@pytest.mark.parametrize("obj_id", [1, 6, 13, 20])
def test_per_sample_errors_match_bop_toolkit_and_ycb_toolbox(obj_id):
    from trackagent.data.objects import ycbv_object
    from trackagent.score.metrics import EVAL_POINTS, evaluation_points

    pts = evaluation_points(ycbv_object(obj_id))
    assert pts.shape == (EVAL_POINTS, 3)
    for est, gt in _random_poses(np.random.default_rng(obj_id), 5):
        add_mm, adi_mm = 1000 * add_error(pts, est, gt), 1000 * adi_error(pts, est, gt)
        args = (est[:3, :3], est[:3, 3], gt[:3, :3], gt[:3, 3], pts)
        assert abs(add_mm - 1000 * _bop_add(*args)) < 0.0005
        assert abs(adi_mm - 1000 * _bop_adi(*args)) < 0.0005
        assert abs(add_mm - 1000 * _toolbox_add(est[:3], gt[:3], pts.T)) < 0.0005
        assert abs(adi_mm - 1000 * _toolbox_adi(est[:3], gt[:3], pts.T)) < 0.0005


def test_vocap_is_the_toolbox_number():
    from trackagent.score.metrics import vocap_auc

    rng = np.random.default_rng(7)
    cases = [rng.uniform(0, 0.15, 300), rng.exponential(0.02, 1000), [0.0, 0.05], [0.1, 0.2, np.inf],
             [0.03, 0.03, 0.03, 0.08, np.nan], np.round(rng.uniform(0, 0.12, 500), 3)]  # ties, NaN = lost
    for errors in cases:
        assert vocap_auc(errors) == pytest.approx(_toolbox_vocap(errors), abs=1e-9)
    assert vocap_auc([0.2, np.inf]) == 0.0 and np.isnan(vocap_auc([]))


def test_vocap_exceeds_the_exact_area_by_the_largest_error_over_n():
    from trackagent.score.metrics import vocap_auc

    e = np.random.default_rng(8).uniform(0, 0.15, 400)  # no ties
    d_max = e[e <= 0.1].max()
    assert vocap_auc(e) - auc(e) == pytest.approx(100 * d_max / (0.1 * len(e)), abs=1e-9)


def test_add_s_uses_adi_for_the_symmetric_objects_only():
    from trackagent.score.metrics import ADDS_SYMMETRIC_IDS, add_s_errors

    assert ADDS_SYMMETRIC_IDS == {13, 16, 19, 20, 21}
    np.testing.assert_array_equal(add_s_errors([1, 13, 21, 6], [5.0, 5.0, 5.0, 5.0], [1.0, 1.0, 1.0, 1.0]),
                                  [5.0, 1.0, 1.0, 5.0])


def test_evaluation_points_are_fixed_and_not_the_tracker_points():
    from trackagent.data.objects import MODEL_POINTS, ycbv_object
    from trackagent.score.metrics import evaluation_points

    m = ycbv_object(6)
    a, b = evaluation_points(m), evaluation_points(ycbv_object(6))
    np.testing.assert_array_equal(a, b)
    assert len(m.points) == MODEL_POINTS and len(a) != MODEL_POINTS


def test_pose_errors_fast_adi_equals_adi_error():
    """``pose_errors_mm`` 's ADD and ADI (the neighbour table, then the x-sorted search) equal
    ``add_error`` / ``adi_error`` (a k-d tree of the estimate-posed points) to float rounding:
    small and large errors (both searches), estimates that are not quite orthonormal (float32
    updaters), a point set with exact ties (a circle), and a degenerate estimate."""
    from trackagent.data.objects import ycbv_object
    from trackagent.geometry import perturb_transform
    from trackagent.score.metrics import _indexed_errors, _point_index, evaluation_points, pose_errors_mm

    rng = np.random.default_rng(7)
    model = ycbv_object(5)
    pts = evaluation_points(model)
    ang = np.linspace(0, 2 * np.pi, 300, endpoint=False)
    circle = np.stack([np.cos(ang), np.sin(ang), np.zeros_like(ang)], 1) * 0.05
    for points in (pts, circle):
        for deg, mm in ((0.2, 0.2), (1, 2), (5, 10), (30, 50), (180, 400)):
            gt = make_transform(rotation_from_axis_angle(rng.normal(size=3)), [0.05, -0.02, 0.9])
            est = perturb_transform(gt, deg, mm / 1000, rng)
            est[:3, :3] *= 1 + rng.normal(size=(3, 3)) * 1e-5
            ref = add_error(points, est, gt), adi_error(points, est, gt)
            got = (np.array(pose_errors_mm(model, est, gt)) / 1000 if points is pts
                   else _indexed_errors(_point_index(points), est, gt))
            assert got == pytest.approx(ref, rel=1e-12, abs=1e-15)
    flat = np.diag([1.0, 1.0, 0.0, 1.0])  # singular 3x3 part: every point on the plane z = 0
    assert _indexed_errors(_point_index(circle), flat, np.eye(4))[1] == pytest.approx(adi_error(circle, flat, np.eye(4)))


def test_pose_errors_table_and_search_paths_both_run():
    """The neighbour table settles every point at a tracking error and none at a 400 mm one
    (the sorted search then does all), so the test above exercises both."""
    from trackagent.data.objects import ycbv_object
    from trackagent.geometry import perturb_transform
    from trackagent.nearest import posed_errors
    from trackagent.score.metrics import _error_index

    rng = np.random.default_rng(3)
    pts, table, reach = _error_index(ycbv_object(5))
    gt = make_transform(rotation_from_axis_angle(rng.normal(size=3)), [0.05, -0.02, 0.9])
    small, large = perturb_transform(gt, 1, 0.002, rng), perturb_transform(gt, 180, 0.4, rng)
    assert not posed_errors(pts, small, gt, table, reach, 1.0)[2].any()
    assert posed_errors(pts, large, gt, table, reach, 1.0)[2].all()
