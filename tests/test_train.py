"""Training: pools and trajectories, a BC step, rewards / GAE / buffers, `train` end to end."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import torch

from trackagent.data.objects import ycbv_object
from trackagent.geometry import make_transform, rotation_from_axis_angle
from trackagent.train import TrainConfig, TrainError, train
from trackagent.train.config import TRAIN_AGENT
from trackagent.train.data import ScenePools, TrajectorySampler, scene_pools
from trackagent.train.ppo import (
    REWARD_CLOSER,
    REWARD_EQUAL,
    REWARD_FARTHER,
    ReplayBuffer,
    Transition,
    chamfer,
    gae,
    step_reward,
)
from trackagent.train.trainer import _Trainer

REPO = Path(__file__).resolve().parents[1]

TINY_AGENT = replace(TRAIN_AGENT, widths=(8, 16, 32), head_width=32, source_points=32, target_points=32,
                     iterations=3, model_grid=16)  # the surface-grid path, 16^3 cells (the shipped 96^3: ~1 s per object)
TINY = dict(agent=TINY_AGENT, trajectory_frames=3, max_stride=2, scenes=1, val_scenes=1, scene_frames=6, epochs=1,
            batches_per_epoch=2, batch_size=2, val_trajectories=2, buffer_size=8, threads=1, probe_samples=3)


def _pools(T=8, obj=2) -> ScenePools:
    """A hand-made scene: object 2 sliding in front of the camera, surface points as the
    observation and a few background points."""
    m = ycbv_object(obj)
    rng = np.random.default_rng(0)
    gt = np.stack([make_transform(rotation_from_axis_angle([0, 0.02 * t, 0]), [0.01 * t, 0, 0.8])
                   for t in range(T)])[:, None]
    fg = np.stack([(m.points[rng.choice(len(m.points), 64)] @ g[0, :3, :3].T + g[0, :3, 3]) for g in gt])[:, None]
    bg = fg + rng.normal(scale=0.05, size=fg.shape)
    n = np.full((T, 1), 64, np.int32)
    return ScenePools(1, np.array([obj]), gt, fg.astype(np.float32), bg[:, :, :16].astype(np.float32), n,
                      np.full((T, 1), 16, np.int32))


def test_sampler_draws_foreground_and_background():
    s = TrajectorySampler([_pools()], length=3, points=20, fg_fraction=0.8, max_stride=2)
    b = s.sample(np.random.default_rng(1), 5)
    assert b.segments.shape == (5, 3, 20, 3) and b.gt.shape == (5, 3, 4, 4)
    assert b.labels.sum(-1).tolist() == [[16] * 3] * 5
    with pytest.raises(ValueError, match="no trajectory fits"):
        TrajectorySampler([_pools(T=2)], length=3, points=20)


def test_dense_draws_with_normals_leave_the_segments_unchanged():
    """With ``dense_points`` each frame also gets a (M, 6) draw with the pools' normals, at the
    same foreground share; the segments are the ones drawn without it."""
    pools = _pools()
    pools.fg_normals = np.tile([0.0, 0.0, -1.0], (*pools.fg.shape[:3], 1)).astype(np.float32)
    pools.bg_normals = np.tile([1.0, 0.0, 0.0], (*pools.bg.shape[:3], 1)).astype(np.float32)
    plain = TrajectorySampler([pools], length=3, points=20, max_stride=2).sample(np.random.default_rng(1), 4)
    dense = TrajectorySampler([pools], length=3, points=20, max_stride=2, dense_points=50).sample(
        np.random.default_rng(1), 4)
    assert np.array_equal(plain.segments, dense.segments) and plain.dense is None
    assert dense.dense.shape == (4, 3, 50, 6)
    assert (dense.dense[..., 5] == -1).sum(-1).tolist() == [[40] * 3] * 4  # 80 % foreground, their normals
    assert np.allclose(dense.dense[:, :, 40:, 3:], [1.0, 0.0, 0.0])
    with pytest.raises(ValueError, match="normals"):
        TrajectorySampler([_pools()], length=3, points=20, dense_points=50)


def test_pools_keep_pixel_normals_and_round_trip(tmp_path, moving_box):
    """``PoolConfig(normals=True)``: every pool point gets its depth pixel's normal (the
    rendered box: unit, facing the camera); the cache file keeps them, an older file loads
    without."""
    from conftest import K, frames_of

    from trackagent.data.bop import SceneFrame
    from trackagent.data.frame import CameraInfo
    from trackagent.train.data import PoolConfig, frame_pools

    model, poses, depths = moving_box
    frames = [SceneFrame(f.im_id, CameraInfo(K, 0.1), f.depth, f.gt, ((f.depth > 0) & (f.depth < 0.9),))
              for f in frames_of(poses[:2], depths[:2])]
    p = frame_pools(1, [1], frames, 2, PoolConfig(normals=True, fg_points=64, bg_points=16),
                    np.random.default_rng(0))
    assert p.fg_normals.shape == (2, 1, 64, 3)
    assert np.allclose(np.linalg.norm(p.fg_normals, axis=-1), 1.0, atol=1e-3)
    assert ((p.fg_normals * p.fg).sum(-1) < 0).all()
    p.save(tmp_path / "p.npz")
    back = ScenePools.load(tmp_path / "p.npz")
    assert np.allclose(back.fg_normals, p.fg_normals, atol=1e-3)
    q = frame_pools(1, [1], frames, 2, PoolConfig(fg_points=64, bg_points=16), np.random.default_rng(0))
    assert np.array_equal(q.fg, p.fg)  # the same points, drawn the same way
    q.save(tmp_path / "q.npz")
    assert ScenePools.load(tmp_path / "q.npz").fg_normals is None


def test_test_scene_ids_are_refused():
    from trackagent.data.synth import SynthConfig
    from trackagent.train.data import PoolConfig

    with pytest.raises(ValueError, match="YCB-V test video"):
        scene_pools(50, SynthConfig(split="train"), PoolConfig())


def test_a_training_step_reduces_the_bc_loss():
    torch.manual_seed(0)
    cfg = TrainConfig(**{**TINY, "seg_coef": 0.0, "buffer_fraction": 0.0, "lr": 3e-3, "frame_rot_deg": 0.0,
                         "frame_trans_m": 0.0})
    from trackagent.agent.network import AgentNet

    trainer = _Trainer(cfg, AgentNet(cfg.agent), None)
    batch = TrajectorySampler([_pools()], 3, 32, max_stride=1).sample(np.random.default_rng(0), 2)
    losses = []
    for _ in range(25):
        acc: dict = {}
        trainer.batch(batch, 1.0, np.random.default_rng(0), acc)  # expert actions: a fixed trajectory
        losses.append(np.mean(acc["bc_loss"]))
    assert np.mean(losses[-3:]) < 0.8 * losses[0]


def test_rewards_gae_and_buffer():
    before, after = torch.tensor([1.0, 1.0, 1.0]), torch.tensor([0.5, 1.0, 2.0])
    assert step_reward(before, after).tolist() == pytest.approx([REWARD_CLOSER, REWARD_EQUAL, REWARD_FARTHER])
    a = torch.randn(2, 10, 3)
    assert torch.allclose(chamfer(a, a), torch.zeros(2))
    adv, ret = gae(torch.ones(1, 3), torch.zeros(1, 3), gamma=1.0, lam=1.0)
    assert adv.tolist() == [[3.0, 2.0, 1.0]] and torch.equal(adv, ret)
    buf = ReplayBuffer(5)
    t = Transition(*(torch.zeros(3, 2) for _ in range(9)))
    buf.add(t)
    assert not buf.full
    buf.add(t)
    assert buf.full and len(buf) == 5
    assert len(buf.drain().rot) == 5 and len(buf) == 0


@pytest.mark.slow  # starts processes or trains
def test_train_runs_a_tiny_epoch_and_resumes(tmp_path, train_scene_cache):
    cfg = TrainConfig(**TINY)
    calls = []
    final = train(cfg, tmp_path, progress=lambda *a: calls.append(a[0]), cache_dir=train_scene_cache)
    assert final.is_file() and (tmp_path / "last.pt").is_file() and {"scenes", "batches", "epoch"} <= set(calls)
    lines = [json.loads(ln) for ln in (tmp_path / "log.jsonl").read_text().splitlines()]
    assert len(lines) == 1 and "bc_loss" in lines[0] and "val_add_auc_low" in lines[0] and "val_add_auc_high" in lines[0]
    # the learning benchmark (with its interval), the agent steps seen and the throughput are logged every epoch
    assert len(lines[0]["probe_rot_sign_acc_ci"]) == 2 and lines[0]["probe_samples"] == 3
    assert lines[0]["steps"] == 2 * 2 * 3 * 3 and lines[0]["steps_per_s"] > 0
    from trackagent.agent.checkpoint import load_checkpoint, save_checkpoint

    ck = load_checkpoint(final)
    assert ck.optimizer is None and ck.stats["epoch"] == 1 and TrainConfig.from_dict(ck.train_config) == cfg
    assert ck.train_config["agent"] == ck.agent.to_dict()  # one tree: the network inside the run's config
    # resume from a last.pt in the flat config form of older versions: one more epoch, the
    # scene cache is reused
    last = load_checkpoint(tmp_path / "last.pt")
    flat = {k: v for k, v in cfg.settings().items() if k not in ("seg_width", "input_scale")}
    save_checkpoint(tmp_path / "last.pt", replace(last, train_config=flat))
    cache = sorted(train_scene_cache.iterdir())
    assert sum(p.name.startswith("scene_") for p in cache) == 2  # the training and the validation scene
    mtimes = [p.stat().st_mtime for p in cache]
    train(TrainConfig(**{**TINY, "epochs": 2}), tmp_path, cache_dir=train_scene_cache)
    lines = [json.loads(ln) for ln in (tmp_path / "log.jsonl").read_text().splitlines()]
    assert [ln["epoch"] for ln in lines] == [1, 2] and lines[1]["batches"] == 4
    assert [p.stat().st_mtime for p in cache] == mtimes
    assert load_checkpoint(tmp_path / "last.pt").stats["epoch"] == 2
    with pytest.raises(TrainError, match=r"other settings \(fusion\)"):
        train(TrainConfig(**{**TINY, "epochs": 3, "agent": replace(TINY_AGENT, fusion="reg")}), tmp_path,
              cache_dir=train_scene_cache)


def test_ppo_loss_stays_bounded_for_stale_log_probs():
    from types import SimpleNamespace

    from trackagent.train.ppo import ppo_loss

    logits = torch.log_softmax(torch.zeros(4, 3, 11), -1)
    out = SimpleNamespace(rot_logits=logits, trans_logits=logits, value=torch.zeros(4))
    z = torch.zeros(4, 3, dtype=torch.long)
    batch = Transition(None, None, None, z, z, torch.full((4,), -200.0), torch.tensor([1.0, -1.0, 2.0, -2.0]),
                       torch.zeros(4), z[:, 0])
    loss, info = ppo_loss(out, batch, clip=0.2, value_coef=0.3, entropy_coef=0.0)
    assert torch.isfinite(loss) and abs(info["ppo_policy"]) < 5


SHIPPED = ["trackagent_hybrid.pt", "trackagent_early_pointnet.pt"]


@pytest.mark.parametrize("name", SHIPPED)
def test_old_flat_checkpoint_configs_load_and_resume_check(name):
    """The shipped checkpoints hold the flat train_config of older versions (the hybrid's with
    all 12 network fields beside the others, the early one's without encoder & co.)."""
    from trackagent.agent.checkpoint import load_checkpoint
    from trackagent.train.trainer import _check_resume

    path = REPO / "data" / "checkpoints" / name
    ck = load_checkpoint(path)
    assert "agent" not in ck.train_config and "fusion" in ck.train_config  # flat
    cfg = TrainConfig.from_dict(ck.train_config, agent=ck.agent)
    assert cfg.agent == ck.agent and cfg.epochs == ck.train_config["epochs"]
    assert cfg.lr == ck.train_config["lr"] and cfg.scenes == ck.train_config["scenes"]
    if name == "trackagent_hybrid.pt":  # every network field in the dict: the same network without the checkpoint's
        assert TrainConfig.from_dict(ck.train_config).agent == ck.agent
    assert TrainConfig.from_dict(cfg.to_dict()) == cfg  # and round-trips in the nested form
    _check_resume(ck, replace(cfg, epochs=cfg.epochs + 5, threads=2), path)  # more epochs: resumable
    with pytest.raises(TrainError, match=r"other settings \(lr\)"):
        _check_resume(ck, replace(cfg, lr=cfg.lr / 2), path)
    with pytest.raises(TrainError, match=r"other settings \(source_points\)"):
        _check_resume(ck, replace(cfg, agent=replace(cfg.agent, source_points=64)), path)


def test_train_config_nests_the_agent_config():
    from dataclasses import fields

    from trackagent.agent.config import AgentConfig

    names = {f.name for f in fields(TrainConfig)}
    assert not names & {f.name for f in fields(AgentConfig)}  # declared once, in AgentConfig
    cfg = TrainConfig()
    assert cfg.agent == TRAIN_AGENT and cfg.agent.encoder == "geo" and cfg.agent.seg_width == AgentConfig.seg_width
    assert set(cfg.settings()) == names - {"agent"} | {f.name for f in fields(AgentConfig)}
    with pytest.raises(ValueError, match="gn_iterations 0"):
        replace(cfg.agent, gn_iterations=0)  # with gn_state on
    assert replace(cfg.agent, gn_state=False, gn_iterations=0).gn_iterations == 0  # no solve, stored as such


def test_noise_preset_round_trips_and_a_bad_one_is_refused(tmp_path):
    from trackagent.train.trainer import _pools

    cfg = TrainConfig(noise="real_dev")
    assert TrainConfig.from_dict(cfg.to_dict()) == cfg
    assert TrainConfig.from_dict({k: v for k, v in cfg.to_dict().items() if k != "noise"}).noise == "default"
    with pytest.raises(TrainError, match="noise 'bogus': use one of default, v1, real_dev"):
        _pools(TrainConfig(noise="bogus"), tmp_path, None)
