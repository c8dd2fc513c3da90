"""The shipped checkpoint's accuracy, pinned: the agent (``--tracker trackagent``, the shipped
``data/checkpoints/trackagent_hybrid.pt``) tracks two objects of a tiny rendered YCB-V-like
scene from a noisy ground-truth start. A changed, retrained or broken checkpoint (or a change
in the loop, the state or the renderer that the agent feels) moves the ADD AUC off its pin;
an untrained network of the same shape lands far below it."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from trackagent.data.frame import Frame
from trackagent.data.objects import ycbv_object
from trackagent.data.synth import SynthConfig
from trackagent.data.synth.scenes import synth_scene_frames
from trackagent.run.registry import make_updater
from trackagent.score.metrics import auc
from trackagent.track.loop import TrackerConfig, TrackingLoop
from trackagent.track.reinit import GtSource, parse_reinit_policy
from trackagent.track.tracing import rows_from_records

SCENE, FRAMES, SIZE, OBJECTS = 48, 8, (320, 240), (1, 6)
INIT_NOISE = TrackerConfig(init_noise_deg=5.0, init_noise_mm=10.0, seed=0)
"""One init (reinit none), perturbed by 5 deg / 10 mm with a fixed seed."""

PINNED_ADD_AUC = 91.50
"""Measured with the shipped trackagent_hybrid.pt (BC only, seed 0) on the development machine
(CPU, 1 torch thread): ``pytest tests/test_checkpoint_accuracy.py -s`` prints it (the BC + PPO
checkpoint that was the default before, now trackagent_hybrid_ppo.pt, measured 92.85 here).
Untrained networks of the same config measured 67.85 (seed 0) and 27.05 (seed 1)."""
TOLERANCE = 3.0
"""AUC points either way: room for float differences across CPUs and torch builds, not for a
different network."""


@pytest.fixture(scope="module")
def scene_frames(egl_renderer_cls):
    cfg = SynthConfig(split="test", scenes=(SCENE,), frames=FRAMES, width=SIZE[0], height=SIZE[1])
    obj_ids, it = synth_scene_frames(cfg, SCENE)
    assert set(OBJECTS) <= set(obj_ids)
    return [Frame(SCENE, f.im_id, f.camera, f.depth, f.gt) for f in it]


def _add_auc(updater, frames) -> float:
    torch.set_num_threads(1)
    models = {o: ycbv_object(o) for o in OBJECTS}
    loop = TrackingLoop(models, updater, parse_reinit_policy("none"), GtSource(), INIT_NOISE)
    rows = rows_from_records(loop.track(frames, list(OBJECTS)))
    assert len(rows) == FRAMES * len(OBJECTS) and sum(r.reinit for r in rows) == len(OBJECTS)
    return auc(np.array([r.add_mm for r in rows]) / 1000.0)


def test_shipped_checkpoint_accuracy_is_pinned(scene_frames):
    add_auc = _add_auc(make_updater("trackagent"), scene_frames)
    print(f"shipped checkpoint: ADD AUC {add_auc:.2f} (pinned {PINNED_ADD_AUC} +- {TOLERANCE})")
    assert abs(add_auc - PINNED_ADD_AUC) <= TOLERANCE, add_auc


def test_an_untrained_network_misses_the_pin(scene_frames, tmp_path):
    """The pin can fail: the shipped checkpoint's config with random weights, through the same
    path (``make_updater(..., checkpoint=...)``), is far outside the tolerance."""
    from trackagent.agent.checkpoint import load_checkpoint, save_checkpoint
    from trackagent.agent.network import AgentNet
    from trackagent.agent.updater import default_checkpoint

    shipped = load_checkpoint(default_checkpoint("hybrid"))
    torch.manual_seed(0)
    shipped.state_dict = AgentNet(shipped.agent).state_dict()
    path = save_checkpoint(tmp_path / "untrained.pt", shipped)
    add_auc = _add_auc(make_updater("trackagent", checkpoint=path), scene_frames)
    print(f"untrained network: ADD AUC {add_auc:.2f}")
    assert abs(add_auc - PINNED_ADD_AUC) > 3 * TOLERANCE, add_auc
