"""The four tracebacks of issue 18, each now one clean line and the right exit code: a
zero-byte checkpoint, a truncated PNG inside a ``--source`` folder, ``bench --objects 0``,
``load ycbv-synth --scenes 60``."""

from __future__ import annotations

import json
import re
import shutil

import numpy as np
import pytest

from trackagent.agent.checkpoint import CheckpointError, load_checkpoint
from trackagent.score.records import read_records
from conftest import invoke



def clean(res, code: int, *needles: str) -> None:
    """Exit ``code``, no traceback, the message (one ``error:`` line for exit 1) holds ``needles``."""
    assert res.exit_code == code, res.output
    assert "Traceback" not in res.output
    assert res.exception is None or isinstance(res.exception, SystemExit), repr(res.exception)
    if code == 1:
        assert len([ln for ln in res.output.splitlines() if ln.startswith("error:")]) == 1, res.output
    text = re.sub(r"[\s│╭╮╰╯─]+", " ", res.output)  # typer boxes usage errors
    for n in needles:
        assert n in text, res.output


def _source_args(root, folder):
    return ["--tracker", "icp", "--source", folder, "--intrinsics", folder / "intrinsics.json",
            "--model", root / "box.ply", "--init-pose", root / "init.json"]


def test_zero_byte_checkpoint(box_sources, tmp_path):
    z = tmp_path / "z.pt"
    z.write_bytes(b"")
    with pytest.raises(CheckpointError, match="empty"):
        load_checkpoint(z)
    (tmp_path / "junk.pt").write_bytes(b"\0")  # a torch error whose message is empty or odd: still one line
    with pytest.raises(CheckpointError, match="corrupt"):
        load_checkpoint(tmp_path / "junk.pt")
    root = box_sources[0]
    args = _source_args(root, root / "folder")
    args[1] = "trackagent"
    res = invoke("track", *args, "--checkpoint", z, "--out", tmp_path / "run")
    clean(res, 1, f"checkpoint {z} is empty")
    assert not (tmp_path / "run").exists()


def test_truncated_png_in_a_source_folder(box_sources, tmp_path):
    root = box_sources[0]
    folder = tmp_path / "folder"
    shutil.copytree(root / "folder", folder)
    bad = folder / "depth" / "000005.png"
    data = bad.read_bytes()
    bad.write_bytes(data[: len(data) * 2 // 3])  # header intact: passes the size check, fails to decode
    out = tmp_path / "run"
    res = invoke("track", *_source_args(root, folder), "--out", out)
    clean(res, 1, str(bad), "truncated or corrupt")
    conf = json.loads((out / "config.json").read_text())
    assert conf["status"] == "failed" and "000005.png" in conf["error"]
    assert sorted({r.index for r in read_records(out / "records.csv")}) == [0, 1, 2, 3, 4]
    assert (out / "results.csv").is_file()  # the frames before the damage are kept


@pytest.mark.parametrize("objects", ["0", "0,2", "30"])
def test_bench_bad_object_counts(objects, tmp_path):
    res = invoke("bench", "--n-objects", objects, "--json", tmp_path / "b.json")
    clean(res, 2, "--n-objects", "1..21")
    assert not (tmp_path / "b.json").exists()


def test_load_test_scene_outside_the_split(tmp_path):
    res = invoke("load", "ycbv-synth", "--scenes", "60", "--out", tmp_path / "d")
    clean(res, 2, "--scenes", "48..59", "--split train")
    assert not (tmp_path / "d").exists()


# The newcomer trial of 2026-12-24 (issue 33): each input refused before any work, or applied.

@pytest.mark.parametrize("args, needle", [
    (["track", "48", "--points", "99999999999"], "--points"),
    (["demo", "own-object", "--width", "20000"], "--width"),
    (["train", "--widths", "0,0"], "at least one unit"),
    (["inspect", ".", "--margin", "-5"], "--margin"),
    (["eval", "--frames", "all", "--keyframes", "k.txt"], "--frames keyframes"),
])
def test_values_that_cannot_mean_what_they_say_are_usage_errors(args, needle, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    clean(invoke(*args), 2, needle)


@pytest.mark.parametrize("option, value", [("--objects", "7"), ("--keyframes", "k.txt")])
def test_dataset_only_options_are_refused_with_a_source(box_sources, tmp_path, option, value):
    root = box_sources[0]
    res = invoke("track", *_source_args(root, root / "folder"), option, value, "--out", tmp_path / "run")
    clean(res, 2, option, "--source")
    assert not (tmp_path / "run").exists()


def test_seed_init_noise_and_detector_reach_a_source_run(box_sources, tmp_path):
    root = box_sources[0]
    args = _source_args(root, root / "folder")
    res = invoke("track", *args, "--max-frames", "2", "--seed", "5", "--init-noise", "3,4", "--out", tmp_path / "a")
    assert res.exit_code == 0, res.output
    conf = json.loads((tmp_path / "a" / "config.json").read_text())
    assert (conf["seed"], conf["init_noise_deg"], conf["init_noise_mm"]) == (5, 3.0, 4.0)
    res = invoke("track", *args, "--max-frames", "2", "--out", tmp_path / "b")
    assert res.exit_code == 0, res.output
    from trackagent.data.bop import read_results_csv

    noisy, plain = (read_results_csv(tmp_path / d / "results.csv") for d in "ab")
    assert max(np.abs(n.cam_from_model - p.cam_from_model).max() for n, p in zip(noisy, plain)) > 1e-3  # noise applied
    not_a_detector = root / "box.ply"
    res = invoke("track", *args, "--reinit", "learned", "--detector", not_a_detector, "--out", tmp_path / "c")
    clean(res, 1, f"{not_a_detector} is not a loss detector file")  # the given file is read, not the shipped one


def test_bench_and_compare_do_not_replace_a_file_without_overwrite(tmp_path):
    mine = tmp_path / "mine.json"
    mine.write_text("my notes")
    clean(invoke("bench", "--n-objects", "1", "--n-frames", "1", "--warmup", "0", "--json", mine), 1, "--overwrite")
    clean(invoke("compare", tmp_path, "--json", mine), 1, "--overwrite")
    assert mine.read_text() == "my notes"


def test_inspect_says_a_run_without_ground_truth_has_no_add(box_sources, tmp_path):
    root = box_sources[0]
    res = invoke("track", *_source_args(root, root / "folder"), "--max-frames", "2", "--out", tmp_path / "run")
    assert res.exit_code == 0, res.output
    res = invoke("inspect", tmp_path / "run")
    assert res.exit_code == 0 and "no ground truth" in " ".join(res.output.split())
