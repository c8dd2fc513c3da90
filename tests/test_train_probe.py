"""The learning benchmark (probe set + figures) on tiny rendered data."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from trackagent.agent.actions import ZERO_CLASS
from trackagent.agent.network import AgentConfig, AgentNet
from trackagent.data.synth import SynthConfig
from trackagent.train.probe import ProbeConfig, ProbeSet, build_probe_set, run_probe

CFG = ProbeConfig(samples=6, scene_frames=2, max_scenes=30)
SYNTH = SynthConfig(split="train", frames=2, width=160, height=120, seed=7)


@pytest.fixture(scope="module")
def probe_set(egl_renderer_cls, tmp_path_factory):
    cache = tmp_path_factory.mktemp("probe")
    ps = build_probe_set(CFG, 24, cache, objects=(2, 3), synth=SYNTH)
    again = build_probe_set(CFG, 24, cache, objects=(2, 3), synth=SYNTH)  # from the cache
    assert np.array_equal(ps.segments, again.segments) and len(list(cache.glob("*.npz"))) == 1
    return ps


def test_fewer_samples_than_objects_render_only_what_they_need(egl_renderer_cls, monkeypatch):
    """One sample of objects (2, 3): object 2's, from the scenes up to object 2's first
    appearance (3001-3004 of this SynthConfig; object 3 first shows in 3009)."""
    import trackagent.train.probe as probe

    real, rendered = probe.scene_pools, []
    monkeypatch.setattr(probe, "scene_pools", lambda sid, *a, **k: rendered.append(sid) or real(sid, *a, **k))
    ps = build_probe_set(ProbeConfig(samples=1, scene_frames=2, max_scenes=30), 24, None, objects=(2, 3), synth=SYNTH)
    assert ps.obj_ids.tolist() == [2]
    assert rendered == probe._probe_scene_ids(SYNTH, (2,), 30) == [3001, 3002, 3003, 3004]


def test_probe_set_is_balanced_and_perturbed(probe_set: ProbeSet):
    assert probe_set.segments.shape == (6, 24, 3)
    assert sorted(set(probe_set.obj_ids.tolist())) == [2, 3]
    offsets = np.linalg.norm(probe_set.start[:, :3, 3] - probe_set.gt[:, :3, 3], axis=1)
    assert (offsets <= CFG.trans_m + 1e-9).all() and offsets.max() > 0


def _stay_net(encoder: str) -> AgentNet:
    """A network that always predicts 'no move'."""
    net = AgentNet(AgentConfig(encoder=encoder, widths=(8, 16, 32), head_width=32, source_points=24,
                               target_points=24, gn_state=encoder == "geo"))
    with torch.no_grad():
        for lin in (net.heads[0].rot, net.heads[0].trans):
            lin.weight.zero_()
            lin.bias.zero_()
            lin.bias.view(3, -1)[:, ZERO_CLASS] = 10.0
    return net


@pytest.mark.parametrize("encoder", ["pointnet", "geo"])
def test_a_network_that_never_moves(probe_set, encoder):
    """'Stay' is never the right sign, keeps the start error and keeps an exact start exact."""
    r = run_probe(_stay_net(encoder), probe_set, CFG)
    assert r["rot_sign_acc"] == 0.0 and r["trans_sign_acc"] == 0.0 and r["rot_sign_acc_path"] == 0.0
    assert r["after_add_mm"] == pytest.approx(r["start_add_mm"])
    assert r["exact_after_add_mm"] == pytest.approx(0.0, abs=1e-6)
    assert r["start_trans_mm"] > 0 and r["samples"] == 6
