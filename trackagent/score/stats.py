"""How sure an AUC is: the spread over tracker seeds, a 95 % interval by a bootstrap over
object tracks, and paired differences with a verdict.

The unit of resampling is an object track — a (scene, object) pair with every seed's
samples of it kept together (DESIGN.md, "Seeds and intervals"): samples of one track are
correlated (one lost track fails many frames), tracks are close to independent. A pooled
exact AUC is a ratio of sums (``auc_scores``: each sample's share), so the statistic of a
resample is ``100 * sum(scores) / sum(samples)`` over its tracks. Intervals are the BCa
bootstrap of ``scipy.stats.bootstrap`` (Efron & Tibshirani, *An Introduction to the
Bootstrap*, 1993, ch. 14), with a fixed generator seed so the same rows give the same
interval wherever they are summarised (an evaluation, a sweep, ``trackagent compare``).

A paired difference resamples the same tracks for both sides (both sides' sums of a track
travel together), so what the two share — a hard track, an easy scene — cancels. "A above
B" means the paired interval of A − B lies above 0.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass
from typing import Sequence

import numpy as np
from scipy import stats

from trackagent.score.metrics import add_s_errors, auc, auc_scores
from trackagent.score.records import RecordRow

__all__ = ["METRICS", "CONFIDENCE", "RESAMPLES", "Interval", "Difference", "auc_interval",
           "grouped_auc_interval", "proportion_interval", "paired_difference", "seed_spread", "track_sums",
           "metric_errors",
           "verdict", "NO_DIFFERENCE"]

METRICS = ("add_auc", "adi_auc", "adds_auc")
"""The AUCs with intervals: ADD, ADI, ADD(-S) (exact area, ``summary.json``'s keys)."""
CONFIDENCE = 0.95
"""Two-sided confidence level of every interval."""
RESAMPLES = 4999
"""Bootstrap resamples per interval."""
BOOTSTRAP_SEED = 0
"""Seed of the resampling generator (the same rows always give the same interval)."""
NO_DIFFERENCE = "no difference shown"


@dataclass(frozen=True)
class Interval:
    """An AUC (percent) with its 95 % interval. ``low`` / ``high`` are NaN when there is
    nothing to resample (one unit)."""

    value: float
    low: float
    high: float
    units: int
    """Resampled units: object tracks, or a single track's seed runs (``unit``)."""
    samples: int
    """(frame, object) samples over every seed."""
    unit: str = "tracks"
    """``tracks`` ((scene, object) pairs, every seed's samples together) or ``seed runs``
    (one track's seeds, when a group has one track only)."""

    def as_dict(self) -> dict:
        return {"value": _json(self.value), "low": _json(self.low), "high": _json(self.high),
                "units": self.units, "unit": self.unit, "samples": self.samples}


@dataclass(frozen=True)
class Difference:
    """A − B of one AUC (percentage points) over the tracks both have, with its paired
    interval and verdict."""

    a: str
    b: str
    diff: float
    low: float
    high: float
    tracks: int
    samples: int
    """Samples of A on the shared tracks (B's are the same frames unless a side lacks GT)."""

    @property
    def verdict(self) -> str:
        return verdict(self.a, self.b, self.low, self.high)

    def as_dict(self) -> dict:
        return {"diff": _json(self.diff), "low": _json(self.low), "high": _json(self.high),
                "verdict": self.verdict, "tracks": self.tracks, "samples": self.samples}


def _json(v: float) -> float | None:
    """A float as ``summary.json`` holds it: None where it could not be computed."""
    return float(v) if math.isfinite(v) else None


def verdict(a: str, b: str, low: float, high: float) -> str:
    """"A above B" when the interval of A − B lies above 0, "B above A" below 0, else "no
    difference shown" (an interval that could not be made shows nothing either)."""
    if low > 0:
        return f"{a} above {b}"
    if high < 0:
        return f"{b} above {a}"
    return NO_DIFFERENCE


def metric_errors(rows: Sequence[RecordRow], metric: str) -> np.ndarray:
    """(n,) errors in metres of ``metric`` (``add_auc`` | ``adi_auc`` | ``adds_auc``) of ``rows``."""
    add = np.array([r.add_mm for r in rows], dtype=np.float64) / 1000.0
    adi = np.array([r.adi_mm for r in rows], dtype=np.float64) / 1000.0
    if metric == "add_auc":
        return add
    if metric == "adi_auc":
        return adi
    if metric == "adds_auc":
        return add_s_errors([r.obj_id for r in rows], add, adi)
    raise ValueError(f"metric {metric!r}: use one of {', '.join(METRICS)}")


def track_sums(rows: Sequence[RecordRow], metric: str, by_seed: bool = False) -> dict[tuple, tuple[float, int]]:
    """Per track ``(scene_id, obj_id)`` (with ``by_seed``: ``(scene_id, obj_id, seed)``) the sum
    of the samples' AUC shares and their count, over rows with GT; sorted by key."""
    scored = [r for r in rows if not math.isnan(r.add_mm)]
    scores = auc_scores(metric_errors(scored, metric)) if scored else np.zeros(0)
    out: dict[tuple, list] = {}
    for r, s in zip(scored, scores):
        key = (r.scene_id, r.obj_id, r.seed) if by_seed else (r.scene_id, r.obj_id)
        acc = out.setdefault(key, [0.0, 0])
        acc[0] += float(s)
        acc[1] += 1
    return {k: (v[0], v[1]) for k, v in sorted(out.items())}


def _ratio(s, n, axis=-1):
    return 100.0 * np.sum(s, axis=axis) / np.sum(n, axis=axis)


def _diff(sa, na, sb, nb, axis=-1):
    return _ratio(sa, na, axis) - _ratio(sb, nb, axis)


def _bootstrap(data: tuple[np.ndarray, ...], statistic) -> tuple[float, float]:
    """BCa interval of ``statistic`` over the units of ``data`` (resampled together); the
    percentile interval where BCa is undefined (all units alike); NaN with one unit."""
    if len(data[0]) < 2:
        return math.nan, math.nan
    kw = dict(paired=True, vectorized=True, confidence_level=CONFIDENCE, n_resamples=RESAMPLES)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # scipy's DegenerateDataWarning: handled below
        ci = stats.bootstrap(data, statistic, method="BCa", rng=np.random.default_rng(BOOTSTRAP_SEED),
                             **kw).confidence_interval
        if not (np.isfinite(ci.low) and np.isfinite(ci.high)):
            ci = stats.bootstrap(data, statistic, method="percentile",
                                 rng=np.random.default_rng(BOOTSTRAP_SEED), **kw).confidence_interval
    return float(ci.low), float(ci.high)


def auc_interval(rows: Sequence[RecordRow], metric: str = "add_auc") -> Interval:
    """The pooled AUC of ``rows`` (every seed) with a 95 % interval by a bootstrap over
    object tracks; a group of one track (an object seen in one scene) resamples its seed runs
    instead, and says so (``unit``)."""
    sums = track_sums(rows, metric)
    unit = "tracks"
    if len(sums) == 1:
        per_seed = track_sums(rows, metric, by_seed=True)
        if len(per_seed) > 1:
            sums, unit = per_seed, "seed runs"
    return _interval(np.array([v[0] for v in sums.values()], dtype=np.float64),
                     np.array([v[1] for v in sums.values()], dtype=np.float64), unit)


def grouped_auc_interval(errors, groups) -> Interval:
    """The exact AUC of ``errors`` (metres, (n,)) with its 95 % interval by a bootstrap over
    ``groups`` (n hashable, sortable labels, e.g. a validation trajectory per sample): ``auc_interval`` for
    samples that are not records rows."""
    scores = auc_scores(errors)
    labels = list(groups)
    index = {g: k for k, g in enumerate(sorted(set(labels)))}  # sorted: the order track_sums keeps
    inv = np.array([index[g] for g in labels], dtype=np.int64)
    return _interval(np.bincount(inv, weights=scores, minlength=len(index)).astype(np.float64),
                     np.bincount(inv, minlength=len(index)).astype(np.float64), "groups")


def _interval(s: np.ndarray, n: np.ndarray, unit: str) -> Interval:
    """The pooled AUC of units with score sums ``s`` and sample counts ``n`` ((k,) each), and its
    bootstrap interval over the units."""
    if n.sum() == 0:
        return Interval(math.nan, math.nan, math.nan, 0, 0, unit)
    low, high = _bootstrap((s, n), _ratio)
    return Interval(float(_ratio(s, n)), low, high, len(s), int(n.sum()), unit)


def proportion_interval(hits: int, total: int) -> tuple[float, float]:
    """95 % Wilson score interval of a proportion (``scipy.stats.binomtest``), (NaN, NaN)
    for no trials: for accuracies over independent samples (the learning benchmark)."""
    if total <= 0:
        return math.nan, math.nan
    ci = stats.binomtest(int(hits), int(total)).proportion_ci(confidence_level=CONFIDENCE, method="wilson")
    return float(ci.low), float(ci.high)


def paired_difference(rows_a: Sequence[RecordRow], rows_b: Sequence[RecordRow], metric: str = "add_auc",
                      a: str = "A", b: str = "B") -> Difference:
    """AUC(A) − AUC(B) over the tracks both have, with the paired 95 % interval: the same
    tracks (every seed's samples of each) resampled for both sides."""
    sa, sb = track_sums(rows_a, metric), track_sums(rows_b, metric)
    keys = [k for k in sa if k in sb]
    if not keys:
        return Difference(a, b, math.nan, math.nan, math.nan, 0, 0)
    data = tuple(np.array([d[k][i] for k in keys], dtype=np.float64) for d in (sa, sb) for i in (0, 1))
    low, high = _bootstrap(data, _diff)
    return Difference(a, b, float(_diff(*data)), low, high, len(keys), int(data[1].sum()))


def seed_spread(rows: Sequence[RecordRow], metric: str = "add_auc") -> dict:
    """Mean and sample sd over seeds of the pooled AUC of each seed (sd None for one seed),
    each seed's AUC and the seeds (JSON-ready)."""
    seeds = sorted({r.seed for r in rows})
    per = [_pooled([r for r in rows if r.seed == k], metric) for k in seeds]
    return {"mean": _json(float(np.mean(per))) if per else None,
            "sd": _json(float(np.std(per, ddof=1))) if len(per) > 1 else None,
            "per_seed": [_json(v) for v in per], "seeds": seeds}


def _pooled(rows: Sequence[RecordRow], metric: str) -> float:
    return auc(metric_errors([r for r in rows if not math.isnan(r.add_mm)], metric))
