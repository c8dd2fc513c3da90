"""Generation that survives interruption: scene-by-scene manifest, resume, no staging folders left."""

import json
import os
import signal
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from trackagent.data.bop import BopDataset, remove_stale_staging
from trackagent.data.synth import (
    MANIFEST_NAME,
    SynthConfig,
    generate_synth,
    read_manifest,
    synth_scene_status,
)

TINY = SynthConfig(scenes=(48,), frames=3, width=160, height=120)


class Stop(Exception):
    pass


def hidden(folder: Path) -> list[str]:
    return sorted(p.name for p in folder.iterdir() if p.name.startswith("."))


def stop_after(n_frames: int):
    """A progress callback that interrupts the generation after ``n_frames`` frames."""
    def progress(done, total):
        if done >= n_frames:
            raise Stop
    return progress


def test_rerun_keeps_complete_scenes_and_adds_missing(egl_renderer_cls, tmp_path):
    assert generate_synth(tmp_path, TINY) == [48]
    depth48 = tmp_path / "test" / "000048" / "depth" / "000001.png"
    stamp = depth48.stat().st_mtime_ns
    calls = []
    assert generate_synth(tmp_path, replace(TINY, scenes=(48, 49)), progress=lambda d, t: calls.append((d, t))) == [48, 49]
    assert depth48.stat().st_mtime_ns == stamp  # not rendered again
    assert calls[0] == (0, 3) and calls[-1] == (3, 3)  # only scene 49's frames
    manifest = read_manifest(tmp_path / "test")
    assert sorted(manifest["scenes"]) == ["000048", "000049"] and not manifest["pending"]
    assert manifest["scenes"]["000049"]["objects"] == BopDataset(tmp_path).scene(49).obj_ids()
    info = json.loads((tmp_path / "models" / "models_info.json").read_text())
    used = set(BopDataset(tmp_path).scene(48).obj_ids()) | set(BopDataset(tmp_path).scene(49).obj_ids())
    assert {int(k) for k in info} == used  # models of both calls
    assert synth_scene_status(tmp_path, replace(TINY, scenes=(48, 49))) == {48: "done", 49: "done"}
    assert synth_scene_status(tmp_path, replace(TINY, seed=1)) == {48: "different", 49: "different"}
    assert synth_scene_status(tmp_path, replace(TINY, scenes=(50,)))[50] == "missing"


def test_interrupted_generation_resumes_to_the_same_result(egl_renderer_cls, tmp_path):
    cfg = replace(TINY, scenes=(48, 49))
    with pytest.raises(Stop):
        generate_synth(tmp_path / "cut", cfg, progress=stop_after(4), workers=1)  # inside scene 49
    split = tmp_path / "cut" / "test"
    assert hidden(split) == []  # the half-written scene left nothing behind
    manifest = read_manifest(split)
    assert sorted(manifest["scenes"]) == ["000048"] and sorted(manifest["pending"]) == ["000049"]
    assert synth_scene_status(tmp_path / "cut", cfg) == {48: "done", 49: "missing"}
    assert generate_synth(tmp_path / "cut", cfg) == [48, 49]
    assert "pending" not in json.loads((split / MANIFEST_NAME).read_text())
    generate_synth(tmp_path / "whole", cfg)
    for sid in (48, 49):
        for im in (1, 3):
            np.testing.assert_array_equal(BopDataset(tmp_path / "cut").scene(sid).frame(im).depth,
                                          BopDataset(tmp_path / "whole").scene(sid).frame(im).depth)


def test_staging_folders_of_dead_writers_are_removed(tmp_path):
    dead = tmp_path / ".000048.tmp-999999999-0123abcd"
    legacy = tmp_path / ".000049.old-89abcdef"
    live = tmp_path / f".000050.tmp-{os.getpid()}-00000000"
    scene = tmp_path / "000051"
    for d in (dead, legacy, live, scene):
        d.mkdir()
    assert sorted(remove_stale_staging(tmp_path)) == sorted([dead, legacy])
    assert live.is_dir() and scene.is_dir()


@pytest.mark.slow  # starts processes or trains
def test_sigint_stops_process_workers_and_the_rerun_completes(egl_renderer_cls, tmp_path):
    """Ctrl-C with scenes rendering in worker processes: the parent stops them at once; no
    staging folder is left; calling again finishes the rest."""
    # the parent prints a line as soon as a first scene is in the manifest and then waits in its
    # progress callback (so it is surely running, with scenes left, when the test's real SIGINT
    # arrives: no race between the line and the signal); a rerun renders the rest
    script = ("import sys, time\nfrom pathlib import Path\n"
              "from trackagent.data.synth import SynthConfig, generate_synth, read_manifest\n"
              "cfg = SynthConfig(scenes=(48, 49, 50, 51), frames=20, width=160, height=120)\n"
              "said = []\n"
              "def progress(done, total):\n"
              "    if not said and read_manifest(Path(sys.argv[1]) / 'test')['scenes']:\n"
              "        said.append(print('first scene recorded', flush=True))\n"
              "        if len(sys.argv) > 2: time.sleep(60)  # the test's SIGINT ends this wait\n"
              "generate_synth(sys.argv[1], cfg, workers=2, progress=progress)\n")
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    proc = subprocess.Popen([sys.executable, "-c", script, str(tmp_path), "wait"], env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    split = tmp_path / "test"
    seen = []
    for line in proc.stdout:  # blocks until the script's line (or the end of a failed run)
        seen.append(line.decode())
        if b"first scene recorded" in line:
            break
    assert proc.poll() is None, "".join(seen)
    proc.send_signal(signal.SIGINT)
    out = proc.communicate(timeout=20)[0].decode()
    assert proc.returncode != 0 and "KeyboardInterrupt" in out
    assert hidden(split) == []
    status = synth_scene_status(tmp_path, SynthConfig(scenes=(48, 49, 50, 51), frames=20, width=160, height=120))
    assert "done" in status.values() and "missing" in status.values()
    res = subprocess.run([sys.executable, "-c", script, str(tmp_path)], env=env, capture_output=True, timeout=300)
    assert res.returncode == 0, res.stderr.decode()
    assert BopDataset(tmp_path).scene_ids() == [48, 49, 50, 51] and hidden(split) == []
    assert not read_manifest(split)["pending"]
