"""Dataset generation from the CLI: Ctrl-C, resume, scenes on first use, interrupted datasets."""

import os
import signal
import subprocess
import sys
from pathlib import Path

import pytest
from trackagent.cli.main import app
from typer.testing import CliRunner

from trackagent.data.bop import BopDataset
from trackagent.data.synth import SynthConfig, generate_synth, read_manifest
from conftest import invoke

runner = CliRunner()


def hidden(folder: Path) -> list[str]:
    return sorted(p.name for p in folder.iterdir() if p.name.startswith("."))


def cli(*args) -> list[str]:
    return [sys.executable, "-m", "trackagent.cli.main", *map(str, args)]


@pytest.mark.slow  # starts processes or trains
def test_ctrl_c_in_load_then_the_same_command_resumes(egl_renderer_cls, tmp_path):
    """A real SIGINT while scene 49 renders: the interrupt hook (cli/common.py) holds the
    generation after rendered frame 6 of 8 (scene 48 complete) and says so on stderr; the
    signal is sent on that line."""
    cmd = cli("load", "ycbv-synth", "--out", tmp_path, "--scenes", "48,49", "--scene-frames", "4")
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    proc = subprocess.Popen(cmd, env={**env, "TRACKAGENT_INTERRUPT_AT": "render:6:wait"},
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    split = tmp_path / "test"
    seen = []
    for line in proc.stdout:  # blocks until the hook's line (or the end of a failed run)
        seen.append(line.decode())
        if b"waiting for a signal after render 6" in line:
            break
    assert proc.poll() is None, "".join(seen)
    assert list(read_manifest(split)["scenes"]) == ["000048"]
    proc.send_signal(signal.SIGINT)  # while scene 49 renders
    out = proc.communicate(timeout=30)[0].decode()
    assert proc.returncode == 130, out
    assert "interrupted: 1 of 2 scene(s) complete" in out and "Traceback" not in out
    assert hidden(split) == []
    res = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stderr
    assert "scene(s) 48 already complete" in res.stderr and "--overwrite" not in res.stderr
    assert BopDataset(tmp_path).scene_ids() == [48, 49] and hidden(split) == []
    assert len(BopDataset(tmp_path).scene(49).im_ids) == 4


def test_load_refuses_a_split_made_with_other_settings(egl_renderer_cls, tmp_path):
    generate_synth(tmp_path, SynthConfig(scenes=(48,), frames=3, width=160, height=120))
    res = invoke("load", "ycbv-synth", "--out", tmp_path, "--scenes", "48", "--scene-frames", "3")
    assert res.exit_code == 2 and "other settings" in res.output and "--overwrite" in res.output


def test_first_use_of_a_scene_generates_just_that_scene(egl_renderer_cls, tmp_path, monkeypatch):
    monkeypatch.setenv("TRACKAGENT_DATA", str(tmp_path))
    root = tmp_path / "ycbv-synth"
    assert invoke("load", "ycbv-synth", "--out", root, "--scenes", "48", "--scene-frames", "3").exit_code == 0
    res = invoke("track", "49", "--tracker", "icp", "--frames", "all", "--out", tmp_path / "run")
    assert res.exit_code == 0, res.output
    assert "first use of scene(s) 49" in res.output
    ds = BopDataset(root)
    assert ds.scene_ids() == [48, 49] and len(ds.scene(49).im_ids) == 3  # the dataset's own settings
    # a scene it cannot make: the message lists what is there and what it generates (not just [48, 49])
    res = invoke("track", "60", "--tracker", "icp", "--out", tmp_path / "run60")
    assert res.exit_code == 1, res.output
    assert "scene(s) 60 not in ycbv-synth: it holds 48, 49, and generates scenes 48..59" in \
        " ".join(res.output.split())
    assert BopDataset(root).scene_ids() == [48, 49] and not (tmp_path / "run60").exists()


def test_a_scene_left_by_an_interrupted_generation_is_named_with_the_fix(egl_renderer_cls, tmp_path):
    class Stop(Exception):
        pass

    def stop_in_scene_49(done, total):
        if done >= 4:
            raise Stop

    with pytest.raises(Stop):
        generate_synth(tmp_path, SynthConfig(scenes=(48, 49), frames=3, width=160, height=120),
                       progress=stop_in_scene_49, workers=1)
    res = invoke("track", "49", "--dataset", tmp_path, "--tracker", "icp")
    assert res.exit_code == 1
    assert "interrupted" in res.output and f"trackagent load ycbv-synth --out {tmp_path} --scenes 49 --scene-frames 3" in res.output


@pytest.mark.slow  # starts processes or trains
def test_ctrl_c_in_first_use_generation_then_the_next_track_generates_and_tracks(egl_renderer_cls, tmp_path,
                                                                                 monkeypatch):
    env = {**os.environ, "OMP_NUM_THREADS": "1", "TRACKAGENT_DATA": str(tmp_path)}
    root = tmp_path / "ycbv-synth"
    generate_synth(root, SynthConfig(scenes=(48,), frames=3, width=160, height=120))
    args = ("track", "49", "--tracker", "icp", "--frames", "all", "--max-frames", "3", "--out", tmp_path / "run")
    # Ctrl-C after the first rendered frame of scene 49 (the interrupt hook, cli/common.py; the
    # same KeyboardInterrupt a Ctrl-C raises, so in-process here; the next command is a real one)
    monkeypatch.setenv("TRACKAGENT_DATA", str(tmp_path))
    monkeypatch.setenv("TRACKAGENT_INTERRUPT_AT", "render:1")
    cut = runner.invoke(app, [str(a) for a in args])
    monkeypatch.delenv("TRACKAGENT_INTERRUPT_AT")
    assert cut.exit_code == 130, cut.output
    assert "interrupted: 0 of 1 scene(s) complete; the next command generates the rest" in cut.output
    assert "Traceback" not in cut.output
    assert hidden(root / "test") == [] and not (root / "test" / "000049").exists()
    res = subprocess.run(cli(*args), env=env, capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stderr
    assert "first use of scene(s) 49" in res.stderr and "All Frames" in res.stdout
    assert BopDataset(root).scene_ids() == [48, 49] and not read_manifest(root / "test")["pending"]


def test_load_replica_again_keeps_the_scene_and_refuses_other_settings(shared_ycbv, egl_renderer_cls, tmp_path):
    poses = shared_ycbv / "test_gt" / "000048"
    assert invoke("load", "replica", "--poses", poses, "--out", tmp_path, "--max-frames", "2").exit_code == 0
    again = invoke("load", "replica", "--poses", poses, "--out", tmp_path, "--max-frames", "2")
    assert again.exit_code == 0 and "scene(s) 48 already complete: kept" in again.output
    other = invoke("load", "replica", "--poses", poses, "--out", tmp_path, "--max-frames", "3")
    assert other.exit_code == 2 and "--overwrite" in other.output
    forced = invoke("load", "replica", "--poses", poses, "--out", tmp_path, "--max-frames", "3", "--overwrite")
    assert forced.exit_code == 0 and len(BopDataset(tmp_path).scene(48).im_ids) == 3
