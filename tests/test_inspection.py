"""Failure cases of a run: error windows, event windows, reinits, ordering."""

from __future__ import annotations

import math
import random

import numpy as np

from trackagent.run.inspection import FailureCase, failure_cases
from trackagent.score.records import RecordRow


def _r(index, obj_id=1, add=0.0, event="", reinit=False, reason="", visibility=0.9,
       scene_id=48) -> RecordRow:
    return RecordRow(scene_id=scene_id, im_id=100 + 3 * index, index=index, obj_id=obj_id,
                     reinit=reinit, reinit_reason=reason, event=event, visibility=visibility,
                     n_points=50, add_mm=add, adi_mm=add, render_ms=0.0, preprocess_ms=0.0,
                     update_ms=0.0, total_ms=0.0, pose=np.eye(4), gt=np.eye(4))


def _fields(c: FailureCase) -> tuple:
    return (c.obj_id, c.kind, c.start_index, c.end_index, c.start_im, c.end_im, c.detail)


def _kinds(cases, kind):
    return [(c.start_index, c.end_index) for c in cases if c.kind == kind]


def test_error_windows_split_on_frames_below_threshold():
    adds = [10, 60, 70, 20, 55, 50, 51, 80, 90, 5]  # threshold 50 mm; 50 itself is not above
    rows = [_r(i, add=a) for i, a in enumerate(adds)]
    cases = failure_cases(rows, add_threshold=0.05)
    errs = [c for c in cases if c.kind == "error"]
    assert [(c.start_index, c.end_index) for c in errs] == [(1, 2), (4, 4), (6, 8)]
    assert [(c.start_im, c.end_im) for c in errs] == [(103, 106), (112, 112), (118, 124)]
    assert errs[0].detail == "2 frames, max ADD 70.0 mm"
    assert errs[2].detail == "3 frames, max ADD 90.0 mm"
    assert all(c.obj_id == 1 for c in errs)
    assert len(cases) == 3  # no events, no reinits


def test_threshold_is_metres():
    rows = [_r(0, add=30.0), _r(1, add=10.0)]
    assert _kinds(failure_cases(rows, add_threshold=0.02), "error") == [(0, 0)]
    assert failure_cases(rows, add_threshold=0.05) == []
    assert _kinds(failure_cases(rows, add_threshold=0.005), "error") == [(0, 1)]


def test_lost_track_counts_and_no_gt_does_not():
    rows = [_r(0, add=math.inf), _r(1, add=math.nan), _r(2, add=math.inf)]
    errs = [c for c in failure_cases(rows) if c.kind == "error"]
    assert [(c.start_index, c.end_index) for c in errs] == [(0, 0), (2, 2)]
    assert errs[0].detail == "1 frames, max ADD inf mm"


def test_rows_are_ordered_by_index_before_windowing():
    adds = [0, 60, 60, 0, 60]
    rows = [_r(i, add=a) for i, a in enumerate(adds)]
    random.Random(3).shuffle(rows)
    assert _kinds(failure_cases(rows), "error") == [(1, 2), (4, 4)]


def test_event_windows_split_by_event_name():
    events = ["", "empty_segment", "empty_segment", "nan_pose", "", "empty_segment",
              "no_reinit_pose", "no_reinit_pose"]
    rows = [_r(i, event=e) for i, e in enumerate(events)]
    cases = failure_cases(rows)
    assert [(c.kind, c.start_index, c.end_index, c.detail) for c in cases] == [
        ("empty_segment", 1, 2, "2 frames"),
        ("nan_pose", 3, 3, "1 frames"),
        ("empty_segment", 5, 5, "1 frames"),
        ("no_reinit_pose", 6, 7, "2 frames"),
    ]
    assert (cases[3].start_im, cases[3].end_im) == (118, 121)


def test_reinit_entries_skip_init():
    rows = [_r(0, reinit=True, reason="init"), _r(1), _r(2, reinit=True, reason="every:2", visibility=0.5),
            _r(3), _r(4, reinit=True, reason="visibility 0.12<0.2", visibility=0.123)]
    cases = failure_cases(rows)
    assert [c.kind for c in cases] == ["reinit", "reinit"]
    assert [_fields(c) for c in cases] == [
        (1, "reinit", 2, 2, 106, 106, "trigger every:2, visibility 0.50"),
        (1, "reinit", 4, 4, 112, 112, "trigger visibility 0.12<0.2, visibility 0.12"),
    ]
    # a row with a reason but no reinit flag is not a reinit
    assert failure_cases([_r(0, reinit=False, reason="every:2")]) == []


def test_sorted_by_object_then_start_then_kind():
    rows = []
    for oid in (7, 2):  # object 7 first in the input
        rows += [_r(0, oid, reinit=True, reason="init"),
                 _r(1, oid, add=80.0, event="empty_segment", reinit=True, reason="every:1"),
                 _r(2, oid, add=80.0, event="empty_segment"),
                 _r(3, oid, add=0.0)]
    rows[0], rows[5] = rows[5], rows[0]  # shuffle a little
    cases = failure_cases(rows)
    assert [(c.obj_id, c.start_index, c.kind) for c in cases] == [
        (2, 1, "empty_segment"), (2, 1, "error"), (2, 1, "reinit"),
        (7, 1, "empty_segment"), (7, 1, "error"), (7, 1, "reinit"),
    ]
    assert [c.end_index for c in cases] == [2, 2, 1, 2, 2, 1]


def test_objects_are_windowed_separately():
    # interleaved rows of two objects must not merge or split each other's windows
    rows = []
    for i in range(4):
        rows.append(_r(i, 1, add=80.0 if i in (1, 2) else 0.0))
        rows.append(_r(i, 3, add=80.0 if i != 2 else 0.0))
    cases = failure_cases(rows)
    assert [(c.obj_id, c.start_index, c.end_index) for c in cases] == [(1, 1, 2), (3, 0, 1), (3, 3, 3)]


def test_empty():
    assert failure_cases([]) == []


def test_scenes_are_windowed_separately():
    rows = [_r(i, 1, add=80.0 if i == 1 else 0.0, scene_id=48) for i in range(3)]
    rows += [_r(i, 1, add=80.0 if i == 0 else 0.0, scene_id=49) for i in range(3)]
    cases = failure_cases(rows)
    # two single-frame windows, one per scene
    assert sorted((c.start_index, c.end_index) for c in cases) == [(0, 0), (1, 1)]
    assert all(c.detail.startswith("1 frames") for c in cases)
