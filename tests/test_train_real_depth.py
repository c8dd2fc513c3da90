"""trackagent.train.real_depth: the network in training tracks a real-depth BOP dataset every
epoch (here a tiny rendered stand-in written as a BOP folder, the layout of real_dev)."""

from __future__ import annotations

import json

import pytest
from conftest import write_synth_bop

from trackagent.agent.checkpoint import load_agent
from trackagent.agent.network import AgentNet
from trackagent.agent.updater import default_checkpoint
from trackagent.train import TrainConfig, TrainError, train
from trackagent.train.real_depth import track_real_depth

FRAMES = 3


@pytest.fixture(scope="module")
def bop_root(egl_renderer_cls, tmp_path_factory):
    root = tmp_path_factory.mktemp("real") / "ds"
    return root, write_synth_bop(root, FRAMES, 320, 240)


def test_shipped_agent_tracks_the_stand_in_and_the_net_stays_in_training_mode(bop_root):
    root, obj_ids = bop_root
    net, _ = load_agent(default_checkpoint("hybrid"))
    net.train()
    out = track_real_depth(net, root)
    assert out["real_samples"] == FRAMES * len(obj_ids)
    assert out["real_add_auc"] > 60 and out["real_adi_auc"] >= out["real_add_auc"] - 1  # it tracks from 5 deg / 20 mm
    assert out["real_tracks"] >= 1
    if out["real_tracks"] > 1:  # an interval over object tracks
        assert out["real_add_auc_low"] <= out["real_add_auc"] <= out["real_add_auc_high"]
    assert net.training
    untrained = track_real_depth(AgentNet(net.config), root, max_frames=2)
    assert untrained["real_samples"] == 2 * len(obj_ids)


@pytest.mark.slow  # starts processes or trains
def test_training_logs_real_depth_every_epoch(bop_root, tmp_path, train_scene_cache):
    from test_train import TINY

    root, obj_ids = bop_root
    train(TrainConfig(**TINY, real_depth=str(root), real_depth_frames=2), tmp_path, cache_dir=train_scene_cache)
    line = json.loads((tmp_path / "log.jsonl").read_text().splitlines()[-1])
    assert line["real_samples"] == 2 * len(obj_ids) and 0 <= line["real_add_auc"] <= 100


def test_a_missing_real_depth_dataset_stops_training_before_it_starts(tmp_path):
    from test_train import TINY

    with pytest.raises(TrainError, match="--real-depth"):
        train(TrainConfig(**TINY, real_depth=str(tmp_path / "nope")), tmp_path / "run")
    assert not (tmp_path / "run").exists()
