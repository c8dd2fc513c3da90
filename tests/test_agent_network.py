"""The agent network in its five fusion variants, and checkpoint I/O."""

from __future__ import annotations

import pytest
import torch

from trackagent.agent.checkpoint import (
    Checkpoint,
    CheckpointError,
    load_agent,
    load_checkpoint,
    save_checkpoint,
)
from trackagent.agent.network import FUSIONS, AgentConfig, AgentNet

SMALL = dict(widths=(8, 16, 32), head_width=32, seg_width=8, source_points=24, target_points=20)


@pytest.mark.parametrize("fusion", FUSIONS)
def test_shapes_of_every_fusion(fusion):
    net = AgentNet(AgentConfig(fusion=fusion, **SMALL))
    prev, model, src = torch.randn(3, 20, 3), torch.randn(3, 20, 3), torch.randn(3, 24, 3)
    targets = net.embed_targets(prev, model)
    assert targets.shape == (3, len(net.encoder_names), 32 + 9)
    out = net(src, targets)
    assert out.rot_logits.shape == out.trans_logits.shape == (3, 3, 11)
    assert out.value.shape == (3,) and out.seg_logits.shape == (3, 24)
    assert torch.allclose(out.rot_logits.exp().sum(-1), torch.ones(3, 3), atol=1e-5)
    assert len(out.parts) == (2 if fusion == "late" else 0)


def test_bad_fusion_is_refused():
    with pytest.raises(ValueError, match="unknown fusion 'mid'"):
        AgentConfig(fusion="mid")


def test_outlier_points_do_not_reach_the_state_when_segmented_out():
    """The source max-pool runs over the predicted inliers only: with the segmentation head
    forced to reject one far point, moving that point does not change the action logits."""
    torch.manual_seed(0)
    net = AgentNet(AgentConfig(**SMALL)).eval()
    with torch.no_grad():
        net.seg.fc2.bias.fill_(5.0)
    src = torch.randn(1, 24, 3) * 0.3
    targets = net.embed_targets(torch.randn(1, 20, 3), torch.randn(1, 20, 3))
    orig = net.seg.forward

    def reject_last(local, glob):
        logits = orig(local, glob)
        logits[:, -1] = -10
        return logits

    net.seg.forward = reject_last
    a = net(src, targets).rot_logits
    src2 = src.clone()
    src2[0, -1] = torch.tensor([9.0, 9.0, 9.0])
    assert torch.allclose(a, net(src2, targets).rot_logits, atol=1e-6)


def _ckpt(cfg: AgentConfig) -> Checkpoint:
    net = AgentNet(cfg)
    return Checkpoint(cfg, net.state_dict(), {"epochs": 1}, {"epoch": 1}, git_rev="abc")


def test_checkpoint_round_trip(tmp_path):
    cfg = AgentConfig(fusion="late", **SMALL)
    ck = _ckpt(cfg)
    path = save_checkpoint(tmp_path / "a.pt", ck)
    assert not (tmp_path / "a.pt.tmp").exists()
    net, back = load_agent(path)
    assert back.agent == cfg and back.stats == {"epoch": 1} and back.git_rev == "abc"
    for k, v in ck.state_dict.items():
        assert torch.equal(net.state_dict()[k], v)


def test_mismatched_checkpoint_is_refused(tmp_path):
    ck = _ckpt(AgentConfig(**SMALL))
    other = AgentNet(AgentConfig(**{**SMALL, "widths": (8, 16, 64)})).state_dict()
    save_checkpoint(tmp_path / "m.pt", Checkpoint(ck.agent, other))
    with pytest.raises(CheckpointError, match=r"m\.pt does not match the hybrid network.*retrain"):
        load_agent(tmp_path / "m.pt")


def test_corrupt_missing_and_foreign_files_are_refused(tmp_path):
    (tmp_path / "bad.pt").write_bytes(b"not a zip at all")
    with pytest.raises(CheckpointError, match=r"bad\.pt is corrupt"):
        load_checkpoint(tmp_path / "bad.pt")
    with pytest.raises(CheckpointError, match=r"nope\.pt not found"):
        load_checkpoint(tmp_path / "nope.pt")
    torch.save({"weights": torch.zeros(2)}, tmp_path / "foreign.pt")
    with pytest.raises(CheckpointError, match="not a TrackAgent checkpoint"):
        load_checkpoint(tmp_path / "foreign.pt")


def test_moments_are_weighted_centroid_and_covariance():
    from trackagent.agent.network import moments

    pts = torch.tensor([[[1.0, 0, 0], [-1.0, 0, 0], [0, 0, 0], [9.0, 9.0, 9.0]]])
    m = moments(pts, torch.tensor([[1.0, 1.0, 1.0, 0.0]]))
    assert torch.allclose(m[0, :3], torch.zeros(3))
    assert torch.allclose(m[0, 3:], torch.tensor([10 * 2 / 3, 0, 0, 0, 0, 0]), atol=1e-6)  # xx, xy, xz, yy, yz, zz


@pytest.mark.parametrize("switches", [dict(encoder="geo", gn_state=True, gn_iterations=2),
                                      dict(encoder="geo", separate_trunks=True, final_relu=False),
                                      dict(encoder="geo", gn_state=True, dense_prev=48),
                                      dict(separate_trunks=True), dict(final_relu=False)])
def test_every_network_switch_round_trips_in_a_checkpoint(tmp_path, switches):
    cfg = AgentConfig(**SMALL, **switches)
    path = save_checkpoint(tmp_path / "s.pt", _ckpt(cfg))
    net, back = load_agent(path)
    assert back.agent == cfg and all(getattr(net.config, k) == v for k, v in switches.items())


def test_a_checkpoint_of_the_old_network_loads_as_the_pointnet_agent(tmp_path):
    """Files written before the encoder switches existed carry no such keys: they load as
    the global-feature network they were trained as."""
    ck = _ckpt(AgentConfig(**SMALL))
    path = save_checkpoint(tmp_path / "old.pt", ck)
    blob = torch.load(path, weights_only=True)
    for key in ("encoder", "gn_state", "gn_iterations", "separate_trunks", "final_relu"):
        del blob["agent"][key]
    torch.save(blob, path)
    net, back = load_agent(path)
    assert back.agent.encoder == "pointnet" and not back.agent.separate_trunks and back.agent.final_relu
    assert all(torch.equal(net.state_dict()[k], v) for k, v in ck.state_dict.items())


def test_a_geo_checkpoint_given_to_a_pointnet_config_is_refused(tmp_path):
    geo = AgentNet(AgentConfig(encoder="geo", **SMALL)).state_dict()
    save_checkpoint(tmp_path / "g.pt", Checkpoint(AgentConfig(**SMALL), geo))
    with pytest.raises(CheckpointError, match=r"g\.pt does not match the hybrid network"):
        load_agent(tmp_path / "g.pt")
