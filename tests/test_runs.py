"""Run directories: records table round trip, its errors, and atomic JSON."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
from conftest import box_model
from scipy.spatial.transform import Rotation

from trackagent.files import write_json
from trackagent.score.metrics import pose_errors_mm
from trackagent.score.records import (
    COLUMNS,
    OPTIONAL_COLUMNS,
    RecordRow,
    RunError,
    read_records,
    write_records,
)
from trackagent.track.tracing import FrameRecord, ObjectFrameRecord, rows_from_records


def _pose(seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    T = np.eye(4)
    T[:3, :3] = Rotation.random(random_state=seed).as_matrix()
    T[:3, 3] = rng.uniform([-0.2, -0.2, 0.4], [0.2, 0.2, 1.5])
    return T


def _row(index=0, obj_id=1, add=12.5, adi=3.25, pose=None, gt=None, **kw) -> RecordRow:
    base = dict(scene_id=48, im_id=index + 1, index=index, obj_id=obj_id, reinit=False,
                reinit_reason="", event="", visibility=0.8125, n_points=321, add_mm=add,
                adi_mm=adi, render_ms=1.25, preprocess_ms=2.5, update_ms=3.75, total_ms=7.5,
                pose=_pose(index) if pose is None else pose, gt=gt)
    base.update(kw)
    return RecordRow(**base)


_TIMINGS = {"render": 1.0, "preprocess": 2.0, "update": 3.0, "total": 6.0}


def _frame(index, objects) -> FrameRecord:
    return FrameRecord(scene_id=48, im_id=10 + index, index=index, objects=tuple(objects),
                       timings_ms=dict(_TIMINGS))


def _obj(obj_id, pose, gt, model=None, **kw) -> ObjectFrameRecord:
    if model is not None:  # the errors as the tracking loop computes them
        kw["add_mm"], kw["adi_mm"] = pose_errors_mm(model, pose, gt)
    return ObjectFrameRecord(obj_id=obj_id, cam_from_model=pose, cam_from_model_init=pose,
                             cam_from_model_gt=gt, visibility=kw.pop("visibility", 0.5),
                             n_points=kw.pop("n_points", 100), reinit=kw.pop("reinit", False), **kw)


# ------------------------------------------------------------------------ rows_from_records

def test_loop_errors_nan_without_gt_inf_for_nan_pose_carried_into_rows():
    model = box_model(3)
    gt = _pose(1)
    est = gt.copy()
    est[:3, 3] += [0.01, 0.0, 0.0]  # pure 10 mm translation: ADD is exactly 10 mm
    records = [
        _frame(0, [_obj(3, gt.copy(), gt, model=model, reinit=True, reinit_reason="init")]),
        _frame(1, [_obj(3, est, gt, model=model, event="")]),
        _frame(2, [_obj(3, np.full((4, 4), np.nan), gt, model=model, event="empty_segment")]),
        _frame(3, [_obj(3, est, None, model=model)]),
        _frame(4, [_obj(3, np.full((4, 4), np.nan), None, model=model)]),
    ]
    rows = rows_from_records(records)
    assert [(r.index, r.im_id, r.obj_id) for r in rows] == [(i, 10 + i, 3) for i in range(5)]
    assert rows[0].add_mm == pytest.approx(0.0, abs=1e-9) and rows[0].adi_mm == pytest.approx(0.0, abs=1e-9)
    assert rows[0].reinit and rows[0].reinit_reason == "init"
    assert rows[1].add_mm == pytest.approx(10.0, abs=1e-9)
    assert 0.0 <= rows[1].adi_mm <= 10.0 + 1e-9
    assert rows[2].add_mm == math.inf and rows[2].adi_mm == math.inf
    assert rows[2].event == "empty_segment"
    for r in rows[3:]:
        assert math.isnan(r.add_mm) and math.isnan(r.adi_mm)
        assert r.gt is None
    assert (rows[1].render_ms, rows[1].preprocess_ms, rows[1].update_ms, rows[1].total_ms) == (1.0, 2.0, 3.0, 6.0)


def test_rows_from_records_one_row_per_frame_and_object_in_order():
    T = _pose(5)
    records = [_frame(i, [_obj(2, T, T), _obj(1, T, T)]) for i in range(3)]
    rows = rows_from_records(records)
    assert [(r.index, r.obj_id) for r in rows] == [(0, 2), (0, 1), (1, 2), (1, 1), (2, 2), (2, 1)]


# --------------------------------------------------------------------------------- round trip

def test_records_round_trip(tmp_path: Path):
    gt = _pose(7)
    rows = [
        _row(0, reinit=True, reinit_reason="init", gt=gt),
        _row(1, obj_id=5, add=math.nan, adi=math.nan, gt=None, visibility=math.nan),
        _row(2, add=math.inf, adi=math.inf, pose=np.full((4, 4), np.nan), gt=gt,
             event="empty_segment", n_points=0),
        _row(3, reinit=True, reinit_reason="visibility 0.12<0.2", gt=gt, add=49.999, adi=0.001),
    ]
    path = tmp_path / "records.csv"
    write_records(path, rows)
    assert not list(tmp_path.glob("*.tmp")), "temp file left behind"
    back = read_records(tmp_path)  # a run directory works as well as the file
    assert len(back) == len(rows)
    for a, b in zip(rows, back):
        assert (b.scene_id, b.im_id, b.index, b.obj_id) == (a.scene_id, a.im_id, a.index, a.obj_id)
        assert (b.reinit, b.reinit_reason, b.event, b.n_points) == (a.reinit, a.reinit_reason, a.event, a.n_points)
        assert b.pose.shape == (4, 4)
        np.testing.assert_allclose(b.pose[:3], a.pose[:3], atol=1e-6, equal_nan=True)
        assert np.array_equal(b.pose[3], [0, 0, 0, 1])
        if a.gt is None:
            assert b.gt is None
        else:
            np.testing.assert_allclose(b.gt, a.gt, atol=1e-6)
        for f in ("add_mm", "adi_mm"):
            x, y = getattr(a, f), getattr(b, f)
            if math.isnan(x):
                assert math.isnan(y)
            else:
                assert y == pytest.approx(x, abs=5e-4)
        assert (b.visibility == pytest.approx(a.visibility, abs=5e-5)) or (math.isnan(a.visibility) and math.isnan(b.visibility))
        assert (b.render_ms, b.preprocess_ms, b.update_ms, b.total_ms) == (1.25, 2.5, 3.75, 7.5)
    assert back[2].add_mm == math.inf
    assert np.isnan(back[2].pose[:3]).all()
    # the header is exactly the documented column list
    assert path.read_text().splitlines()[0].split(",") == COLUMNS + OPTIONAL_COLUMNS


def test_write_records_replaces_existing_file(tmp_path: Path):
    path = tmp_path / "records.csv"
    write_records(path, [_row(0), _row(1)])
    write_records(path, [_row(5)])
    assert [r.index for r in read_records(path)] == [5]


# ------------------------------------------------------------------------------ read errors

def test_read_records_missing(tmp_path: Path):
    with pytest.raises(RunError, match="no records table") as exc:
        read_records(tmp_path / "nope")
    assert "trackagent track --out" in str(exc.value)
    with pytest.raises(RunError, match=str(tmp_path / "records.csv")):
        read_records(tmp_path)  # a directory without records.csv


def test_read_records_wrong_columns(tmp_path: Path):
    p = tmp_path / "records.csv"
    p.write_text("scene_id,im_id,obj_id\n48,1,1\n")
    with pytest.raises(RunError, match="columns differ") as exc:
        read_records(p)
    assert str(p) in str(exc.value)
    empty = tmp_path / "empty.csv"
    empty.write_text("")
    with pytest.raises(RunError, match="columns differ"):
        read_records(empty)


@pytest.mark.parametrize("field,value", [("im_id", "one"), ("add_mm", "x"), ("pose", "1 2 3"),
                                         ("n_points", "1.5")])
def test_read_records_malformed_row_names_file_and_line(tmp_path: Path, field, value):
    p = tmp_path / "records.csv"
    write_records(p, [_row(0), _row(1), _row(2)])
    lines = p.read_text().splitlines()
    header = lines[0].split(",")
    cells = lines[3].split(",")  # file line 4 = the third data row
    cells[header.index(field)] = value
    lines[3] = ",".join(cells)
    p.write_text("\n".join(lines) + "\n")
    with pytest.raises(RunError, match=rf"{p}:4: malformed row"):
        read_records(p)


def test_read_records_short_row_is_malformed(tmp_path: Path):
    p = tmp_path / "records.csv"
    write_records(p, [_row(0)])
    p.write_text(p.read_text() + "48,2,1\n")
    with pytest.raises(RunError, match=rf"{p}:3: malformed row"):
        read_records(p)


def test_read_records_line_number_after_blank_line(tmp_path: Path):
    p = tmp_path / "records.csv"
    write_records(p, [_row(0)])
    lines = p.read_text().splitlines()
    assert lines[1].startswith("48,")
    bad = "x" + lines[1][2:]  # scene_id "x"
    p.write_text("\n".join([lines[0], "", bad]) + "\n")  # bad row on file line 3
    with pytest.raises(RunError, match=rf"{p}:3: malformed row"):
        read_records(p)


# ------------------------------------------------------------------------------- write_json

def test_write_json_numpy_values_and_atomic(tmp_path: Path):
    path = tmp_path / "summary.json"
    obj = {"a": np.float32(0.5), "b": np.int64(7), "c": np.arange(3), "d": np.eye(2),
           "p": Path("x/y"), "nested": [{"e": np.float64(1.25)}]}
    write_json(path, obj)
    assert json.loads(path.read_text()) == {"a": 0.5, "b": 7, "c": [0, 1, 2],
                                            "d": [[1.0, 0.0], [0.0, 1.0]], "p": "x/y",
                                            "nested": [{"e": 1.25}]}
    assert sorted(p.name for p in tmp_path.iterdir()) == ["summary.json"]


def test_write_json_failure_keeps_old_file(tmp_path: Path):
    path = tmp_path / "config.json"
    write_json(path, {"ok": 1})
    with pytest.raises(TypeError, match="not JSON serialisable"):
        write_json(path, {"bad": object()})
    assert json.loads(path.read_text()) == {"ok": 1}
    assert sorted(p.name for p in tmp_path.iterdir()) == ["config.json"]


def test_write_json_numpy_bool(tmp_path: Path):
    write_json(tmp_path / "x.json", {"flag": np.bool_(True)})
    assert json.loads((tmp_path / "x.json").read_text()) == {"flag": True}
