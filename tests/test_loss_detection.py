"""benchmarks/loss_detection.py: precision / recall of the auto policy's signals, recomputed
from a records table."""

import importlib.util
import math
from pathlib import Path

import numpy as np

from trackagent.score.records import RecordRow

_spec = importlib.util.spec_from_file_location(
    "loss_detection", Path(__file__).parents[1] / "benchmarks" / "loss_detection.py")
loss_detection = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(loss_detection)


def _row(index, add_mm, step, vis=0.9, reinit=False, obj_id=1):
    eye = np.eye(4)
    return RecordRow(scene_id=0, im_id=index, index=index, obj_id=obj_id, reinit=reinit,
                     reinit_reason="init" if reinit else "", event="", visibility=vis, n_points=500,
                     add_mm=add_mm, adi_mm=add_mm, render_ms=1, preprocess_ms=1, update_ms=1, total_ms=3,
                     pose=eye, gt=eye, step_size=step)


def test_signals_scored_against_lost_samples():
    # window 2, step_max 0.1, visibility below 0.3 fires; lost above 50 mm
    steps = [0.05, 0.05, 0.05, 0.3, 0.3, 0.05, 0.05]
    adds = [1, 1, 1, 80, 90, 2, 60]
    rows = [_row(i, a, s, reinit=(i == 0)) for i, (a, s) in enumerate(zip(adds, steps))]
    rows.append(_row(7, 70, 0.05, vis=0.1))  # lost, seen by visibility only
    rep = loss_detection.detection_report(rows, "auto:10,0.3,2,0.1", lost_mm=50)
    assert rep["samples"] == 7  # the init frame is left out
    # step averages of frames 1..7: 0.05 0.05 0.175 0.3 0.175 0.05 0.05 -> fired on 3, 4, 5
    assert rep["step"]["fired"] == 3 and rep["step"]["true_positives"] == 2
    assert math.isclose(rep["step"]["precision"], 2 / 3) and math.isclose(rep["step"]["recall"], 2 / 4)
    assert rep["visibility"] == {"fired": 1, "lost": 4, "true_positives": 1, "precision": 1.0, "recall": 0.25}
    assert rep["either"]["true_positives"] == 3
    assert math.isclose(rep["lost_fraction"], 4 / 7)


def test_window_restarts_at_a_reinit():
    rows = [_row(0, 1, 0.5, reinit=True), _row(1, 1, 0.5), _row(2, 1, 0.01, reinit=True), _row(3, 1, 0.01)]
    s = loss_detection.samples(rows, window=2)
    assert s["step"][0] == 0.5 and s["step"][1] == 0.01  # frame 3 averages only steps since the reinit


def test_learned_detector_scored_from_the_signal_columns():
    from dataclasses import replace

    from trackagent.track.detector import LossDetector

    det = LossDetector(("fit_5mm",), (0.5,), (0.1,), (-10.0,), 0.0, 30.0)  # lost when fit_5mm < 0.5
    fits = [0.9, 0.9, 0.2, 0.3, 0.9]
    adds = [1, 1, 80, 5, 70]
    rows = [replace(_row(i, a, 0.05, reinit=(i == 0)), signals={"fit_5mm": f}) for i, (a, f) in enumerate(zip(adds, fits))]
    rep = loss_detection.detection_report(rows, "auto:10,0.3,2,0.1", lost_mm=50, detector=det, p_min=0.5)
    assert rep["learned"] == {"p_min": 0.5, "fired": 2, "lost": 2, "true_positives": 1, "precision": 0.5, "recall": 0.5}
    assert len(rep["learned_sweep"]) == 9
    plain = loss_detection.detection_report([replace(r, signals={}) for r in rows], "auto:10,0.3,2,0.1", detector=det)
    assert "learned" not in plain  # records without signal columns: nothing to score
