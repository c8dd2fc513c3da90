"""Data-parallel training: 2 CPU processes (gloo) on a tiny config, resumed; the world size
must divide the batch."""

from __future__ import annotations

import json
import math
from dataclasses import replace

import pytest

from trackagent.train import TrainConfig, TrainError, train
from trackagent.train.config import TRAIN_AGENT
from trackagent.train.distributed import launch

TINY_AGENT = replace(TRAIN_AGENT, widths=(8, 16, 32), head_width=32, source_points=32, target_points=32,
                     iterations=3, model_grid=0)
TINY = dict(agent=TINY_AGENT, trajectory_frames=3, max_stride=2, scenes=1, val_scenes=1, scene_frames=6, epochs=1,
            batches_per_epoch=1, batch_size=4, val_trajectories=2, buffer_size=8, buffer_fraction=0.5,
            threads=1, probe_samples=0)


def _rank_train(cfg: TrainConfig, out, cache) -> None:
    """One rank (run in a spawned process with torchrun's environment)."""
    train(cfg, out, cache_dir=cache)


@pytest.mark.slow  # starts processes or trains
def test_two_processes_same_weights_resume_and_single_process_load(train_scene_cache, tmp_path):
    from trackagent.agent.checkpoint import load_agent

    cfg = TrainConfig(**TINY)
    run, cache = tmp_path / "run", train_scene_cache  # the session's scenes (rendered by rank 0 if not yet there)
    launch(2, _rank_train, (cfg, run, cache))
    lines = [json.loads(x) for x in (run / "log.jsonl").read_text().splitlines()]
    assert len(lines) == 1
    line = lines[0]
    assert line["world_size"] == 2 and len(set(line["rank_weights"])) == 1  # identical after the steps
    assert all(math.isfinite(v) for v in line["rank_bc_loss"]) and math.isfinite(line["seg_loss"])
    assert line["rank_bc_loss"][0] != line["rank_bc_loss"][1]  # each rank its own trajectories
    assert line["time_ppo"] > 0  # PPO steps taken together once every rank's buffer was full
    assert line["steps"] == 1 * 4 * 3 * 3  # global batches x trajectories x frames x iterations
    assert sorted(p.name for p in run.glob("*.pt")) == ["final.pt", "last.pt"]
    net, ckpt = load_agent(run / "final.pt")  # loads in one process
    assert ckpt.stats["world_size"] == 2 and sum(p.numel() for p in net.parameters()) > 0

    launch(2, _rank_train, (TrainConfig(**{**TINY, "epochs": 2}), run, cache))  # resume: one more epoch
    lines = [json.loads(x) for x in (run / "log.jsonl").read_text().splitlines()]
    assert [x["epoch"] for x in lines] == [1, 2] and len(set(lines[1]["rank_weights"])) == 1
    assert lines[1]["rank_weights"] != lines[0]["rank_weights"]


def test_world_size_must_divide_the_batch(tmp_path, monkeypatch):
    monkeypatch.setenv("WORLD_SIZE", "3")
    with pytest.raises(TrainError, match=r"3 processes do not divide --batch-size 4 .*use --batch-size 3 or a "
                                         r"process count in \[1, 2, 4\]") as info:
        train(TrainConfig(**TINY), tmp_path / "run")
    assert "\n" not in str(info.value) and not (tmp_path / "run").exists()
