"""Fit a loss detector (``trackagent.track.detector.LossDetector``) on labelled rollouts: the
records tables of track / eval runs on scenes with ground truth, whose ``sig_*`` columns hold
the signals the tracking loop had after each update. A (frame, object) is labelled lost when its
ADD after the frame exceeds ``lost_mm``.

Logistic regression with an L2 penalty, fitted by Newton's method (iteratively reweighted least
squares; e.g. Hastie, Tibshirani & Friedman, *The Elements of Statistical Learning*, 2nd ed.,
§4.4.1). Scenes are split into a fitting part and a held-out part to report the detector's
precision / recall of lost samples; the shipped detector is then refitted on all scenes.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

import numpy as np

from trackagent.score.quality import SIGNALS
from trackagent.score.records import RecordRow, read_records
from trackagent.track.detector import LossDetector

__all__ = ["DetectorSamples", "detector_samples", "fit_logistic", "fit_detector", "precision_recall_table",
           "train_detector"]

THRESHOLDS = (0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8)
"""The probability thresholds whose held-out precision / recall the report lists."""


@dataclass(frozen=True)
class DetectorSamples:
    """Signal rows, labels and the scene of each sample."""

    x: np.ndarray
    """(N, len(SIGNALS)) signals, NaN where missing."""
    lost: np.ndarray
    """(N,) bool: ADD after the frame > lost_mm."""
    scene: np.ndarray
    """(N,) the sample's (source index, scene id) folded into one int, for held-out splits."""


def detector_samples(tables: Sequence[Sequence[RecordRow]], lost_mm: float) -> DetectorSamples:
    """The labelled samples of records tables: every (frame, object) with recorded signals and a
    finite ADD (frames without GT or without an update carry none)."""
    x, lost, scene = [], [], []
    for t, rows in enumerate(tables):
        for r in rows:
            if not r.signals or not math.isfinite(r.add_mm):
                continue
            x.append([r.signals.get(s, math.nan) for s in SIGNALS])
            lost.append(r.add_mm > lost_mm)
            scene.append(t * 100_000 + r.scene_id)
    if not x:
        raise ValueError("no labelled samples: the records hold no signals (sig_* columns, written since "
                         "the loss detector came) or no ground truth")
    return DetectorSamples(np.asarray(x, float), np.asarray(lost, bool), np.asarray(scene, int))


def fit_logistic(z: np.ndarray, y: np.ndarray, l2: float = 1e-2, iterations: int = 50) -> tuple[np.ndarray, float]:
    """Weights and bias of an L2-penalised logistic regression of ``y`` (N,) bool on the
    standardised (N, D) ``z`` (Newton's method; the bias is not penalised)."""
    n, d = z.shape
    a = np.hstack([z, np.ones((n, 1))])
    w = np.zeros(d + 1)
    penalty = np.full(d + 1, l2 * n)
    penalty[-1] = 0.0
    t = y.astype(float)
    for _ in range(iterations):
        p = 1.0 / (1.0 + np.exp(-np.clip(a @ w, -50, 50)))
        grad = a.T @ (p - t) + penalty * w
        hess = (a * (p * (1 - p))[:, None]).T @ a + np.diag(penalty) + 1e-9 * np.eye(d + 1)
        step = np.linalg.solve(hess, grad)
        w -= step
        if np.abs(step).max() < 1e-8:
            break
    return w[:-1], float(w[-1])


def fit_detector(samples: DetectorSamples, lost_mm: float, tracker: str = "", l2: float = 1e-2,
                 provenance: dict | None = None) -> LossDetector:
    """A detector over the signals that are present in at least half of the samples."""
    present = np.isfinite(samples.x).mean(0) >= 0.5
    if not present.any():
        raise ValueError("no signal is present in half of the samples")
    cols = np.flatnonzero(present)
    x = samples.x[:, cols]
    mean = np.nanmean(x, 0)
    x = np.where(np.isfinite(x), x, mean)
    scale = x.std(0)
    scale = np.where(scale > 1e-12, scale, 1.0)
    w, b = fit_logistic((x - mean) / scale, samples.lost, l2=l2)
    return LossDetector(tuple(SIGNALS[c] for c in cols), tuple(map(float, mean)), tuple(map(float, scale)),
                        tuple(map(float, w)), b, float(lost_mm), tracker, provenance or {})


def precision_recall_table(p: np.ndarray, lost: np.ndarray, thresholds=THRESHOLDS) -> list[dict]:
    """Precision and recall of ``p > threshold`` as a detector of ``lost``, per threshold."""
    out = []
    for th in thresholds:
        fired = p > th
        tp = int((fired & lost).sum())
        out.append({"threshold": th, "fired": int(fired.sum()), "precision": tp / max(int(fired.sum()), 1),
                    "recall": tp / max(int(lost.sum()), 1)})
    return out


MIN_PER_CLASS = 5
"""The fewest lost and the fewest tracked samples a detector is fitted on (with fewer, one class
is all but absent and the fitted weights say nothing)."""


def train_detector(records: Sequence[str | Path], lost_mm: float = 30.0, tracker: str = "",
                   l2: float = 1e-2, holdout_every: int = 3) -> tuple[LossDetector, dict]:
    """Fit a detector on records tables; returns it (refitted on every scene) and a report with
    the held-out precision / recall (every ``holdout_every``-th scene held out, then refitted)."""
    tables = [read_records(p) for p in records]
    samples = detector_samples(tables, lost_mm)
    scenes = np.unique(samples.scene)
    n_lost = int(samples.lost.sum())
    if min(n_lost, len(samples.lost) - n_lost) < MIN_PER_CLASS:
        raise ValueError(f"{len(samples.lost)} samples, {n_lost} of them lost (ADD > {lost_mm:g} mm): a detector needs "
                         f"at least {MIN_PER_CLASS} lost and {MIN_PER_CLASS} tracked samples; give more rollouts or "
                         "another --lost-mm")
    report = {"records": [str(p) for p in records], "lost_mm": lost_mm, "samples": int(len(samples.lost)),
              "lost": n_lost, "scenes": int(len(scenes)), "l2": l2}
    held = np.isin(samples.scene, scenes[holdout_every - 1::holdout_every]) if holdout_every > 1 else None
    if held is not None and held.any() and (~held).any() and samples.lost[~held].any():
        part = DetectorSamples(samples.x[~held], samples.lost[~held], samples.scene[~held])
        det = fit_detector(part, lost_mm, tracker, l2)
        cols = [SIGNALS.index(s) for s in det.signals]
        p = det.probabilities(samples.x[held][:, cols])
        report["held_out"] = {"samples": int(held.sum()), "lost": int(samples.lost[held].sum()),
                              "table": precision_recall_table(p, samples.lost[held])}
    det = fit_detector(samples, lost_mm, tracker, l2, provenance=report)
    return det, report
