"""trackagent.score.stats: intervals that cover, paired verdicts that find what is there and
nothing else, the spread over seeds."""

import math

import numpy as np
import pytest
from trackagent.score.records import RecordRow
from trackagent.score.stats import (
    NO_DIFFERENCE,
    auc_interval,
    grouped_auc_interval,
    proportion_interval,
    paired_difference,
    seed_spread,
    track_sums,
    verdict,
)


def _row(scene, obj, index, add_mm, adi_mm=None, seed=0) -> RecordRow:
    return RecordRow(scene_id=scene, im_id=index + 1, index=index, obj_id=obj, reinit=False, reinit_reason="",
                     event="", visibility=1.0, n_points=100, add_mm=add_mm,
                     adi_mm=add_mm if adi_mm is None else adi_mm, render_ms=0.0, preprocess_ms=0.0,
                     update_ms=0.0, total_ms=0.0, pose=np.eye(4), gt=np.eye(4), seed=seed)


def _tracks(rng, n_tracks=30, n_samples=20, mean=0.7, concentration=4.0, seeds=(0,)):
    """Tracks whose samples score 1 (0 mm) or 0 (200 mm) with a per-track probability drawn
    from Beta(mean * c, (1 - mean) * c): equal sizes, so the true pooled AUC is 100 * mean."""
    rows = []
    for k in range(n_tracks):
        p = rng.beta(mean * concentration, (1 - mean) * concentration)
        for seed in seeds:
            hits = rng.random(n_samples) < p
            rows += [_row(48 + k // 5, 1 + k % 5, i, 0.0 if h else 200.0, seed=seed) for i, h in enumerate(hits)]
    return rows


def test_interval_covers_a_known_auc_at_about_the_nominal_rate():
    rng = np.random.default_rng(123)
    trials, covered = 200, 0
    for _ in range(trials):
        ci = auc_interval(_tracks(rng))
        covered += ci.low <= 70.0 <= ci.high
    # 95 % nominal; 200 trials: a binomial sd of 1.5 points
    assert 0.89 <= covered / trials <= 0.99, covered


def test_interval_is_the_pooled_auc_with_its_units():
    rows = [_row(48, 1, 0, 0.0), _row(48, 1, 1, 50.0), _row(49, 2, 0, 100.0), _row(49, 2, 1, 25.0, seed=1)]
    ci = auc_interval(rows)
    assert ci.value == pytest.approx((100 + 50 + 0 + 75) / 4)
    assert (ci.units, ci.samples, ci.unit) == (2, 4, "tracks")
    assert ci.low <= ci.value <= ci.high
    assert track_sums(rows, "add_auc") == {(48, 1): (1.5, 2), (49, 2): (0.75, 2)}


def test_one_track_resamples_its_seeds_and_one_unit_has_no_interval():
    rows = [_row(48, 1, i, 10.0 * (i + seed), seed=seed) for seed in range(4) for i in range(5)]
    ci = auc_interval(rows)
    assert (ci.unit, ci.units, ci.samples) == ("seed runs", 4, 20)
    assert ci.low < ci.value < ci.high
    one = auc_interval([_row(48, 1, i, 10.0) for i in range(5)])
    assert one.value == pytest.approx(90.0) and math.isnan(one.low) and math.isnan(one.high)
    assert one.as_dict()["low"] is None


def test_identical_trackers_show_no_difference():
    rows = _tracks(np.random.default_rng(0), seeds=(0, 1, 2))
    d = paired_difference(rows, list(rows), a="x", b="y")
    assert d.diff == 0.0 and d.low == 0.0 and d.high == 0.0
    assert d.verdict == NO_DIFFERENCE and d.tracks == 30


def test_a_tracker_made_worse_by_a_known_amount_is_found_worse():
    rng = np.random.default_rng(1)
    a = [_row(48 + k, o, i, float(rng.uniform(0, 60)), seed=s) for k in range(4) for o in (1, 2, 3)
         for s in range(3) for i in range(10)]
    b = [RecordRow(**{**r.__dict__, "add_mm": r.add_mm + 5.0}) for r in a]  # +5 mm, all below 100 mm
    d = paired_difference(a, b, "add_auc", "a", "b")
    assert d.diff == pytest.approx(5.0)  # 5 mm of a 100 mm range: 5 AUC points
    assert d.low > 0 and d.verdict == "a above b"
    assert paired_difference(b, a, "add_auc", "b", "a").verdict == "a above b"
    # a real but noisy gain on few tracks: the interval says so instead of a verdict
    c = [RecordRow(**{**r.__dict__, "add_mm": r.add_mm + (8.0 if r.scene_id == 48 else -2.0)}) for r in a[:180]]
    noisy = paired_difference(a[:180], c, "add_auc", "a", "c")
    assert noisy.low < 0 < noisy.high and noisy.verdict == NO_DIFFERENCE


def test_paired_difference_uses_the_shared_tracks_only():
    a = [_row(48, 1, 0, 0.0), _row(49, 2, 0, 0.0)]
    b = [_row(48, 1, 0, 50.0), _row(50, 3, 0, 0.0)]
    d = paired_difference(a, b)
    assert (d.tracks, d.diff) == (1, pytest.approx(50.0)) and math.isnan(d.low)
    assert d.verdict == NO_DIFFERENCE  # one track: nothing resampled, nothing shown


def test_verdict_words():
    assert verdict("a", "b", 0.1, 3.0) == "a above b"
    assert verdict("a", "b", -3.0, -0.1) == "b above a"
    assert verdict("a", "b", -0.1, 3.0) == NO_DIFFERENCE
    assert verdict("a", "b", math.nan, math.nan) == NO_DIFFERENCE


def test_seed_spread_is_mean_and_sd_of_each_seeds_pooled_auc():
    rows = [_row(48, 1, i, e, seed=s) for s, e in ((0, 0.0), (1, 50.0), (2, 20.0)) for i in range(4)]
    sp = seed_spread(rows)
    assert sp["seeds"] == [0, 1, 2] and sp["per_seed"] == pytest.approx([100.0, 50.0, 80.0])
    assert sp["mean"] == pytest.approx(np.mean([100, 50, 80]))
    assert sp["sd"] == pytest.approx(np.std([100, 50, 80], ddof=1))
    assert seed_spread(rows[:4])["sd"] is None


def test_adds_uses_adi_for_symmetric_objects():
    rows = [_row(48, 13, 0, 80.0, 10.0), _row(48, 1, 0, 80.0, 10.0)]  # 13: the bowl, symmetric
    assert track_sums(rows, "adds_auc")[(48, 13)][0] == pytest.approx(0.9)
    assert track_sums(rows, "adds_auc")[(48, 1)][0] == pytest.approx(0.2)
    with pytest.raises(ValueError, match="metric"):
        track_sums(rows, "bogus")


def test_grouped_interval_equals_the_track_interval_of_the_same_samples():
    rows = _tracks(np.random.default_rng(5), n_tracks=12)
    by_rows = auc_interval(rows)
    by_groups = grouped_auc_interval([r.add_mm / 1000 for r in rows], [(r.scene_id, r.obj_id) for r in rows])
    assert (by_groups.value, by_groups.low, by_groups.high, by_groups.units) == \
        (pytest.approx(by_rows.value), pytest.approx(by_rows.low), pytest.approx(by_rows.high), 12)


def test_proportion_interval_is_wilson():
    lo, hi = proportion_interval(45, 50)
    assert lo < 0.9 < hi and hi < 1.0
    # Wilson's closed form
    p, n, z = 0.9, 50, 1.959963984540054
    mid, half = (p + z * z / (2 * n)) / (1 + z * z / n), z / (1 + z * z / n) * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n))
    assert (lo, hi) == (pytest.approx(mid - half), pytest.approx(mid + half))
    assert all(math.isnan(v) for v in proportion_interval(0, 0))
