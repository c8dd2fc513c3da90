"""Pure parts of the evaluation path (data.catalog, run.sequence, score.summary): id parsing, dataset names, frame selection, summaries."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from trackagent.data.bop import BopDataset, BopError, SceneFrame, write_scene
from trackagent.data.catalog import (
    open_dataset,
    parse_ids,
    parse_scene,
    resolve_dataset,
)
from trackagent.data.frame import CameraInfo, ObjectAnnotation
from trackagent.errors import EvalError
from trackagent.run.sequence import RunConfig, run_frame_ids
from trackagent.score.records import RecordRow
from trackagent.score.summary import METRICS_NOTE, summarise, table_markdown

# ------------------------------------------------------------------------------- parse_scene


@pytest.mark.parametrize("text,expected", [("48", 48), ("seq48", 48), ("000048", 48), (" Seq0048 ", 48),
                                           ("0", 0), ("7", 7)])
def test_parse_scene(text, expected):
    assert parse_scene(text) == expected


@pytest.mark.parametrize("bad", ["", "seq", "abc", "48a", "-1", "4 8", "scene48", "48.0"])
def test_parse_scene_bad(bad):
    with pytest.raises(EvalError, match="use e.g. 48, seq48 or 000048"):
        parse_scene(bad)


# --------------------------------------------------------------------------------- parse_ids

@pytest.mark.parametrize("text,expected", [
    ("48-53", [48, 49, 50, 51, 52, 53]),
    ("1,5,7", [1, 5, 7]),
    ("48-50,52", [48, 49, 50, 52]),
    ("7,1,5", [1, 5, 7]),
    ("seq48-seq50", [48, 49, 50]),
    ("52, 48-49 ,", [48, 49, 52]),
    ("5-5", [5]),
])
def test_parse_ids(text, expected):
    assert parse_ids(text) == expected


@pytest.mark.parametrize("bad", ["48-", "-5", "1-2-3", "a-b", "1,x"])
def test_parse_ids_bad(bad):
    with pytest.raises(EvalError, match="bad id list"):
        parse_ids(bad)


@pytest.mark.parametrize("twice, named", [("1,1", "1"), ("7,1,5,5", "5"), ("48-50,49", "49"), ("1-3,2-4", "2, 3")])
def test_parse_ids_refuses_an_id_named_twice(twice, named):
    with pytest.raises(EvalError, match=f"{named} named twice"):
        parse_ids(twice)


def test_parse_ids_reversed_range_and_empty():
    with pytest.raises(EvalError, match="end is smaller than the start"):
        parse_ids("53-48")
    with pytest.raises(EvalError, match="empty id list"):
        parse_ids(" , ")


# --------------------------------------------------------------------------- resolve_dataset

def test_resolve_dataset_env(monkeypatch, tmp_path: Path):
    monkeypatch.setenv("TRACKAGENT_DATA", str(tmp_path))
    assert resolve_dataset("ycbv-synth") == tmp_path / "ycbv-synth"
    assert resolve_dataset("ycbv-replica") == tmp_path / "ycbv-replica"
    assert resolve_dataset("ycbv") == tmp_path / "ycbv"
    assert resolve_dataset("some/where") == Path("some/where")
    monkeypatch.delenv("TRACKAGENT_DATA")
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "cache"))
    assert resolve_dataset("ycbv") == tmp_path / "cache" / "trackagent" / "ycbv"  # not ./data


def test_open_dataset_missing_names_hint(monkeypatch, tmp_path: Path):
    monkeypatch.setenv("TRACKAGENT_DATA", str(tmp_path))
    with pytest.raises(EvalError, match="trackagent load ycbv-synth") as exc:
        open_dataset("ycbv-synth")
    assert str(tmp_path / "ycbv-synth") in str(exc.value)
    with pytest.raises(EvalError, match="check the path"):
        open_dataset(str(tmp_path / "nope"))


# ------------------------------------------------------------------------------- run_frame_ids

K = np.array([[10.0, 0, 2], [0, 10.0, 2], [0, 0, 1]])


def _scene_frames(ids):
    T = np.eye(4)
    T[2, 3] = 0.5
    return [SceneFrame(im_id=i, camera=CameraInfo(K, 0.1), depth=np.full((4, 4), 0.5, np.float32),
                       gt=(ObjectAnnotation(1, T),)) for i in ids]


@pytest.fixture
def tiny_ds(tmp_path: Path) -> BopDataset:
    root = tmp_path / "ds"
    write_scene(root / "test" / "000048", _scene_frames(range(1, 9)), keyframes=[2, 4, 6, 8])
    write_scene(root / "test" / "000049", _scene_frames(range(1, 4)))  # no keyframes.json
    return BopDataset(root)


def test_frame_ids_all_and_max_frames(tiny_ds):
    s = tiny_ds.scene(48)
    assert run_frame_ids(s, RunConfig(frames="all")) == list(range(1, 9))
    assert run_frame_ids(s, RunConfig(frames="all", max_frames=3)) == [1, 2, 3]
    assert run_frame_ids(s, RunConfig(frames="all", max_frames=100)) == list(range(1, 9))


def test_frame_ids_keyframes(tiny_ds):
    s = tiny_ds.scene(48)
    assert run_frame_ids(s, RunConfig()) == [2, 4, 6, 8]  # keyframes is the default protocol
    assert run_frame_ids(s, RunConfig(frames="keyframes", max_frames=2)) == [2, 4]


def test_frame_ids_keyframes_file_txt(tiny_ds, tmp_path: Path):
    f = tmp_path / "keyframes_test.txt"
    f.write_text("# toolbox list\ndata/0048/000005\ndata/0048/000003\n\n"
                 "data/0049/000001\n")
    s = tiny_ds.scene(48)
    # overrides keyframes.json; sorted
    assert run_frame_ids(s, RunConfig(keyframes_file=str(f))) == [3, 5]
    assert run_frame_ids(tiny_ds.scene(49), RunConfig(keyframes_file=str(f))) == [1]
    assert run_frame_ids(s, RunConfig(keyframes_file=str(f), max_frames=1)) == [3]
    f.write_text("data/0048/000005\ndata/0048/000099\n")  # a list for a longer scene: refused, not a silent subset
    with pytest.raises(EvalError, match=r"lists 1 keyframe\(s\) of scene 48 that are not images of it \(99;"):
        run_frame_ids(s, RunConfig(keyframes_file=str(f)))


def test_frame_ids_keyframes_file_json(tiny_ds, tmp_path: Path):
    f = tmp_path / "keyframes.json"
    f.write_text(json.dumps({"keyframes": [3, 1]}))
    assert run_frame_ids(tiny_ds.scene(48), RunConfig(keyframes_file=str(f))) == [1, 3]
    # a keyframes.json applies to any scene, and gives a scene without keyframes.json some
    assert run_frame_ids(tiny_ds.scene(49), RunConfig(keyframes_file=str(f))) == [1, 3]


def test_frame_ids_keyframes_file_errors(tiny_ds, tmp_path: Path):
    f = tmp_path / "keyframe.txt"
    f.write_text("data/0050/000001\n")
    with pytest.raises(EvalError, match="lists no keyframes of scene 48"):
        run_frame_ids(tiny_ds.scene(48), RunConfig(keyframes_file=str(f)))
    g = tmp_path / "other.txt"
    g.write_text("data/0048/000050\n")
    with pytest.raises(EvalError, match="not images of it"):
        run_frame_ids(tiny_ds.scene(48), RunConfig(keyframes_file=str(g)))
    with pytest.raises((EvalError, BopError), match="keyframe file not found"):
        run_frame_ids(tiny_ds.scene(48), RunConfig(keyframes_file=str(tmp_path / "missing.txt")))


def test_frame_ids_missing_keyframes_explains(tiny_ds):
    with pytest.raises(EvalError, match="--frames all") as exc:
        run_frame_ids(tiny_ds.scene(49), RunConfig(frames="keyframes"))
    assert "scene 49" in str(exc.value) and "keyframes.json" in str(exc.value)
    assert run_frame_ids(tiny_ds.scene(49), RunConfig(frames="all")) == [1, 2, 3]


def test_frame_ids_bad_frames_option(tiny_ds):
    with pytest.raises(EvalError, match="use keyframes or all"):
        run_frame_ids(tiny_ds.scene(48), RunConfig(frames="every"))


# -------------------------------------------------------------------------------- summarise

def _r(index, obj_id, add, adi, reinit=False, reason="", scene_id=48) -> RecordRow:
    return RecordRow(scene_id=scene_id, im_id=index + 1, index=index, obj_id=obj_id, reinit=reinit,
                     reinit_reason=reason, event="", visibility=1.0, n_points=10, add_mm=add,
                     adi_mm=adi, render_ms=0.0, preprocess_ms=0.0, update_ms=0.0, total_ms=0.0,
                     pose=np.eye(4), gt=None if math.isnan(add) else np.eye(4))


def _rows_icp():
    return [
        # object 1: ADD 0 / 50 mm -> 75 %, ADI 0 / 10 mm -> 95 %
        _r(0, 1, 0.0, 0.0, True, "init"),
        _r(1, 1, 50.0, 10.0, True, "every:30"),
        _r(2, 1, math.nan, math.nan),  # no GT: not a sample
        # object 5: ADD 100 mm (-> 0) and a lost track (inf -> 0); ADI 20 mm -> 80, inf -> 0
        _r(0, 5, 100.0, 20.0, True, "init"),
        _r(1, 5, math.inf, math.inf, True, "visibility 0.10<0.2"),
        _r(2, 5, 250.0, 150.0),  # beyond 0.1 m: clipped to 0
    ]


def _expected():
    # exact area; VOCap = exact + 100 * (largest error <= 0.1 m) / (0.1 m * n); no object here is
    # in the ADD(-S) symmetric list, so ADD(-S) = ADD
    return {
        "dataset": "ycbv-synth",
        "protocol": {"frames": "keyframes", "reinit": "every:30", "init": "gt"},
        "metrics": METRICS_NOTE,
        "trackers": {
            "icp": {
                "all": {"add_auc": (100 + 50 + 0 + 0 + 0) / 5, "adi_auc": (100 + 90 + 80 + 0 + 0) / 5,
                        "adds_auc": 30.0, "add_vocap": 30.0 + 20.0, "adi_vocap": 54.0 + 4.0,
                        "adds_vocap": 50.0, "samples": 5},
                "objects": {
                    "1": {"name": "002_master_chef_can", "add_auc": 75.0, "adi_auc": 95.0, "adds_auc": 75.0,
                          "add_vocap": 75.0 + 25.0, "adi_vocap": 95.0 + 5.0, "adds_vocap": 100.0,
                          "samples": 2, "reinits": 1},
                    "5": {"name": "006_mustard_bottle", "add_auc": 0.0, "adi_auc": 80 / 3, "adds_auc": 0.0,
                          "add_vocap": 100 / 3, "adi_vocap": 80 / 3 + 20 / 3, "adds_vocap": 100 / 3,
                          "samples": 3, "reinits": 1},
                },
                "reinits": 2,
                "ms_per_frame": 12.5,
                "first_frame_ms": 0.0,
            },
            "other": {
                "all": {"add_auc": 75.0, "adi_auc": 90.0, "adds_auc": 75.0, "add_vocap": 100.0,
                        "adi_vocap": 100.0, "adds_vocap": 100.0, "samples": 1},
                "objects": {"99": {"name": "obj_000099", "add_auc": 75.0, "adi_auc": 90.0, "adds_auc": 75.0,
                                   "add_vocap": 100.0, "adi_vocap": 100.0, "adds_vocap": 100.0,
                                   "samples": 1, "reinits": 0}},
                "reinits": 0,
                "ms_per_frame": 3.0,
                "first_frame_ms": 0.0,
            },
        },
    }


UNCERTAINTY_KEYS = {"uncertainty", "comparisons", "ci", "tracks", "over_seeds", "seeds", "scenes",
                    "reinits_over_seeds"}


def _assert_same(actual, expected, where="summary"):
    if isinstance(expected, dict):
        assert isinstance(actual, dict), where
        # the uncertainty keys (tests/test_stats.py checks their values) come beside the AUCs
        kept = [k for k in actual if k not in UNCERTAINTY_KEYS]
        assert kept == list(expected), f"{where}: keys {kept} != {list(expected)}"
        for k in expected:
            _assert_same(actual[k], expected[k], f"{where}.{k}")
    elif isinstance(expected, float):
        assert isinstance(actual, float), f"{where}: {type(actual)}"
        assert actual == pytest.approx(expected, abs=1e-9), where
    else:
        assert type(actual) is type(expected) and actual == expected, f"{where}: {actual!r} != {expected!r}"


def _summary():
    rows = {"icp": _rows_icp(), "other": [_r(0, 99, 25.0, 10.0, True, "init")]}
    return summarise(rows, {"icp": 12.5, "other": 3.0}, "ycbv-synth",
                     RunConfig(reinit="every:30", init="gt", frames="keyframes"))


def test_summarise_shape_and_values():
    s = _summary()
    _assert_same(s, _expected())
    assert json.loads(json.dumps(s)) == s  # plain JSON types only


def test_summarise_two_samples_0_and_50mm_is_75():
    s = summarise({"t": [_r(0, 2, 0.0, 0.0), _r(1, 2, 50.0, 50.0)]}, {"t": 1.0}, "d", RunConfig())
    assert s["trackers"]["t"]["all"]["add_auc"] == pytest.approx(75.0)
    assert s["trackers"]["t"]["objects"]["2"]["adi_auc"] == pytest.approx(75.0)
    assert s["trackers"]["t"]["reinits"] == 0


def test_summarise_add_s_is_adi_for_the_symmetric_objects():
    rows = [_r(0, 13, 50.0, 10.0), _r(0, 2, 50.0, 10.0)]  # 024_bowl (symmetric), 003_cracker_box
    objs = summarise({"t": rows}, {"t": 1.0}, "d", RunConfig())["trackers"]["t"]["objects"]
    assert objs["13"]["adds_auc"] == pytest.approx(90.0) and objs["2"]["adds_auc"] == pytest.approx(50.0)


def test_summarise_no_gt_rows():
    s = summarise({"t": [_r(0, 1, math.nan, math.nan)]}, {"t": 1.0}, "d", RunConfig())
    t = s["trackers"]["t"]
    assert t["all"]["samples"] == 0 and math.isnan(t["all"]["add_auc"]) and t["objects"] == {}


def test_summarise_counts_reinits_without_gt():
    rows = [_r(0, 1, 0.0, 0.0, True, "init"), _r(1, 1, math.nan, math.nan, True, "every:1")]
    s = summarise({"t": rows}, {"t": 1.0}, "d", RunConfig())
    assert s["trackers"]["t"]["reinits"] == 1


# ---------------------------------------------------------------------------- table_markdown

def test_table_markdown():
    md = table_markdown(_summary())
    lines = md.splitlines()
    assert lines[0].startswith("Dataset `ycbv-synth`; frames: keyframes; reinit: every:30; init: gt.")
    assert "exact area (the VOCap row: the YCB-Video toolbox's AUC); 2620 model points" in lines[0]
    assert "| object | icp ADD | icp ADI | icp ADD(-S) | other ADD | other ADI | other ADD(-S) |" in lines
    assert "| 01 002_master_chef_can | 75.0 | 95.0 | 75.0 | - | - | - |" in lines
    assert "| 05 006_mustard_bottle | 0.0 | 26.7 | 0.0 | - | - | - |" in lines
    assert "| 99 obj_000099 | - | - | - | 75.0 | 90.0 | 75.0 |" in lines
    assert "| **All Frames** | **30.0** | **54.0** | **30.0** | **75.0** | **90.0** | **75.0** |" in lines
    assert "| All Frames, VOCap | 50.0 | 58.0 | 50.0 | 100.0 | 100.0 | 100.0 |" in lines
    assert "| reinits | 2 |  |  | 0 |  |  |" in lines
    assert "| ms/frame | 12.5 |  |  | 3.0 |  |  |" in lines
    end = lines.index("Samples (frame, object): icp: 5, other: 1.")
    # every row of the main table has the header's column count
    table = [ln for ln in lines[:end] if ln.startswith("|")]
    assert len({ln.count("|") for ln in table}) == 1
    # objects sorted by id, All Frames after the objects
    order = [ln.split("|")[1].strip() for ln in table[2:]]
    assert order[:4] == ["01 002_master_chef_can", "05 006_mustard_bottle", "99 obj_000099",
                         "**All Frames**"]


def test_agent_tracker_without_checkpoint_names_the_training_command(monkeypatch, tmp_path):
    import trackagent.agent.updater as upd
    from trackagent.errors import EvalError
    from trackagent.run.registry import make_updater

    monkeypatch.setattr(upd, "default_checkpoint", lambda fusion="hybrid": tmp_path / f"trackagent_{fusion}.pt")
    with pytest.raises(EvalError, match=r"tracker late: no checkpoint .*trackagent train --fusion late"):
        make_updater("late")
    with pytest.raises(EvalError, match="unknown tracker 'nope'"):
        make_updater("nope")


def test_ms_per_frame_leaves_each_sequences_first_frame_to_first_frame_ms():
    from dataclasses import replace

    from trackagent.score.summary import first_frame_ms, ms_per_frame

    rows = [replace(_r(i, oid, 1.0, 1.0, scene_id=s), total_ms=ms)
            for s, times in ((48, (7000.0, 10.0, 20.0)), (49, (5000.0, 30.0)))
            for i, ms in enumerate(times) for oid in (1, 5)]
    assert ms_per_frame(rows) == pytest.approx(20.0)  # (10 + 20 + 30) / 3: objects share a frame's time
    assert first_frame_ms(rows) == pytest.approx(6000.0)
    assert ms_per_frame(rows[:2]) == pytest.approx(7000.0)  # one frame: it is all there is


def test_changed_settings_name_the_setting_and_both_values():
    from trackagent.run.sequence import changed_settings

    prev = {"eval": {"run": {"max_frames": 3, "frames": "all"}, "trackers": ["icp"]}, "resolved": {"a": 1}}
    conf = {"eval": {"run": {"max_frames": 4, "frames": "all"}, "trackers": ["icp"]}, "resolved": {"a": 1}}
    assert changed_settings(prev, conf, ("eval", "resolved")) == ["eval.run.max_frames: 3 -> 4"]
    assert changed_settings(prev, prev, ("eval", "resolved")) == []
