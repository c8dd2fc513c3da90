"""A wheel that works anywhere (issue 18): ``pip wheel .`` packs the shipped checkpoints as
package data, and installed into a fresh virtual environment outside the repository it runs
``trackagent --version`` and ``trackagent track`` with the agent, from a directory outside
the repository. The fresh environment reuses this one's dependencies through a .pth file
(nothing is downloaded). It takes 1-3 min on 2 busy cores, so it runs only with
``TRACKAGENT_WHEEL_TEST=1`` (README, "Tests")."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
CHECKPOINTS = sorted(p.name for p in (REPO / "data" / "checkpoints").glob("*.pt"))


def _source_copy(dst: Path) -> Path:
    """The source tree without environments, build outputs, datasets or runs (a stale
    ``build/`` would leak into the wheel)."""
    def ignore(d, names):
        skip = {".venv", ".git", "build", "runs", "__pycache__", ".pytest_cache"}
        if Path(d) == REPO / "data":
            skip |= {n for n in names if n not in ("checkpoints", "README.md")}
        return [n for n in names if n in skip or n.endswith(".egg-info")]

    return Path(shutil.copytree(REPO, dst, ignore=ignore))


def _site_dirs() -> list[str]:
    """This environment's package directories (where the dependencies are)."""
    return [p for p in sys.path if p.endswith(("site-packages", "dist-packages")) and Path(p).is_dir()]


def test_checkpoints_found_in_the_source_tree():
    from trackagent.agent.updater import default_checkpoint

    path = default_checkpoint()
    assert path.is_file() and path.parent == REPO / "data" / "checkpoints"


@pytest.mark.slow  # starts processes or trains
@pytest.mark.skipif(os.environ.get("TRACKAGENT_WHEEL_TEST") != "1",
                    reason="builds and installs a wheel (1-3 min): set TRACKAGENT_WHEEL_TEST=1")
def test_wheel_installs_and_tracks_outside_the_repo(tmp_path, egl_renderer_cls):
    src = _source_copy(tmp_path / "src")
    res = subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "--no-index",
                          "-q", "-w", str(tmp_path / "dist"), str(src)], capture_output=True, text=True)
    assert res.returncode == 0, res.stderr
    (wheel,) = (tmp_path / "dist").glob("trackagent-*.whl")
    names = zipfile.ZipFile(wheel).namelist()
    for ck in CHECKPOINTS:
        assert f"trackagent/checkpoints/{ck}" in names
    assert not any(n.startswith(("data/", "tests/")) for n in names)

    venv = tmp_path / "venv"
    subprocess.run([sys.executable, "-m", "venv", "--without-pip", str(venv)], check=True)
    py = venv / "bin" / "python"
    purelib = subprocess.run([str(py), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
                             capture_output=True, text=True, check=True).stdout.strip()
    Path(purelib, "deps.pth").write_text("\n".join(_site_dirs()) + "\n")
    res = subprocess.run([str(py), "-m", "pip", "install", "-q", "--no-deps", "--no-index", "--ignore-installed",
                          "--no-compile", "--disable-pip-version-check", str(wheel)], capture_output=True, text=True)
    assert res.returncode == 0, res.stderr

    home = tmp_path / "elsewhere"  # a working directory outside the repository
    home.mkdir()
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "TRACKAGENT_DATA")}
    env.update(OMP_NUM_THREADS="1", COLUMNS="200")
    exe = str(venv / "bin" / "trackagent")

    def cli(*args):
        r = subprocess.run([exe, *map(str, args)], capture_output=True, text=True, cwd=home, env=env)
        assert r.returncode == 0, r.stdout + r.stderr
        return r

    assert cli("--version").stdout.startswith("trackagent 0.1.0")
    where = subprocess.run([str(py), "-c", "import trackagent.agent.updater as u; print(u.__file__); "
                            "print(u.default_checkpoint())"], capture_output=True, text=True, cwd=home, env=env)
    module, ckpt = where.stdout.split()
    assert module.startswith(purelib) and ckpt == str(Path(purelib, "trackagent", "checkpoints",
                                                           "trackagent_hybrid.pt")), where.stdout + where.stderr
    cli("load", "ycbv-synth", "--out", "tiny", "--scenes", "48", "--frames", "3")
    cli("track", "48", "--dataset", "tiny", "--out", "run")
    conf = json.loads((home / "run" / "config.json").read_text())
    assert conf["status"] == "complete"
    assert str(Path(purelib, "trackagent", "checkpoints")) in json.dumps(conf)  # the packaged agent ran
