"""``auto``'s step threshold calibrated for one checkpoint (``trackagent calibrate-auto``).

The step-size trigger of ``auto`` compares the agent's final step size, averaged over the last
``window`` frames since a reinit, with a threshold; a network's step sizes depend on its weights
and fusion, so a threshold set for one checkpoint misfires for another (0.06, set for the hybrid,
left the refinement-only network's budgeted ``auto`` with 125 reinits per seed on the replica of
48-53, where every:30 makes 183, and 0.8 ADD below it). Here
the threshold is read off the checkpoint's own rollouts: the records of an evaluation of that
checkpoint with GT reinits on a fixed schedule (``every:N``, on scenes that are not test scenes:
the synthetic training split) give, per object track and tracker seed, the window averages of
the raw step sizes and the ADD error of the window's last frame. A frame counts as lost when its
ADD exceeds ``lost_fraction`` of the object's diameter (0.1: the ADD-0.1d criterion, Hinterstoisser
et al., ACCV 2012); the threshold is the one that best separates lost from tracked frames, the
maximum of Youden's J = true-positive rate - false-positive rate (Youden, Cancer 1950) over the
observed values. It is stored in the checkpoint (``stats["auto"]``), where plain ``auto`` reads it
(``AgentUpdater.auto_step_max``, ``TrackingLoop``).
"""

from __future__ import annotations

import math
from collections import defaultdict
from pathlib import Path
from typing import Iterable, Mapping

import numpy as np

from trackagent.agent.checkpoint import load_checkpoint, save_checkpoint
from trackagent.score.records import RecordRow

__all__ = ["window_steps", "calibrate_step_max", "write_calibrated_checkpoint"]


def window_steps(rows: Iterable[RecordRow], window: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(window averages of the raw step sizes, ADD mm of each window's last frame, object ids):
    one entry per object-frame whose last ``window`` frames since the last (re)init all have a
    step size, as ``TrackingLoop``'s trigger sees them. ``rows`` are records of a run whose policy
    records raw step sizes (``every:N`` or ``none``)."""
    tracks: dict[tuple, list[RecordRow]] = defaultdict(list)
    for r in rows:
        tracks[(r.scene_id, r.obj_id, r.seed)].append(r)
    avgs, adds, ids = [], [], []
    for (_, oid, _), track in tracks.items():
        steps: list[float] = []
        for r in sorted(track, key=lambda r: r.index):
            if r.reinit:
                steps = []
            if not math.isfinite(r.step_size):
                continue
            steps.append(r.step_size)
            if len(steps) >= window and math.isfinite(r.add_mm):
                avgs.append(float(np.mean(steps[-window:])))
                adds.append(r.add_mm)
                ids.append(oid)
    return np.asarray(avgs), np.asarray(adds), np.asarray(ids, dtype=int)


def calibrate_step_max(rows: Iterable[RecordRow], diameters_mm: Mapping[int, float], window: int = 5,
                       lost_fraction: float = 0.1, target_rate: float | None = None) -> dict:
    """The step threshold that maximises Youden's J between lost (ADD > ``lost_fraction`` x the
    object's diameter) and tracked object-frames; ValueError when the records hold no step sizes
    or no frame of one of the two kinds. Returns ``{"step_max", "window", "youden_j", "tpr",
    "fpr", "frames", "lost_frames", "lost_fraction"}``."""
    rows = list(rows)
    avgs, adds, ids = window_steps(rows, window)
    if avgs.size == 0:
        if any(math.isfinite(r.step_size) for r in rows):  # step sizes, but no full window between two reinits
            raise ValueError(f"the records hold step sizes, but no {window} in a row between two reinits: a --window "
                             f"{window} needs a longer reinit interval (every:N with N > {window}) or a smaller --window")
        raise ValueError("the records hold no step sizes: evaluate an agent checkpoint with --reinit every:N "
                         "(or none)")
    missing = sorted({int(o) for o in ids} - set(diameters_mm))
    if missing:
        raise ValueError(f"no diameter for objects {missing}")
    lost = adds > lost_fraction * np.array([diameters_mm[int(o)] for o in ids])
    if lost.all() or not lost.any():
        raise ValueError(f"{int(lost.sum())} of {lost.size} object-frames are lost: the threshold needs both "
                         "lost and tracked frames (more or harder scenes, or a longer every:N)")
    candidates = np.unique(avgs)
    order = np.argsort(avgs)
    a, l = avgs[order], lost[order]
    # frames with an average above candidate c fire: counts of lost / tracked strictly above each
    above = len(a) - np.searchsorted(a, candidates, side="right")
    lost_above = np.concatenate([np.cumsum(l[::-1])[::-1], [0]])[len(a) - above]
    tpr = lost_above / l.sum()
    fpr = (above - lost_above) / (~l).sum()
    j = tpr - fpr
    if target_rate is not None:  # the threshold that fires on that share of the object-frames
        if not 0 < target_rate < 1:
            raise ValueError(f"the target rate must lie in (0, 1), got {target_rate}")
        k = int(np.argmin(np.abs(above / len(a) - target_rate)))
    else:
        k = int(np.argmax(j))
    return {"step_max": float(candidates[k]), "window": int(window), "youden_j": float(j[k]), "tpr": float(tpr[k]),
            "fpr": float(fpr[k]), "frames": int(lost.size), "lost_frames": int(lost.sum()),
            "lost_fraction": float(lost_fraction), "fire_rate": float(above[k] / len(a)),
            "rule": "youden" if target_rate is None else f"rate {target_rate:g}"}


def write_calibrated_checkpoint(checkpoint: str | Path, out: str | Path, calibration: dict) -> Path:
    """A copy of ``checkpoint`` at ``out`` whose ``stats["auto"]`` holds ``calibration`` (with
    where it came from)."""
    ckpt = load_checkpoint(checkpoint)
    ckpt.stats = {**ckpt.stats, "auto": dict(calibration)}
    return save_checkpoint(out, ckpt)
