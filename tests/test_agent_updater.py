"""The agent as a pose updater of the tracking loop."""

from __future__ import annotations

import numpy as np
import torch
from conftest import box_model, frames_of

from trackagent.agent.network import AgentConfig, AgentNet
from trackagent.agent.updater import AgentUpdater
from trackagent.track.loop import TrackingLoop
from trackagent.track.reinit import GtSource, parse_reinit_policy
from trackagent.track.updater import UpdateRequest

CFG = AgentConfig(widths=(8, 16, 32), head_width=32, seg_width=8, source_points=64, target_points=64,
                  iterations=4)


def _updater(trace=False):
    torch.manual_seed(0)
    return AgentUpdater(AgentNet(CFG), trace_iterations=trace)


def test_batch_of_objects_with_iteration_records():
    up = _updater(trace=True)
    a, b = box_model(1), box_model(2, (0.05, 0.05, 0.12))
    pose = np.eye(4)
    pose[2, 3] = 0.7
    reqs = [UpdateRequest(m, m.points[:100] @ pose[:3, :3].T + pose[:3, 3], None, pose, True) for m in (a, b)]
    res = up.update(reqs)
    assert len(res) == 2
    for r in res:
        assert r.cam_from_model.shape == (4, 4) and np.isfinite(r.cam_from_model).all()
        assert np.allclose(r.cam_from_model[:3, :3] @ r.cam_from_model[:3, :3].T, np.eye(3), atol=1e-5)
        assert len(r.iterations) == 4 and r.inliers.shape == (64,)
        it = r.iterations[-1].info
        assert it["rotation_probs"].shape == (3, 11) and len(it["action"]) == 6
        assert np.allclose(it["rotation_probs"].sum(-1), 1, atol=1e-5)
        # the step size is the expected |step| of the last iteration's distributions, six axes
        mags = np.abs(np.asarray(it["rotation_steps"]))
        expected = (it["rotation_probs"] * mags).sum() + (it["translation_probs"] * np.abs(it["translation_steps"])).sum()
        assert np.isclose(r.step_size, expected, rtol=1e-5) and np.isclose(r.iterations[-1].step_size, expected, rtol=1e-5)
        assert 0 < r.step_size < 6 * mags.max()
        assert np.allclose(r.iterations[-1].cam_from_model, r.cam_from_model)


def test_untraced_updates_match_traced_ones():
    a = box_model(1)
    pose = np.eye(4)
    pose[2, 3] = 0.7
    req = [UpdateRequest(a, a.points[:64] @ pose[:3, :3].T + pose[:3, 3], None, pose, True)]
    assert np.allclose(_updater(True).update(req)[0].cam_from_model, _updater(False).update(req)[0].cam_from_model)


def test_agent_tracks_a_tiny_scene_with_auto_reinit(moving_box):
    model, poses, depths = moving_box
    up = _updater()
    tracker = TrackingLoop({1: model}, up, parse_reinit_policy("auto:10,0.2,2,0.0001"), GtSource())
    assert tracker.config.points_per_segment == 64  # the updater's input size
    recs = tracker.track(frames_of(poses, depths), [1])
    assert len(recs) == 12
    objs = [r.objects[0] for r in recs]
    assert all(np.isfinite(o.cam_from_model).all() and o.event == "" for o in objs)
    assert all(o.step_size is not None and o.step_size_avg is not None for o in objs)
    # an untrained agent always proposes steps: the uncertainty trigger fires as soon as its
    # window (2 frames after the init) is full, then the window restarts
    assert objs[0].reinit_reason == "init" and not objs[1].reinit
    assert objs[2].reinit_reason.startswith("step ") and not objs[3].reinit
    assert objs[4].reinit_reason.startswith("step ")


def test_dense_previous_segment_reaches_a_dense_agent_only(moving_box):
    """With ``dense_prev`` the loop hands the agent the previous frame's points with their
    pixel-grid normals (none after the init), and the agent's P_{t-1} is that cloud in the
    normalised frame, normals unit length; other updaters get nothing and track as before."""
    from dataclasses import replace

    from trackagent.agent.align import clouds, norm_from_model, to_normalised

    model, poses, depths = moving_box
    torch.manual_seed(0)
    up = AgentUpdater(AgentNet(replace(CFG, encoder="geo", gn_state=True, dense_prev=48)))
    assert up.dense_prev_points == 48
    seen, inner = [], up.update
    up.update = lambda reqs: (seen.append(reqs[0]), inner(reqs))[1]
    TrackingLoop({1: model}, up, parse_reinit_policy("every:3")).track(frames_of(poses[:6], depths[:6]), [1])
    assert [r.prev_dense is None for r in seen] == [True, False, False, True, False, False]
    req = seen[1]
    assert req.prev_dense.shape == (48, 6)
    assert np.allclose(np.linalg.norm(req.prev_dense[:, 3:], axis=1), 1.0)
    assert (req.prev_dense[:, 3:] * req.prev_dense[:, :3]).sum(1).max() < 0  # facing the camera
    e = up.bank.get(model)
    _, prev = clouds(e, req.cam_from_model, req.segment, req.prev_segment, 64, np.random.default_rng(0), 48,
                     req.prev_dense)
    assert prev.shape == (48, 6)
    assert np.allclose(prev[:, :3], to_normalised(norm_from_model(model), req.cam_from_model, req.prev_dense[:, :3]))
    assert np.allclose(np.linalg.norm(prev[:, 3:], axis=1), 1.0)
    # the box's faces: in the model frame every normal is (close to) an axis
    assert np.abs(prev[:, 3:]).max(1).min() > 0.9
    _, first = clouds(e, req.cam_from_model, req.segment, None, 64, np.random.default_rng(0), 48, None)
    assert first.shape == (48, 6)  # after a (re)init: O_t's points and mesh normals
    plain = []
    inner_plain = (p := _updater()).update
    p.update = lambda reqs: (plain.append(reqs[0]), inner_plain(reqs))[1]
    TrackingLoop({1: model}, p, parse_reinit_policy("none")).track(frames_of(poses[:3], depths[:3]), [1])
    assert p.dense_prev_points == 0 and all(r.prev_dense is None for r in plain)
