import numpy as np
import pytest

from trackagent.data.bop import ResultRow, write_results_csv
from trackagent.data.frame import CameraInfo, Frame, ObjectAnnotation
from trackagent.track.reinit import GtSource, parse_reinit_policy, parse_reinit_source


@pytest.mark.parametrize("text,kind", [("none", "none"), ("every:30", "every"), ("visibility:15,0.2", "visibility"),
                                       ("auto:5,0.4,8,0.03", "auto")])
def test_parse_policies(text, kind):
    p = parse_reinit_policy(text)
    assert p.kind == kind and str(p) == text


@pytest.mark.parametrize("bad", ["every", "every:0", "every:x", "visibility:5", "visibility:5,2", "sometimes",
                                 "auto:5,0.5,0,0.1", "auto:5,0.5,3", "auto:5,0.5,3,-1"])
def test_bad_policies_explain(bad):
    with pytest.raises(ValueError, match="every:N"):
        parse_reinit_policy(bad)


def test_plain_visibility_means_the_tuned_default():
    p = parse_reinit_policy("visibility")
    assert (p.kind, p.tau, p.min_fraction) == ("visibility", 0.005, 0.5)


def test_auto_policy_thresholds():
    p = parse_reinit_policy("auto:5,0.4,8,0.03")
    assert (p.tau, p.min_fraction, p.step_window, p.step_max) == (0.005, 0.4, 8, 0.03)
    assert p.visibility_threshold == 0.4 and p.step_threshold == 0.03
    assert parse_reinit_policy("every:30").step_threshold is None
    assert parse_reinit_policy("auto").kind == "auto"


@pytest.mark.parametrize("text,budget", [("auto+budget:30", 30), ("visibility:5,0.5+budget:7", 7),
                                         ("auto:5,0.4,8,0.03+budget:2", 2), ("auto", 30),
                                         ("auto:10,0.3,5,0.06", 0)])
def test_budget_round_trips(text, budget):
    p = parse_reinit_policy(text)
    assert p.budget == budget and parse_reinit_policy(str(p)) == p
    assert str(p).endswith(f"+budget:{budget}") == (budget > 0)


@pytest.mark.parametrize("bad", ["every:30+budget:3", "none+budget:3", "auto+budget:0", "auto+budget:x",
                                 "auto+budgets:3", "auto+"])
def test_bad_budgets_explain(bad):
    with pytest.raises(ValueError, match="budget:N"):
        parse_reinit_policy(bad)


def test_budget_credit():
    """One triggered reinit per N tracked frames: never ahead of every:N."""
    p = parse_reinit_policy("auto+budget:10")
    assert not p.within_budget(9, 0) and p.within_budget(10, 0) and not p.within_budget(19, 1)
    assert p.within_budget(35, 1) and p.within_budget(35, 2) and not p.within_budget(35, 3)
    assert parse_reinit_policy("auto:10,0.3,5,0.06").within_budget(0, 99)
    # plain auto is budgeted: never ahead of every:30
    assert str(parse_reinit_policy("auto")) == "auto+budget:30"  # plain: the updater may bring its threshold
    assert str(parse_reinit_policy("auto:10,0.3,5,0.06+budget:30")) == "auto:10,0.3,5,0.06+budget:30"
    assert not parse_reinit_policy("auto").within_budget(29, 0)


def test_gt_source_and_bad_source():
    T = np.eye(4)
    T[2, 3] = 1.0
    f = Frame(48, 1, CameraInfo(np.eye(3), 0.1), np.zeros((2, 2), np.float32), (ObjectAnnotation(5, T),))
    assert np.array_equal(GtSource().pose(f, 5), T)
    assert GtSource().pose(f, 6) is None
    with pytest.raises(ValueError, match="results:FILE"):
        parse_reinit_source("posecnn")


def test_results_source_takes_best_score(tmp_path):
    from trackagent.data.bop import ResultRow, write_results_csv

    a, b = np.eye(4), np.eye(4)
    a[:3, 3] = [0, 0, 0.5]
    b[:3, 3] = [0.1, 0, 0.7]
    path = tmp_path / "est.csv"
    write_results_csv(path, [ResultRow(48, 1, 5, 0.2, a, 0.01), ResultRow(48, 1, 5, 0.9, b, 0.01)])
    src = parse_reinit_source(f"results:{path}")
    f = Frame(48, 1, CameraInfo(np.eye(3), 0.1), np.zeros((2, 2), np.float32))
    assert np.allclose(src.pose(f, 5), b, atol=1e-6)
    assert src.pose(f, 6) is None
    assert src.pose(Frame(48, 2, f.camera, f.depth), 5) is None


def test_a_results_file_must_cover_the_first_frame(tmp_path):
    a = np.eye(4)
    a[:3, 3] = [0, 0, 0.5]
    path = tmp_path / "est.csv"
    write_results_csv(path, [ResultRow(48, 1, 5, 0.9, a, 0.01), ResultRow(48, 2, 5, 0.9, a, 0.01)])
    src = parse_reinit_source(f"results:{path}")
    src.check_covers(48, 1, [5])
    with pytest.raises(ValueError, match=r"no pose of object\(s\) \[6\] in image 1 of scene 48.*objects \[5\]"):
        src.check_covers(48, 1, [5, 6])
    with pytest.raises(ValueError, match=r"scene 0, the first frame tracked; the file holds scenes \[48\]"):
        src.check_covers(0, 0, [5])  # a BOP CSV of scene 48 given for a --source run (scene id 0)
    tiny = a.copy()
    tiny[:3, 3] = [0, 0, 0.0005]  # t written in metres: 0.5 "mm"
    write_results_csv(tmp_path / "m.csv", [ResultRow(48, 1, 5, 0.9, tiny, 0.01)])
    with pytest.raises(ValueError, match="t in metres"):
        parse_reinit_source(f"results:{tmp_path / 'm.csv'}").check_covers(48, 1, [6])
    (tmp_path / "empty.csv").write_text("scene_id,im_id,obj_id,score,R,t,time\n")
    with pytest.raises(ValueError, match="holds no results rows"):
        parse_reinit_source(f"results:{tmp_path / 'empty.csv'}").check_covers(48, 1, [5])
