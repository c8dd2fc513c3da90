"""The network-free Gauss-Newton tracker (``--tracker gn``, ``trackagent.agent.gn``)."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from trackagent.agent.actions import N_CLASSES, STEPS, largest_step_classes
from trackagent.agent.geo import icp_step
from trackagent.agent.gn import GnConfig, GnUpdater
from trackagent.agent.network import AgentConfig, AgentNet, PolicyOutput
from trackagent.agent.updater import AgentUpdater, default_checkpoint
from trackagent.errors import EvalError
from trackagent.geometry import depth_to_points
from trackagent.run.registry import STEP_SIZE_TRACKERS, TRACKERS, make_updater
from trackagent.score.metrics import add_error
from trackagent.track.loop import TrackerConfig, TrackingLoop
from trackagent.track.reinit import GtSource, parse_reinit_policy
from trackagent.track.updater import UpdateRequest

from conftest import K, box_model, frames_of


class OracleGNPolicy(AgentNet):
    """``GNPolicy`` of ``benchmarks/learning.py`` as it was when issue 16 measured it (commit
    572f7f9), verbatim: the reference that ``--tracker gn`` must reproduce."""

    def forward(self, source, targets):
        weights = torch.ones(source.shape[:2])
        x = icp_step(source, targets[-1], weights, self.config.gn_iterations)
        onehot = lambda c: torch.log_softmax(20.0 * torch.nn.functional.one_hot(c, N_CLASSES).float(), -1)  # noqa: E731
        return PolicyOutput(onehot(largest_step_classes(x[:, :3])), onehot(largest_step_classes(x[:, 3:])),
                            torch.zeros(len(source)), torch.ones(source.shape[:2]))


def _oracle(gn: GnConfig = GnConfig()) -> AgentUpdater:
    """GNPolicy plugged in as the ``ref`` updater, as issue 16 did (same settings as ``gn``)."""
    torch.manual_seed(0)
    return AgentUpdater(OracleGNPolicy(AgentConfig(encoder="geo", fusion="ref", source_points=gn.source_points,
                                                   target_points=gn.target_points, iterations=gn.iterations,
                                                   gn_state=True, gn_iterations=gn.gn_iterations,
                                                   model_grid=gn.model_grid)))


# a small grid keeps the tests fast (the shipped 96^3 grid takes ~1-2 s per object)
SMALL = GnConfig(source_points=64, model_grid=32, iterations=6)


def _track(updater, moving_box, noise=(4.0, 15.0), reinit="none"):
    model, poses, depths = moving_box
    loop = TrackingLoop({1: model}, updater, parse_reinit_policy(reinit), GtSource(),
                        TrackerConfig(init_noise_deg=noise[0], init_noise_mm=noise[1]))
    return loop.track(frames_of(poses, depths), [1])


def test_defaults_are_the_shipped_agents_settings():
    path = default_checkpoint("hybrid")
    if not path.is_file():
        pytest.skip(f"{path} not present")
    assert GnConfig.from_agent(make_updater("trackagent").config) == GnConfig()


def test_gn_tracks_like_gnpolicy_as_ref(moving_box):
    """Same poses, frame by frame, as GNPolicy through the agent's updater on a rendered scene
    from a perturbed start (float32 both; the one-hot policy's step size differs by < 1e-6)."""
    ours, ref = _track(GnUpdater(SMALL, kernel=False), moving_box), _track(_oracle(SMALL), moving_box)
    fast = _track(GnUpdater(SMALL, kernel=True), moving_box)
    assert len(ours) == len(ref) == len(fast) == 12
    for a, b, c in zip(ours, ref, fast):
        oa, ob, oc = a.objects[0], b.objects[0], c.objects[0]
        assert oa.event == ob.event == oc.event == ""
        np.testing.assert_allclose(oa.cam_from_model, ob.cam_from_model, atol=1e-9)
        assert oa.step_size == pytest.approx(ob.step_size, rel=1e-5, abs=1e-7)
        # the compiled kernel: the same steps, to float32 rounding
        np.testing.assert_allclose(oc.cam_from_model, oa.cam_from_model, atol=1e-5)
        assert oc.step_size == pytest.approx(oa.step_size, rel=1e-5, abs=1e-7)
    # and it tracks: the perturbed start is pulled in
    pts = moving_box[0].points
    o0 = ours[0].objects[0]
    add = [add_error(pts, r.objects[0].cam_from_model, r.objects[0].cam_from_model_gt) for r in ours]
    assert add_error(pts, o0.cam_from_model_init, o0.cam_from_model_gt) > 2 * max(add[4:])


def test_gn_batch_matches_gnpolicy_with_the_default_grid_and_cloud_targets():
    a, b = box_model(1), box_model(2, (0.05, 0.05, 0.12))
    rng = np.random.default_rng(3)
    reqs = []
    for m in (a, b):
        gt = np.eye(4)
        gt[:3, 3] = [0.02, -0.01, 0.7]
        start = gt.copy()
        start[:3, 3] += rng.normal(0, 0.01, 3)
        seg = m.points[rng.choice(len(m.points), 90)] @ gt[:3, :3].T + gt[:3, 3]  # fewer than source_points
        reqs.append(UpdateRequest(m, seg, None, start, True))
    for cfg in (GnConfig(model_grid=32), GnConfig(model_grid=0, source_points=64, iterations=4)):
        ours, ref = GnUpdater(cfg, kernel=False).update(reqs), _oracle(cfg).update(reqs)
        fast = GnUpdater(cfg, kernel=True).update(reqs)
        for x, y, z in zip(ours, ref, fast):
            np.testing.assert_allclose(x.cam_from_model, y.cam_from_model, atol=1e-9)
            np.testing.assert_allclose(z.cam_from_model, x.cam_from_model, atol=1e-5)  # the kernel: to rounding
            assert x.inliers.shape == z.inliers.shape == (cfg.source_points,) and 0 < x.info["inlier_fraction"] <= 1
            assert (z.inliers == x.inliers).mean() > 0.95


def test_unquantised_changes_the_result_and_its_steps(moving_box):
    q = _track(GnUpdater(SMALL), moving_box)
    u = _track(GnUpdater(GnConfig(**{**SMALL.to_dict(), "quantise": False})), moving_box)
    diff = max(np.abs(a.objects[0].cam_from_model - b.objects[0].cam_from_model).max() for a, b in zip(q, u))
    assert diff > 1e-5
    assert all(np.isfinite(r.objects[0].cam_from_model).all() for r in u)
    # quantised steps are action values; unquantised ones are not
    up = GnUpdater(GnConfig(**{**SMALL.to_dict(), "quantise": False}), trace_iterations=True)
    model, poses, depths = moving_box
    start = poses[0].copy()
    start[:3, 3] += [0.01, 0, 0]
    seg = depth_to_points(depths[0], K, depths[0] < 0.9)  # the box, not the wall behind it
    req = [UpdateRequest(model, seg[:: max(1, len(seg) // 64)][:64], None, start, True)]
    act = np.abs(up.update(req)[0].iterations[0].info["action"])
    allowed = np.array((0.0, *STEPS))
    assert not np.isin(np.round(act, 5), np.round(allowed, 5)).all()
    qact = np.abs(GnUpdater(SMALL, trace_iterations=True).update(req)[0].iterations[0].info["action"])
    assert np.isin(np.round(qact, 5), np.round(allowed, 5)).all()


def test_step_size_feeds_auto_reinit(moving_box):
    recs = _track(GnUpdater(SMALL), moving_box, reinit="auto:10,0.0,2,0.0000001")
    objs = [r.objects[0] for r in recs]
    assert all(o.step_size is not None and o.step_size_avg is not None for o in objs)
    assert any(o.reinit_reason.startswith("step ") for o in objs)  # a tiny threshold fires


def test_registry_and_config_round_trip():
    assert "gn" in TRACKERS and "gn-unquantised" in TRACKERS and "gn" in STEP_SIZE_TRACKERS
    g, u = make_updater("gn"), make_updater("gn-unquantised", trace_iterations=True)
    assert (g.name, g.config.quantise, u.name, u.config.quantise) == ("gn", True, "gn-unquantised", False)
    assert g.checkpoint is None and u.trace_iterations
    d = json.loads(json.dumps(g.config_dict()))
    assert d["checkpoint"] is None and GnConfig.from_dict(d) == g.config
    with pytest.raises(ValueError, match="model_grid"):
        GnConfig(model_grid=-1)
    with pytest.raises(EvalError, match="not found"):
        make_updater("gn", checkpoint="/nonexistent/agent.pt")


def test_settings_from_an_agent_checkpoint(tmp_path):
    from trackagent.agent.checkpoint import Checkpoint, save_checkpoint

    cfg = AgentConfig(widths=(8, 16, 32), head_width=32, seg_width=8, source_points=48, target_points=64,
                      iterations=3, encoder="geo", gn_state=True, gn_iterations=2, model_grid=24)
    path = save_checkpoint(tmp_path / "a.pt", Checkpoint(cfg, AgentNet(cfg).state_dict()))
    up = make_updater("gn-unquantised", checkpoint=path)
    assert up.config == GnConfig(48, 64, 24, 3, 2, quantise=False)
    assert up.config_dict()["checkpoint"] == str(path) and up.points_per_segment == 48


def test_cli_track_gn_writes_a_run_directory(moving_box, tmp_path):
    """``trackagent track --tracker gn`` on a tiny BOP scene: run directory with the gn config."""
    from typer.testing import CliRunner

    from trackagent.cli.main import app
    from trackagent.score.records import read_records

    root = _tiny_bop(moving_box, tmp_path / "bop")
    run = tmp_path / "run"
    res = CliRunner().invoke(app, ["track", "1", "--dataset", str(root), "--objects", "1", "--model",
                                   str(root / "box.ply"), "--tracker", "gn", "--frames", "all",
                                   "--max-frames", "4", "--init-noise", "3,10", "--out", str(run)],
                             catch_exceptions=False)
    assert res.exit_code == 0, res.output
    for name in ("records.csv", "results.csv", "config.json", "summary.json"):
        assert (run / name).is_file()
    conf = json.loads((run / "config.json").read_text())
    assert conf["tracker"] == "gn" and GnConfig.from_dict(conf["updater"]) == GnConfig()
    assert conf["points_per_segment"] == GnConfig().source_points
    rows = read_records(run)
    assert len(rows) == 4 and all(np.isfinite(r.step_size) for r in rows)
    assert "gn" in json.loads((run / "summary.json").read_text())["trackers"]


def _tiny_bop(moving_box, root):
    """The moving box as BOP scene 1 (object 1, 12 frames) and its mesh ``box.ply`` (mm)."""
    import trimesh

    from trackagent.data.bop import SceneFrame, write_scene
    from trackagent.data.frame import CameraInfo, ObjectAnnotation

    model, poses, depths = moving_box
    write_scene(root / "test" / "000001", [SceneFrame(i, CameraInfo(K, 0.1), np.nan_to_num(d),
                                                      (ObjectAnnotation(1, T),))
                                           for i, (T, d) in enumerate(zip(poses, depths), start=1)])
    trimesh.Trimesh(model.vertices * 1000, model.faces, process=False).export(root / "box.ply")
    return root


def test_sweeps_accept_gn_for_the_step_size_parameters():
    from trackagent.eval.evaluate import EvalConfig
    from trackagent.eval.sweep import SweepConfig, SweepError, _check_trackers, parse_sweep

    sweep = (parse_sweep("step_max=0.01:0.05:3"),)
    for name in ("gn", "gn-unquantised"):
        _check_trackers(SweepConfig(base=EvalConfig(trackers=(name,)), sweeps=sweep, references=()))
    with pytest.raises(SweepError, match="icp reports no step size"):
        _check_trackers(SweepConfig(base=EvalConfig(trackers=("icp",)), sweeps=sweep, references=()))


def test_python_api_tracker_gn(moving_box):
    import trackagent

    model, poses, depths = moving_box
    tracker = trackagent.Tracker.from_checkpoint(models=[model], tracker="gn", init_pose=poses[0])
    with tracker:
        for frame in frames_of(poses[:4], depths[:4]):
            p = tracker.step(frame)[1]
    assert tracker.resolved_config()["tracker"] == "gn" and np.isfinite(p.step_size)
    assert np.linalg.norm(p.cam_from_model[:3, 3] - poses[3][:3, 3]) < 0.01
