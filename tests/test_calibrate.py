"""``auto``'s step threshold calibrated per checkpoint (``trackagent.eval.calibrate``,
``trackagent calibrate-auto``) and read back by plain ``auto``."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from conftest import box_model
from typer.testing import CliRunner

from trackagent.eval.calibrate import calibrate_step_max, window_steps, write_calibrated_checkpoint
from trackagent.score.records import RecordRow, write_records
from trackagent.track.loop import TrackingLoop
from trackagent.track.policies import parse_reinit_policy

CHECKPOINTS = Path(__file__).resolve().parents[1] / "data" / "checkpoints"
SHIPPED = CHECKPOINTS / "trackagent_hybrid.pt"
"""A checkpoint without a calibration (written before ``stats["auto"]`` existed)."""


def _row(index, step, add_mm, reinit=False, obj_id=1, seed=0):
    return RecordRow(scene_id=1, im_id=index, index=index, obj_id=obj_id, reinit=reinit,
                     reinit_reason="every:30" if reinit else "", event="", visibility=0.9, n_points=500,
                     add_mm=add_mm, adi_mm=add_mm, render_ms=0, preprocess_ms=0, update_ms=0, total_ms=0,
                     pose=np.eye(4), gt=np.eye(4), step_size=step, seed=seed)


def test_window_averages_restart_at_a_reinit_and_wait_for_a_full_window():
    rows = [_row(0, 1.0, 1, reinit=True), _row(1, 2.0, 1), _row(2, 3.0, 7), _row(3, 9.0, 1, reinit=True),
            _row(4, 5.0, 2), _row(5, 7.0, 3)]
    avgs, adds, ids = window_steps(rows[::-1], window=2)  # any row order
    assert avgs.tolist() == [1.5, 2.5, 7.0, 6.0] and adds.tolist() == [1, 7, 2, 3] and ids.tolist() == [1] * 4


def test_the_threshold_separates_lost_from_tracked_frames_best():
    rng = np.random.default_rng(0)
    rows, k = [], 0
    for lost in [False] * 40 + [True] * 10:  # lost tracks: large steps, ADD above 10 % of 100 mm
        for _ in range(6):
            step = rng.uniform(0.10, 0.20) if lost else rng.uniform(0.01, 0.04)
            rows.append(_row(k, step, 30.0 if lost else 2.0, reinit=k % 6 == 0))
            k += 1
    cal = calibrate_step_max(rows, {1: 100.0}, window=2)
    assert 0.03 < cal["step_max"] < 0.10 and cal["youden_j"] == 1.0 and cal["tpr"] == 1.0 and cal["fpr"] == 0.0
    assert cal["lost_frames"] == 50 and cal["frames"] == 250
    with pytest.raises(ValueError, match="lost and tracked"):
        calibrate_step_max([r for r in rows if r.add_mm < 10], {1: 100.0}, window=2)
    with pytest.raises(ValueError, match="no step sizes"):
        calibrate_step_max([_row(0, float("nan"), 1.0)], {1: 100.0})
    # at a stated rate: the threshold fires on that share of the object-frames (here 10 %, the
    # most uncertain half of the lost ones)
    rate = calibrate_step_max(rows, {1: 100.0}, window=2, target_rate=0.1)
    assert rate["fire_rate"] == pytest.approx(0.1, abs=0.005) and rate["rule"] == "rate 0.1"
    assert rate["step_max"] > cal["step_max"] and rate["fpr"] == 0.0 and rate["tpr"] == pytest.approx(0.5, abs=0.03)
    with pytest.raises(ValueError, match="target rate"):
        calibrate_step_max(rows, {1: 100.0}, window=2, target_rate=1.5)


class _Updater:
    name = "stub"
    points_per_segment = None

    def __init__(self, own):
        self.auto_step_max = own

    def update(self, requests):
        return []

    def reset(self):
        return None

    def config_dict(self):
        return {}


@pytest.mark.parametrize("text,own,expected", [("auto", 0.021, 0.021), ("auto+budget:10", 0.021, 0.021),
                                               ("auto", None, 0.06), ("auto:10,0.3,5,0.06", 0.021, 0.06)])
def test_plain_auto_reads_the_updaters_own_threshold(text, own, expected):
    loop = TrackingLoop({1: box_model()}, _Updater(own), parse_reinit_policy(text))
    assert loop.policy.step_max == expected
    assert f",{expected:g}" in loop.resolved_config()["reinit"]  # the threshold used, in config.json


def test_a_calibrated_checkpoint_round_trips_and_older_ones_load(tmp_path):
    from trackagent.agent.updater import AgentUpdater

    assert AgentUpdater.from_checkpoint(SHIPPED).auto_step_max is None  # a checkpoint without calibration
    ref = AgentUpdater.from_checkpoint(CHECKPOINTS / "trackagent_ref.pt")  # shipped with its own threshold
    assert 0.04 < ref.auto_step_max < 0.06
    out = write_calibrated_checkpoint(SHIPPED, tmp_path / "cal.pt", {"step_max": 0.0321, "window": 5})
    up = AgentUpdater.from_checkpoint(out)
    assert up.auto_step_max == 0.0321
    assert TrackingLoop({1: box_model()}, up, parse_reinit_policy("auto")).policy.step_max == 0.0321


def test_calibrate_auto_cli_writes_the_checkpoint(tmp_path):
    from trackagent.agent.checkpoint import load_checkpoint
    from trackagent.cli.main import app

    rows = []
    for t in range(12):  # object 1 (diameter 172 mm): tracks 0-5 tracked, 6-11 lost
        lost = t >= 6
        rows += [_row(30 * t + i, 0.2 if lost else 0.02, 40.0 if lost else 3.0, reinit=i == 0, seed=t)
                 for i in range(30)]
    (tmp_path / "run").mkdir()
    write_records(tmp_path / "run" / "records.csv", rows)
    res = CliRunner().invoke(app, ["calibrate-auto", str(tmp_path / "run"), "--checkpoint", str(SHIPPED),
                                   "--checkpoint-out", str(tmp_path / "cal.pt")])
    assert res.exit_code == 0, res.output
    cal = load_checkpoint(tmp_path / "cal.pt").stats["auto"]
    assert 0.02 <= cal["step_max"] < 0.2 and cal["tpr"] == 1.0 and cal["fpr"] == 0.0
    again = CliRunner().invoke(app, ["calibrate-auto", str(tmp_path / "run"), "--checkpoint", str(SHIPPED),
                                     "--checkpoint-out", str(tmp_path / "cal.pt")])
    assert again.exit_code != 0 and "--overwrite" in again.output
