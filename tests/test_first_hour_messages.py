"""Issue 18, a researcher's first hour: options that do not fit are refused or warned about in
one line, before any work — a choice option's other values, more threads than cores, an
option a source cannot use."""

from __future__ import annotations

import json
import re

import pytest

from conftest import invoke



def text(res) -> str:
    return " ".join(re.sub(r"[│╭╮╰╯─]", " ", res.output).split())


@pytest.mark.parametrize("args,needle", [
    (["track", "48", "--frames", "foo"], "'foo' is not one of keyframes, all"),
    (["eval", "--frames", "foo"], "'foo' is not one of keyframes, all"),
    (["load", "replica", "--poses", ".", "--frames", "foo"], "'foo' is not one of keyframes, all"),
    (["track", "48", "--model-units", "ft"], "'ft' is not one of mm, cm, in, m"),
])
def test_choice_options_are_usage_errors(args, needle, tmp_path):
    res = invoke(*args, "--out", tmp_path / "o")
    assert res.exit_code == 2, res.output
    assert needle in text(res) and "Traceback" not in res.output
    assert len([ln for ln in res.output.splitlines() if "Error" in ln]) == 1, res.output
    assert not (tmp_path / "o").exists()


@pytest.fixture
def two_cores(monkeypatch):
    """This process may use 2 cores, whatever the test machine has."""
    import trackagent.runtime

    monkeypatch.setattr(trackagent.runtime.os, "sched_getaffinity", lambda pid: {0, 1}, raising=False)


WARNING = re.compile(r"^warning: .*exceeds the 2 CPU cores this process may use", re.M)


@pytest.mark.parametrize("args,code,needle", [
    (["track", "--threads", "3", "--source", "nowhere"], 2, "--threads 3 exceeds the 2 CPU cores"),
    (["bench", "--threads", "3", "--n-objects", "0"], 2, "--threads 3 exceeds the 2 CPU cores"),
    (["train", "--threads", "2", "--ddp", "2", "--widths", "x"], 2,
     "--ddp 2 x --threads 2 = 4 threads exceeds the 2 CPU cores"),
    (["demo", "own-object", "--threads", "3", "--out", "FILE"], 1, "--threads 3 exceeds the 2 CPU cores"),
])
def test_more_threads_than_cores_is_one_warning_line(two_cores, tmp_path, args, code, needle):
    """Every command with --threads warns (one stderr line) and goes on to its own checks,
    which here stop it before any work."""
    (tmp_path / "FILE").write_text("")
    args = [str(tmp_path / "FILE") if a == "FILE" else a for a in args]
    res = invoke(*args)
    assert res.exit_code == code, res.output
    assert len(WARNING.findall(res.output)) == 1 and needle in res.output, res.output
    assert "Traceback" not in res.output


def test_threads_within_the_cores_say_nothing_and_eval_refuses(two_cores, tmp_path):
    res = invoke("track", "--threads", "2", "--source", "nowhere")
    assert res.exit_code == 2 and "warning" not in res.output, res.output
    res = invoke("eval", "--threads", "3", "--out", tmp_path / "e")  # eval refuses instead (exit 1)
    assert res.exit_code == 1 and "error: --threads 3 exceeds the 2 CPU cores" in text(res), res.output
    assert not (tmp_path / "e").exists()


def test_options_a_source_cannot_use_are_usage_errors(box_sources, tmp_path):
    """--depth-scale with a bag (its Image encoding gives the units: 16UC1 mm, 32FC1 m) is
    refused, not silently ignored; so are a bag's topic options with a folder."""
    root = box_sources[0]
    base = ["track", "--tracker", "icp", "--model", root / "box.ply", "--init-pose", root / "init.json",
            "--out", tmp_path / "run"]
    res = invoke(*base, "--source", root / "bag", "--depth-scale", "0.1")
    assert res.exit_code == 2, res.output
    assert "--depth-scale: a bag's Image encoding gives its depth units (16UC1 / mono16: millimetres, " \
           "32FC1: metres); --depth-scale is for a depth-image folder only" in text(res)
    folder = ["--source", root / "folder", "--intrinsics", root / "folder" / "intrinsics.json"]
    res = invoke(*base, *folder, "--depth-topic", "/camera/depth")
    assert res.exit_code == 2 and "--depth-topic is for a bag source, not a depth-image folder" in text(res)
    assert not (tmp_path / "run").exists()
    res = invoke(*base, *folder, "--depth-scale", "1")  # where it applies, it is taken
    assert res.exit_code == 0, res.output
    assert json.loads((tmp_path / "run" / "config.json").read_text())["status"] == "complete"


def test_intrinsics_missing_a_key_names_it(box_sources, tmp_path):
    root = box_sources[0]
    k = tmp_path / "k.json"
    k.write_text(json.dumps({"fx": 50.0, "fy": 50.0, "cx": 16.0}))
    res = invoke("track", "--tracker", "icp", "--source", root / "folder", "--intrinsics", k,
                 "--model", root / "box.ply", "--init-pose", root / "init.json", "--out", tmp_path / "run")
    assert res.exit_code == 1, res.output
    assert f"error: {k}: missing key cy; expected keys fx, fy, cx, cy (pixels), or K (3x3)" in text(res)
