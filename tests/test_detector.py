"""The learned loss detector: fitting, its file, the ``learned`` reinit policy in the loop."""

import math

import numpy as np
import pytest
from conftest import H, K, W, box_model, frames_of

from trackagent.errors import EvalError
from trackagent.score.quality import SIGNALS
from trackagent.score.records import RecordRow, read_records, write_records
from trackagent.track.detector import LossDetector, load_detector
from trackagent.track.icp import IcpUpdater
from trackagent.track.loop import TrackingLoop
from trackagent.track.reinit import LearnedTrigger, parse_reinit_policy
from trackagent.track.tracing import rows_from_records
from trackagent.train.detector import detector_samples, fit_logistic, train_detector


def _constant(p: float) -> LossDetector:
    """A detector that answers ``p`` whatever it sees (bias only)."""
    return LossDetector(("visibility",), (0.5,), (1.0,), (0.0,), math.log(p / (1 - p)), 30.0)


def _rows(n_scenes=6, per_scene=200, seed=0):
    """Records rows whose ADD is large exactly when fit_5mm is low (plus noise in the signals)."""
    rng = np.random.default_rng(seed)
    rows = []
    for s in range(n_scenes):
        for i in range(per_scene):
            lost = rng.random() < 0.3
            fit = float(np.clip(rng.normal(0.3 if lost else 0.85, 0.12), 0, 1))
            sig = {k: float(rng.normal()) for k in SIGNALS}
            sig["fit_5mm"] = fit
            rows.append(RecordRow(s, i, i, 1, False, "", "", 0.9, 500, 80.0 if lost else 2.0, 2.0, 0, 0, 0, 0,
                                  np.eye(4), np.eye(4), math.nan, sig))
    return rows


def test_logistic_fit_finds_the_informative_signal():
    rng = np.random.default_rng(1)
    z = rng.normal(size=(2000, 3))
    y = (2.0 * z[:, 1] - 0.5 + 0.3 * rng.normal(size=2000)) > 0
    w, b = fit_logistic(z, y, l2=1e-4)
    assert abs(w[1]) > 5 * max(abs(w[0]), abs(w[2]))
    assert w[1] > 0 and b < 0
    p = 1 / (1 + np.exp(-(z @ w + b)))
    assert ((p > 0.5) == y).mean() > 0.93  # the noise caps it near 0.95


def test_train_detector_on_records_reports_held_out_precision_recall(tmp_path):
    path = tmp_path / "records_trackagent.csv"
    write_records(path, _rows())
    det, report = train_detector([path], lost_mm=30.0, tracker="trackagent")
    assert report["samples"] == 1200 and report["scenes"] == 6
    at_half = next(r for r in report["held_out"]["table"] if r["threshold"] == 0.5)
    assert at_half["precision"] > 0.9 and at_half["recall"] > 0.9
    w = dict(zip(det.signals, det.weights))
    assert w["fit_5mm"] < 0 and abs(w["fit_5mm"]) == max(abs(v) for v in w.values())
    det.save(tmp_path / "d.json")
    back = load_detector(tmp_path / "d.json", "ignored")
    assert back == det and back.path == str(tmp_path / "d.json")
    signals = {k: 0.0 for k in SIGNALS}
    assert det.probability({**signals, "fit_5mm": 0.2}) > 0.9 > 0.1 > det.probability({**signals, "fit_5mm": 0.9})


def test_samples_need_signals():
    rows = [RecordRow(1, 1, 0, 1, True, "init", "", 0.9, 500, 2.0, 2.0, 0, 0, 0, 0, np.eye(4), np.eye(4))]
    with pytest.raises(ValueError, match="no labelled samples"):
        detector_samples([rows], 30.0)


def test_missing_signals_are_imputed_with_the_training_mean():
    det = LossDetector(("visibility", "step"), (0.5, 0.1), (0.1, 0.01), (-1.0, 2.0), 0.0, 30.0)
    assert det.probability({"visibility": 0.5, "step": math.nan}) == pytest.approx(0.5)
    assert det.probability({"visibility": 0.3}) > 0.8


def test_detector_file_errors_name_the_file(tmp_path):
    with pytest.raises(EvalError, match="no loss detector at .*train-detector"):
        load_detector(tmp_path / "none.json", "trackagent")
    bad = tmp_path / "bad.json"
    bad.write_text('{"kind": "something else"}')
    with pytest.raises(EvalError, match="bad.json is not a loss detector file"):
        load_detector(bad, "trackagent")
    with pytest.raises(ValueError, match="unknown"):
        LossDetector(("nosuch",), (0.0,), (1.0,), (1.0,), 0.0, 30.0)


@pytest.mark.parametrize("text,p,window,budget", [("learned", 0.5, 1, 30), ("learned:0.7", 0.7, 1, 0),
                                                  ("learned:0.6,3+budget:30", 0.6, 3, 30)])
def test_learned_policy_round_trips(text, p, window, budget):
    pol = parse_reinit_policy(text)
    assert isinstance(pol, LearnedTrigger) and pol.uses_detector and not pol.uses_visibility
    assert (pol.p_min, pol.window, pol.budget) == (p, window, budget)
    assert parse_reinit_policy(str(pol)) == pol


