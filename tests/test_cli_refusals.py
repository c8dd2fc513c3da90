"""Options that cannot mean what they say are refused before any work (issue 33, §3)."""

import pytest
from trackagent.cli.main import app
from typer.testing import CliRunner

runner = CliRunner()


def _run(*args):
    return runner.invoke(app, [str(a) for a in args])


@pytest.mark.parametrize("noise", ["-5,-10", "nan,nan", "5,inf"])
def test_negative_or_nan_init_noise_is_refused(noise, tmp_path):
    for cmd in (["track", "48"], ["eval", "--scenes", "48"]):
        res = _run(*cmd, "--init-noise", noise, "--out", tmp_path / "o")
        assert res.exit_code == 2 and "finite and >= 0" in res.output, res.output
    assert not (tmp_path / "o").exists()


def test_a_checkpoint_for_a_tracker_that_reads_none_is_refused(tmp_path):
    res = _run("track", "48", "--tracker", "icp", "--checkpoint", tmp_path / "x.pt", "--out", tmp_path / "o")
    assert res.exit_code == 2 and "tracker icp takes no checkpoint" in " ".join(res.output.split())
    res = _run("eval", "--scenes", "48", "--trackers", "icp", "--checkpoint", f"icp={tmp_path / 'x.pt'}",
               "--out", tmp_path / "o")
    assert res.exit_code == 2 and "not an agent or gn tracker" in " ".join(res.output.split())


def test_negative_inspect_threshold_is_refused(tmp_path):
    res = _run("inspect", tmp_path, "--threshold-mm", "-5")
    assert res.exit_code == 2 and "--threshold-mm" in res.output


def test_existing_save_and_poses_out_are_kept_without_overwrite(synth_tiny, tmp_path):
    rrd, csv = tmp_path / "mine.rrd", tmp_path / "mine.csv"
    rrd.write_bytes(b"my recording")
    csv.write_text("my poses\n")
    base = ["track", "48", "--dataset", synth_tiny, "--tracker", "icp", "--frames", "all", "--max-frames", "2"]
    for opt, path in (("--save", rrd), ("--poses-out", csv)):
        res = _run(*base, opt, path, "--out", tmp_path / f"run{opt}")
        assert res.exit_code == 1 and "exists; pass --overwrite" in " ".join(res.output.split()), res.output
    assert rrd.read_bytes() == b"my recording" and csv.read_text() == "my poses\n"
    res = _run(*base, "--poses-out", csv, "--out", tmp_path / "run", "--overwrite")
    assert res.exit_code == 0, res.output
    assert csv.read_text().startswith("scene_id,im_id,obj_id")


def test_poses_out_onto_the_runs_own_results_is_refused_before_tracking(synth_tiny, tmp_path):
    out = tmp_path / "run"
    res = _run("track", "48", "--dataset", synth_tiny, "--tracker", "icp", "--frames", "all", "--max-frames", "2",
               "--out", out, "--poses-out", out / "results.csv")
    assert res.exit_code == 1 and "is the run's own results.csv" in " ".join(res.output.split()), res.output
    assert not (out / "records.csv").exists()


def test_an_impossible_web_port_is_one_line(tmp_path, monkeypatch):
    monkeypatch.setenv("TRACKAGENT_WEB_PORT", "70000")
    from trackagent.viewers.serve import ServeConfig, ViewerError

    with pytest.raises(ViewerError, match="TRACKAGENT_WEB_PORT=70000: a port number is 1-65535"):
        ServeConfig.from_env()


def test_open_on_a_source_run_is_refused(box_sources, tmp_path):
    root = box_sources[0]
    out = tmp_path / "run"
    res = _run("track", "--source", root / "folder", "--model", root / "box.ply", "--init-pose", root / "init.json",
               "--tracker", "icp", "--out", out, "--max-frames", "3")
    assert res.exit_code == 0, res.output
    res = _run("inspect", out, "--open", "0")
    assert res.exit_code == 2 and "tracked a source" in " ".join(res.output.split())
