"""Run directories: ``--overwrite`` removes only what a run wrote; the check is repeated under the lock."""

import json

import pytest
from trackagent.run.rundir import (
    MANIFEST,
    OutputError,
    RunLock,
    check_run_dir,
    clear_run_dir,
    note_files,
    prepare_run_dir,
    write_config,
)


def _eval_run(out):
    out.mkdir()
    write_config(out, {"kind": "eval", "trackers": ["icp", "gn"]}, "complete")
    for name in ("summary.json", "table.md", "records_icp.csv", "results_icp.csv", "records_gn.csv"):
        (out / name).write_text("x")
    (out / "jobs").mkdir()
    (out / "jobs" / "a.json").write_text("{}")
    (out / "plots" / "icp").mkdir(parents=True)
    (out / "plots" / "icp" / "obj_1.png").write_text("png")
    note_files(out, [out / "plots" / "icp" / "obj_1.png"])


def test_overwrite_removes_the_runs_files_and_keeps_the_users(tmp_path):
    out = tmp_path / "eval"
    _eval_run(out)
    (out / "records_mine.csv").write_text("mine")
    (out / "plots" / "my_figure.png").write_text("mine")
    (out / "notes.txt").write_text("mine")
    with pytest.raises(OutputError, match="already holds a run"):
        check_run_dir(out)
    clear_run_dir(out)
    left = sorted(str(p.relative_to(out)) for p in out.rglob("*"))
    assert left == ["notes.txt", "plots", "plots/my_figure.png", "records_mine.csv"]


def test_a_folder_of_the_users_files_alone_is_not_a_run(tmp_path):
    (tmp_path / "records_mine.csv").write_text("mine")
    assert check_run_dir(tmp_path) is None


def test_the_manifest_names_files_once_and_inside_the_run(tmp_path):
    (tmp_path / "a.png").write_text("x")
    note_files(tmp_path, [tmp_path / "a.png", tmp_path / "a.png"])
    assert (tmp_path / MANIFEST).read_text() == "a.png\n"
    with pytest.raises(ValueError):
        note_files(tmp_path, [tmp_path.parent / "elsewhere.png"])


def test_a_run_that_ended_into_out_meanwhile_is_refused_under_the_lock(tmp_path):
    out = tmp_path / "run"
    assert check_run_dir(out) is None  # checked before the slow start-up: empty
    out.mkdir()
    write_config(out, {"kind": "track"}, "complete")  # meanwhile another run finished there
    (out / "records.csv").write_text("theirs")
    with RunLock(out), pytest.raises(OutputError, match="already holds a run"):
        prepare_run_dir(out)
    assert (out / "records.csv").read_text() == "theirs"
    assert json.loads((out / "config.json").read_text())["status"] == "complete"


def test_a_run_that_failed_before_its_first_frame_does_not_block_the_retry(tmp_path):
    out = tmp_path / "run"
    out.mkdir()
    write_config(out, {"kind": "track", "error": "the depth scale"}, "failed")
    (out / "records.csv").write_text("scene_id,im_id\n")  # the header, no frame
    assert check_run_dir(out) is None
    (out / "records.csv").write_text("scene_id,im_id\n0,0\n")  # one frame tracked: kept unless --overwrite
    with pytest.raises(OutputError, match="status failed"):
        check_run_dir(out)