@pytest.mark.parametrize("bad", ["learned:1.5", "learned:0.5,0", "learned:x", "learned:0.5+budget:0"])
def test_bad_learned_policies_explain(bad):
    with pytest.raises(ValueError, match="learned:P_MIN"):
        parse_reinit_policy(bad)


def test_learned_policy_reinits_where_the_detector_says_lost(moving_box, tmp_path):
    model, poses, depths = moving_box
    frames = list(frames_of(poses, depths))

    def reinits(policy, detector):
        recs = TrackingLoop({1: model}, IcpUpdater(), parse_reinit_policy(policy), detector=detector).track(frames, [1])
        return [i for i, r in enumerate(recs) if r.objects[0].reinit], recs

    always, recs = reinits("learned:0.5", _constant(0.9))
    assert always == list(range(len(frames)))
    assert recs[1].objects[0].reinit_reason == "p_lost 0.90>0.5"
    assert recs[0].objects[0].p_lost == pytest.approx(0.9)
    assert reinits("learned:0.5", _constant(0.1))[0] == [0]
    assert reinits("learned:0.5,3", _constant(0.9))[0] == [0, 3, 6, 9]  # the window refills after each reinit
    assert reinits("learned:0.5+budget:4", _constant(0.9))[0] == [0, 4, 8]
    rows = rows_from_records(recs)
    write_records(tmp_path / "r.csv", rows)
    back = read_records(tmp_path / "r.csv")
    assert [r.p_lost for r in back] == pytest.approx([r.p_lost for r in rows])
    assert back[3].signals == pytest.approx(rows[3].signals, nan_ok=True)


def test_learned_policy_needs_a_detector(moving_box):
    model, _, _ = moving_box
    with pytest.raises(ValueError, match="needs a loss detector"):
        TrackingLoop({1: model}, IcpUpdater(), parse_reinit_policy("learned"))


def test_spin_ambiguity_tells_bodies_of_revolution_from_boxes():
    import trimesh

    from trackagent.data.objects import _make_model
    from trackagent.score.quality import spin_ambiguity

    can = trimesh.creation.cylinder(radius=0.04, height=0.1, sections=64)
    box = trimesh.creation.box(extents=(0.08, 0.06, 0.1))
    s_can = spin_ambiguity(_make_model(1, "can", np.asarray(can.vertices), np.asarray(can.faces), True))
    s_box = spin_ambiguity(_make_model(2, "box", np.asarray(box.vertices), np.asarray(box.faces), False))
    assert s_can < 0.2 < s_box


def test_spin_ambiguous_objects_keep_the_schedule(moving_box):
    """With SPIN above the box's ambiguity, the box is reinitialised every budget frames although
    the detector never fires; with SPIN 0 the detector alone decides (never here)."""
    model, poses, depths = moving_box
    frames = list(frames_of(poses, depths))

    def run(policy):
        recs = TrackingLoop({1: model}, IcpUpdater(), parse_reinit_policy(policy), detector=_constant(0.1)).track(frames, [1])
        return [i for i, r in enumerate(recs) if r.objects[0].reinit], recs

    assert run("learned:0.5+budget:4")[0] == [0]
    spun, recs = run("learned:0.5,1,0.99+budget:4")
    assert spun == [0, 4, 8] and recs[4].objects[0].reinit_reason == "every:4 (spin)"
    assert str(parse_reinit_policy("learned:0.5,1,0.99+budget:4")) == "learned:0.5,1,0.99+budget:4"


def test_pooled_budget_lets_one_object_spend_anothers_credit(egl_renderer_cls):
    """A box and a can side by side; the detector never fires; the can (spin-ambiguous) is due
    every 2 frames. With a per-object budget of 4 it gets its own credits only (frames 4, 8);
    pooled, the box's unspent credits pay too (4, 6, 8, 10) — never more than the two objects'
    credits together."""
    import trimesh

    from trackagent.data.frame import CameraInfo, Frame, ObjectAnnotation
    from trackagent.data.objects import _make_model
    from trackagent.geometry import make_transform

    can_mesh = trimesh.creation.cylinder(radius=0.03, height=0.08, sections=48)
    box = box_model(1)
    can = _make_model(2, "can", np.asarray(can_mesh.vertices), np.asarray(can_mesh.faces), True)
    r = egl_renderer_cls(W, H)
    r.add_mesh(1, box.vertices, box.faces)
    r.add_mesh(2, can.vertices, can.faces)
    frames = []
    for i in range(12):
        t1 = make_transform(np.eye(3), [-0.06 + 0.002 * i, 0.0, 0.7])
        t2 = make_transform(np.eye(3), [0.06, 0.002 * i, 0.7])
        depth = r.render(K, [(1, t1), (2, t2)]).depth
        frames.append(Frame(0, i + 1, CameraInfo(K, 0.1), depth, (ObjectAnnotation(1, t1), ObjectAnnotation(2, t2))))

    def reinits(policy):
        recs = TrackingLoop({1: box, 2: can}, IcpUpdater(), parse_reinit_policy(policy),
                            detector=_constant(0.1)).track(frames, [1, 2])
        return [[i for i, rec in enumerate(recs) if rec.objects[k].reinit] for k in range(2)]

    assert reinits("learned:0.5,1,0.2,2+budget:4") == [[0], [0, 4, 8]]
    assert reinits("learned:0.5,1,0.2,2+pool:4") == [[0], [0, 4, 6, 8, 10]]
