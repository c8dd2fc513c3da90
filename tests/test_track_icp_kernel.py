"""The compiled point-to-plane ICP (``trackagent.track.icp_kernel``) against Open3D's own
``registration_icp``, the same algorithm: equal up to rounding, stage by stage."""

import numpy as np
import pytest
from conftest import box_model, frames_of
from scipy.spatial.transform import Rotation

from trackagent.geometry import invert_transform
from trackagent.track.icp import IcpConfig
from trackagent.track.icp_kernel import icp_point_to_plane, icp_stages, update_matrix
from trackagent.track.loop import TrackingLoop
from trackagent.track.reinit import parse_reinit_policy
from trackagent.track.updater import UpdateRequest


def _request(model, seed, noise_mm=1.0, rot_deg=3.0, shift_mm=8.0, background=0):
    """A segment of the model's front half under a random pose (1,024 points, sensor noise,
    optionally some background points), and a perturbed start."""
    rng = np.random.default_rng(seed)
    gt = np.eye(4)
    gt[:3, :3] = Rotation.random(random_state=seed).as_matrix()
    gt[:3, 3] = [0.03, -0.02, 0.7]
    pts = model.points @ gt[:3, :3].T + gt[:3, 3]
    pts = pts[pts[:, 2] < np.median(pts[:, 2])]
    seg = pts[rng.choice(len(pts), 1024 - background)] + rng.normal(scale=noise_mm / 1000, size=(1024 - background, 3))
    if background:
        seg = np.concatenate([seg, gt[:3, 3] + rng.uniform(-0.15, 0.15, size=(background, 3))])
    init = gt.copy()
    init[:3, :3] = Rotation.from_rotvec(np.deg2rad(rot_deg) * rng.normal(size=3) / np.sqrt(3)).as_matrix() @ gt[:3, :3]
    init[:3, 3] += rng.normal(scale=shift_mm / 1000 / np.sqrt(3), size=3)
    return UpdateRequest(model, seg.astype(np.float32), None, init, False)


@pytest.mark.parametrize("background", [0, 100])
def test_compiled_engine_equals_open3d(background):
    """Same poses (to 1e-9), fitness, RMSE and inliers as Open3D from perturbed starts: the
    searches are both exact, so only the summation order and the 6x6 solve differ."""
    model = box_model()
    compiled, o3d = IcpConfig().build(), IcpConfig(engine="open3d").build("icp-open3d")
    for seed in range(4):
        req = _request(model, seed, background=background)
        a, b = compiled.update([req])[0], o3d.update([req])[0]
        np.testing.assert_allclose(a.cam_from_model, b.cam_from_model, atol=1e-9)
        assert a.info["fitness"] == b.info["fitness"] and a.info["fitness"] > 0.85
        assert a.info["rmse"] == pytest.approx(b.info["rmse"], rel=1e-9)
        np.testing.assert_array_equal(a.inliers, b.inliers)
        assert not np.allclose(a.cam_from_model, req.cam_from_model, atol=1e-4)  # it moved


def test_traced_iterations_equal_open3d_and_end_where_one_call_ends():
    """The viewer's iteration level (one update per call) agrees with Open3D call for call, and
    with the stages run in one call at the end (to rounding)."""
    model = box_model()
    req = _request(model, 7)
    traced = IcpConfig(trace_iterations=True).build().update([req])[0]
    ref = IcpConfig(trace_iterations=True, engine="open3d").build("icp-open3d").update([req])[0]
    assert len(traced.iterations) == len(ref.iterations) == 3 * IcpConfig().iterations
    for x, y in zip(traced.iterations, ref.iterations):
        np.testing.assert_allclose(x.cam_from_model, y.cam_from_model, atol=1e-9)
        assert x.info["stage"] == y.info["stage"]
    whole = IcpConfig().build().update([req])[0]
    np.testing.assert_allclose(traced.cam_from_model, whole.cam_from_model, atol=1e-6)


def test_stages_in_one_call_equal_stage_by_stage():
    model = box_model()
    up = IcpConfig().build()
    index = up._index(model)
    req = _request(model, 3)
    src = np.asarray(req.segment, dtype=np.float64)
    T = invert_transform(req.cam_from_model)
    radii = (0.03, 0.015, 0.0075)
    for r in radii:
        T, fitness, rmse, corr, done = icp_point_to_plane(src, T, r, 15, *index)
        assert 1 <= done <= 15
    S, f, e, c, kept = icp_stages(src, invert_transform(req.cam_from_model), np.array(radii), 15, 0.05, *index)
    assert kept == 3
    np.testing.assert_allclose(S, T, atol=1e-12)
    assert (f, e) == pytest.approx((fitness, rmse), rel=1e-12)
    np.testing.assert_array_equal(c, corr)


def test_a_stage_below_min_fitness_ends_the_run_and_keeps_the_start():
    model = box_model()
    up = IcpConfig(min_fitness=1.01).build()  # no stage can reach it
    req = _request(model, 1)
    out = up.update([req])[0]
    np.testing.assert_allclose(out.cam_from_model, req.cam_from_model, atol=1e-12)
    assert out.inliers is None and out.info["fitness"] == 0.0 and np.isnan(out.info["rmse"])
    far = UpdateRequest(model, (req.segment + np.float32(5.0)), None, req.cam_from_model, False)
    assert IcpConfig().build().update([far])[0].inliers is None  # nothing within 3 cm: no stage kept


def test_update_matrix_is_rz_ry_rx():
    rng = np.random.default_rng(0)
    for _ in range(5):
        x = rng.normal(scale=0.3, size=6)
        M = update_matrix(x)
        np.testing.assert_allclose(M[:3, :3], Rotation.from_euler("ZYX", x[2::-1]).as_matrix(), atol=1e-14)
        np.testing.assert_array_equal(M[:3, 3], x[3:])


def test_compiled_icp_tracks_the_moving_box(moving_box):
    """Both engines track the rendered moving box to the same poses."""
    model, poses, depths = moving_box
    out = {}
    for engine in ("compiled", "open3d"):
        recs = TrackingLoop({1: model}, IcpConfig(engine=engine).build(), parse_reinit_policy("none")).track(
            frames_of(poses, depths), [1])
        out[engine] = np.stack([r.objects[0].cam_from_model for r in recs])
    np.testing.assert_allclose(out["compiled"], out["open3d"], atol=1e-7)
    err = np.linalg.norm(out["compiled"][:, :3, 3] - np.stack(poses)[:, :3, 3], axis=1)
    assert err.max() < 0.004


def test_unknown_engine_is_refused():
    with pytest.raises(ValueError, match="engine"):
        IcpConfig(engine="gpu")
