"""Real-depth tracking of a network in training: every epoch, the agent being trained tracks
the real depth frames of a BOP dataset (``../shared/data/ycbv/real_dev``: 20 consecutive
Asus Xtion frames of three YCB-V training videos) — to measure the sim-to-real gap as
training goes, never to train on.

Protocol (the issue-16 ``real_dev`` figure): all frames, no reinit, every object initialised
from its GT perturbed by ``noise_deg`` / ``noise_mm`` (seed 0: the same starts every epoch),
ADD / ADI AUC on (0, 0.1 m] pooled over every (frame, object) sample.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from trackagent.agent.network import AgentNet
from trackagent.agent.updater import AgentUpdater
from trackagent.data.bop import BopDataset
from trackagent.data.objects import ycbv_object
from trackagent.score.metrics import auc
from trackagent.score.stats import auc_interval
from trackagent.track.loop import TrackerConfig, TrackingLoop
from trackagent.track.reinit import GtSource, ReinitPolicy
from trackagent.track.tracing import rows_from_records

__all__ = ["track_real_depth"]


def track_real_depth(net: AgentNet, root: str | Path, noise_deg: float = 5.0, noise_mm: float = 20.0,
                     max_frames: int | None = None, device: str = "cpu") -> dict:
    """Track every scene of the BOP dataset at ``root`` with ``net`` (put back in training
    mode afterwards); returns ``real_add_auc`` / ``real_adi_auc`` (%) with their 95 %
    intervals over object tracks (``real_add_auc_low`` / ``_high``, ...; one tracker seed, so
    the interval is of the tracks, not of the seed), ``real_samples``, ``real_tracks`` and
    ``real_seconds``. ``max_frames`` caps the frames per scene."""
    was_training = net.training
    updater = AgentUpdater(net, device=device)
    dataset = BopDataset(root)
    add, adi, rows_all = [], [], []
    t0 = time.perf_counter()
    try:
        for sid in dataset.scene_ids():
            scene = dataset.scene(sid)
            obj_ids = scene.obj_ids()
            ids = scene.im_ids[:max_frames] if max_frames else scene.im_ids
            loop = TrackingLoop({o: ycbv_object(o) for o in obj_ids}, updater, ReinitPolicy(), GtSource(),
                                TrackerConfig(init_noise_deg=noise_deg, init_noise_mm=noise_mm))
            rows = rows_from_records(loop.track((scene.frame(i) for i in ids), obj_ids))
            add += [r.add_mm / 1000 for r in rows if not np.isnan(r.add_mm)]
            adi += [r.adi_mm / 1000 for r in rows if not np.isnan(r.adi_mm)]
            rows_all += rows
    finally:
        net.train(was_training)
    ci = {m: auc_interval(rows_all, m) for m in ("add_auc", "adi_auc")}
    return {"real_add_auc": auc(add), "real_adi_auc": auc(adi), "real_samples": len(add),
            "real_add_auc_low": ci["add_auc"].low, "real_add_auc_high": ci["add_auc"].high,
            "real_adi_auc_low": ci["adi_auc"].low, "real_adi_auc_high": ci["adi_auc"].high,
            "real_tracks": ci["add_auc"].units, "real_seconds": round(time.perf_counter() - t0, 1)}
