import numpy as np
from trackagent.score.health import LOST_FRONT, health, outcome
from trackagent.score.records import RecordRow


def _pose(x):
    T = np.eye(4)
    T[:3, 3] = [x, 0.0, 0.5]
    return T


def _row(index, x, event="", reinit=False, front=0.01, obj_id=1, n_points=300):
    return RecordRow(scene_id=1, im_id=index, index=index, obj_id=obj_id, reinit=reinit,
                     reinit_reason=("init" if index == 0 else "every:30") if reinit else "", event=event, visibility=0.9, n_points=n_points,
                     add_mm=1.0, adi_mm=1.0, render_ms=0, preprocess_ms=0, update_ms=0, total_ms=0,
                     pose=_pose(x) if x is not None else np.full((4, 4), np.nan), gt=_pose(0.0),
                     signals={"proj_front": front})


def test_outcomes_follow_the_events_and_a_nan_pose():
    assert outcome(_row(0, 0.0)) == "updated"
    assert outcome(_row(0, 0.0, event="empty_segment")) == "empty"
    assert outcome(_row(0, 0.0, event="no_depth")) == "no_depth"
    assert outcome(_row(0, 0.0, event="nan_pose")) == "nan"
    assert outcome(_row(0, 0.0, event="lost")) == "lost"
    assert outcome(_row(0, None)) == "no_pose"


def test_a_tracking_run_counts_its_outcomes_and_has_no_problem():
    rows = [_row(0, 0.0, reinit=True), _row(1, 0.001), _row(2, 0.002, front=2 * LOST_FRONT),
            _row(3, 0.002, event="empty_segment", n_points=3), _row(4, 0.05, reinit=True)]
    h = health(rows)
    assert h.counts == {"updated": 4, "empty": 1, "no_depth": 0, "nan": 0, "lost": 0, "no_pose": 0}
    assert (h.reinit, h.judged_lost, h.moved) == (1, 1, 2)  # the initial pose is not a re-initialisation
    assert h.problems() == []
    line = h.line()
    assert line.startswith("5 object-frames: 4 updated, 1 held (empty segment)") and "1 judged lost" in line


def test_every_segment_empty_is_a_problem_even_with_reinits():
    rows = [_row(i, 0.0, event="empty_segment", reinit=i % 2 == 0, n_points=0) for i in range(6)]
    (problem,) = health(rows).problems()
    assert "no object-frame was updated" in problem and "6 empty" in problem


def test_poses_that_never_move_are_a_problem_but_reinits_alone_are_not():
    still = [_row(0, 0.0, reinit=True)] + [_row(i, 0.0) for i in range(1, 5)]
    (problem,) = health(still).problems()
    assert "no update moved a pose" in problem
    # each frame re-initialised: nothing to compare, no verdict
    assert health([_row(i, 0.01 * i, reinit=True) for i in range(4)]).problems() == []
    # the reinit jump itself is not a move: objects 1 and 2 tracked apart
    jumps = [_row(0, 0.0, reinit=True), _row(1, 0.0), _row(2, 0.05, reinit=True), _row(3, 0.05)]
    assert "no update moved" in health(jumps).problems()[0]


def test_all_nan_poses_are_a_problem():
    (problem,) = health([_row(i, None, event="no_reinit_pose") for i in range(3)]).problems()
    assert "NaN" in problem
