"""`trackagent eval --executor / --workers / --resume / --worker-data` and their bad input:
one error line with the fix, exit 1, nothing started."""

from __future__ import annotations

import json
import sys

import pytest
from conftest import invoke, one_error_line



@pytest.mark.parametrize("args,needles", [
    (["--executor", "proceses:2"], ["unknown executor 'proceses:2'", "processes:N"]),
    (["--executor", "processes:x"], ["e.g. processes:2"]),
    (["--executor", "ray", "--workers", "2"], ["give one of --workers / --executor"]),
    (["--executor", "ray:127.0.0.1:1"], ["cannot reach a Ray cluster at 127.0.0.1:1", "ray start --head"]),
])
def test_bad_executor_is_one_line_and_starts_nothing(args, needles, tmp_path):
    if "ray:127.0.0.1:1" in args:
        pytest.importorskip("ray")
    out = tmp_path / "out"
    res = invoke("eval", "--dataset", tmp_path / "nodata", "--trackers", "icp", "--out", out, *args)
    one_error_line(res, *needles)
    assert not out.exists()


def test_ray_not_installed(tmp_path, monkeypatch):
    monkeypatch.setitem(sys.modules, "ray", None)
    res = invoke("eval", "--dataset", tmp_path, "--trackers", "icp", "--executor", "ray", "--out", tmp_path / "o")
    one_error_line(res, "needs Ray, which is not installed", 'pip install -e ".[cluster]"')


@pytest.fixture(scope="module")
def tiny(tmp_path_factory, egl_renderer_cls):
    from trackagent.data.synth import SynthConfig, generate_synth

    root = tmp_path_factory.mktemp("exec_ds")
    generate_synth(root, SynthConfig(split="test", scenes=(48,), frames=4, width=128, height=96), workers=1)
    return root


def test_eval_resume_and_render_mode(tiny, tmp_path):
    base = ["eval", "--dataset", tiny, "--scenes", "48", "--trackers", "icp", "--frames", "all"]
    res = invoke(*base, "--out", tmp_path / "a")
    assert res.exit_code == 0, res.output
    assert "1 jobs on serial" in res.output
    res = invoke(*base, "--out", tmp_path / "a", "--resume")
    assert res.exit_code == 0 and "(1 done before)" in res.output, res.output
    assert "nothing was re-run" in " ".join(res.output.split())
    res = invoke(*base, "--max-frames", "2", "--out", tmp_path / "a", "--resume")  # other settings: refused, and
    assert res.exit_code == 1 and "re-run" not in res.output, res.output  # nothing said to be kept first
    res = invoke(*base, "--out", tmp_path / "b", "--worker-data", "render")
    assert res.exit_code == 0, res.output

    def summary(d):
        s = json.loads((tmp_path / d / "summary.json").read_text())
        s["trackers"]["icp"].pop("ms_per_frame")
        s["trackers"]["icp"].pop("first_frame_ms")
        return s

    assert summary("a") == summary("b")


@pytest.mark.parametrize("args,needles", [
    (["--ddp", "3", "--batch-size", "4"], ["3 processes do not divide --batch-size 4", "--batch-size 3"]),
])
def test_train_ddp_bad_world_size(args, needles, tmp_path):
    res = invoke("train", "--out", tmp_path / "run", *args)
    one_error_line(res, *needles)
    assert not (tmp_path / "run").exists()


def test_train_under_torchrun_with_bad_world_size(tmp_path, monkeypatch):
    for k, v in {"WORLD_SIZE": "3", "RANK": "0", "LOCAL_RANK": "0"}.items():
        monkeypatch.setenv(k, v)
    one_error_line(invoke("train", "--out", tmp_path / "run", "--batch-size", "4"), "do not divide")
    monkeypatch.setenv("RANK", "1")  # the other ranks exit 1 without a word
    res = invoke("train", "--out", tmp_path / "run", "--batch-size", "4")
    assert res.exit_code == 1 and res.output.strip() == ""
