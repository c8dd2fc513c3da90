"""Pose-quality signals (trackagent.score.quality) on the tiny rendered box scene."""

import math

import numpy as np
from conftest import K, frames_of

from trackagent.geometry import depth_to_points, make_transform, rotation_from_axis_angle
from trackagent.score.quality import SIGNALS, SurfaceIndex, detector_signals, pose_quality
from trackagent.track.icp import IcpUpdater
from trackagent.track.loop import TrackingLoop
from trackagent.track.reinit import parse_reinit_policy


def _segment(model, pose, depth):
    """The observed points of the box (those within 2 cm of the model at ``pose``)."""
    pts = depth_to_points(depth, K)
    local = (pts - pose[:3, 3]) @ pose[:3, :3]
    inside = np.all(np.abs(local) < np.asarray(model.vertices).max(0) + 0.005, axis=1)
    return pts[inside]


def test_true_pose_explains_the_depth_and_a_wrong_one_does_not(moving_box):
    model, poses, depths = moving_box
    T, depth = poses[3], depths[3]
    seg = _segment(model, T, depth)
    index = SurfaceIndex()
    good = pose_quality(model, T, T, seg, depth, K, len(seg), len(seg), index)
    wrong = make_transform(T[:3, :3] @ rotation_from_axis_angle([0, 0, 0.6]), T[:3, 3] + [0.02, 0, -0.03])
    bad = pose_quality(model, wrong, T, seg, depth, K, len(seg), len(seg), index)
    assert good["fit_5mm"] > 0.9 and good["fit_median_mm"] < 3.0
    assert bad["fit_5mm"] < 0.6 and bad["fit_median_mm"] > good["fit_median_mm"] + 3
    assert good["proj_front"] < 0.02  # the true pose lies on or behind the observed surface
    assert bad["proj_front"] > 0.2  # 3 cm towards the camera: in front of what the sensor saw
    assert good["proj_consistent"] > bad["proj_consistent"]
    assert good["jump_deg"] == 0.0 and good["jump_mm"] == 0.0
    assert math.isclose(bad["jump_deg"], np.degrees(0.6), rel_tol=1e-6)
    assert math.isclose(bad["jump_mm"], np.hypot(20, 30), rel_tol=1e-6)


def test_signals_have_every_name_and_nan_where_missing():
    s = detector_signals(0.8, None, None, 99, {"fit_5mm": 0.5})
    assert set(s) == set(SIGNALS)
    assert math.isnan(s["step"]) and math.isnan(s["proj_front"])
    assert s["fit_5mm"] == 0.5 and math.isclose(s["log_n_points"], math.log(100))


def test_loop_records_signals(moving_box):
    """Every updated object carries the signals (ICP: no step size); no detector, no probability."""
    model, poses, depths = moving_box
    recs = TrackingLoop({1: model}, IcpUpdater(), parse_reinit_policy("none")).track(frames_of(poses, depths), [1])
    for r in recs:
        sig = r.objects[0].signals
        assert set(sig) == set(SIGNALS)
        assert sig["fit_5mm"] > 0.8 and sig["proj_front"] < 0.1  # tracked well (silhouette points may fall on the wall)
        assert math.isnan(sig["step"])  # ICP reports no step size
        assert r.objects[0].p_lost is None  # no detector


def test_projection_counts_equal_the_numpy_projection():
    """The compiled projection of ``pose_quality`` counts what numpy's arrays give: points
    behind the camera, outside the image, on missing depth, consistent and in front."""
    from trackagent.geometry import make_transform, rotation_from_axis_angle, transform_points
    from trackagent.score.kernels import projection_counts

    rng = np.random.default_rng(11)
    K = np.array([[500.0, 0, 160.3], [0, 505.0, 119.7], [0, 0, 1]])
    behind = outside = 0
    for trial in range(20):
        pts = rng.normal(scale=0.08, size=(600, 3))
        T = make_transform(rotation_from_axis_angle(rng.normal(size=3)),
                           [rng.uniform(-0.2, 0.2), rng.uniform(-0.2, 0.2), rng.uniform(0.02, 0.8)])
        depth = rng.uniform(0.2, 1.0, size=(240, 320)).astype(np.float32)
        depth[rng.random(depth.shape) < 0.2] = 0
        cam = transform_points(T, pts)
        z = cam[:, 2]
        front = z > 1e-3
        u = np.full(len(cam), -1)
        v = np.full(len(cam), -1)
        u[front] = np.floor(K[0, 0] * cam[front, 0] / z[front] + K[0, 2] + 0.5)
        v[front] = np.floor(K[1, 1] * cam[front, 1] / z[front] + K[1, 2] + 0.5)
        inside = front & (u >= 0) & (u < 320) & (v >= 0) & (v < 240)
        obs = np.zeros(len(cam))
        obs[inside] = depth[v[inside], u[inside]]
        valid = inside & (obs > 0)
        dz = obs[valid] - z[valid]
        expected = (int(valid.sum()), int((np.abs(dz) < 0.01).sum()), int((dz > 0.02).sum()))
        assert projection_counts(T, pts, depth, K, 0.01, 0.02) == expected
        behind += int((~front).sum())
        outside += int((front & ~inside).sum())
    assert behind and outside


def test_fit_and_jump_equal_the_numpy_formulas():
    """``fit_numbers`` and ``jump`` (compiled) give what numpy gives: the segment taken into the
    model frame by the inverse pose, its distances to the model's surface points (brute force
    here), their fraction under 5 mm and median; the update's angle and translation."""
    from trackagent.data.objects import ycbv_object
    from trackagent.geometry import invert_transform, rotation_angle, transform_points
    from trackagent.score.kernels import fit_numbers, jump
    from trackagent.score.quality import SurfaceIndex

    rng = np.random.default_rng(5)
    model = ycbv_object(2)
    sg = SurfaceIndex().grid(model)
    g = sg.grid
    for n in (1, 128, 1024):
        pose = make_transform(rotation_from_axis_angle(rng.normal(size=3)), [0.01, -0.03, 0.7])
        local = model.points[rng.integers(len(model.points), size=n)] + rng.normal(scale=0.004, size=(n, 3))
        seg = transform_points(pose, local)
        d = np.sqrt(((transform_points(invert_transform(pose), seg)[:, None] - model.points[None]) ** 2).sum(-1).min(1))
        fit, median = fit_numbers(pose, seg, sg.origin, sg.dims, sg.cell, sg.starts, sg.rows, sg.cands, g.points,
                                  g.starts, g.origin, g.dims, g.cell, 0.005)
        assert fit == (d < 0.005).mean() and math.isclose(median, np.median(d), rel_tol=1e-9)
        start = make_transform(rotation_from_axis_angle(rng.normal(size=3) * 0.1), pose[:3, 3] + rng.normal(size=3) * 0.01)
        deg, mm = jump(start, pose)
        delta = invert_transform(start) @ pose
        assert math.isclose(deg, np.degrees(rotation_angle(delta[:3, :3])), rel_tol=1e-9, abs_tol=1e-9)
        assert math.isclose(mm, np.linalg.norm(pose[:3, 3] - start[:3, 3]) * 1000, rel_tol=1e-12)
