"""scripts/setup.sh says what it installs, step by step (``--dry-run``: the same messages,
nothing run), with the dependencies read from pyproject.toml, and skips pip on its stamp."""

from __future__ import annotations

import hashlib
import shutil
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]

pytestmark = pytest.mark.skipif(shutil.which("bash") is None or shutil.which("sha256sum") is None,
                                reason="needs bash and sha256sum")


def _layout(root: Path, venv: bool, stamped: bool = False) -> Path:
    """A copy of the script and pyproject.toml in ``root``; a stand-in .venv (its python runs
    this interpreter), with the install stamp of this pyproject.toml when ``stamped``."""
    (root / "scripts").mkdir(parents=True)
    shutil.copy(REPO / "scripts" / "setup.sh", root / "scripts" / "setup.sh")
    shutil.copy(REPO / "pyproject.toml", root / "pyproject.toml")
    if venv:
        py = root / ".venv" / "bin" / "python"
        py.parent.mkdir(parents=True)
        py.write_text(f'#!/bin/sh\nexec "{sys.executable}" "$@"\n')
        py.chmod(0o755)
        if stamped:
            digest = hashlib.sha256((root / "pyproject.toml").read_bytes()).hexdigest()[:16]
            (root / ".venv" / f".installed-{digest}").touch()
    return root


def _setup(root: Path, *args: str) -> subprocess.CompletedProcess:
    return subprocess.run(["bash", str(root / "scripts" / "setup.sh"), *args], capture_output=True, text=True,
                          timeout=120, env={"PATH": "/usr/bin:/bin", "PYTHON": sys.executable})


@pytest.mark.slow  # starts processes or trains
def test_dry_run_names_every_step_and_the_pinned_dependencies(tmp_path):
    root = _layout(tmp_path / "fresh", venv=False)
    res = _setup(root, "--dry-run")
    assert res.returncode == 0, res.stdout + res.stderr
    lines = [ln for ln in res.stdout.splitlines() if ln.startswith("setup: ")]
    assert lines[0].startswith(("setup: Debian packages present", "setup: installing Debian packages"))
    assert lines[1].startswith("setup: creating the virtual environment .venv")
    install = next(ln for ln in lines if "installing trackagent" in ln)
    project = tomllib.loads((REPO / "pyproject.toml").read_text())["project"]
    torch = next(d for d in project["dependencies"] if d.startswith("torch=="))
    assert f"torch {torch.partition('==')[2]} CPU" in install
    for dep in project["dependencies"] + project["optional-dependencies"]["test"]:
        assert dep.split("=")[0].split(">")[0].split("<")[0] in install, dep
    assert "about 3 min" in install
    assert lines[-1].startswith("setup: done in ") and "dry run" in lines[-1]
    assert not (root / ".venv").exists()  # nothing was made


@pytest.mark.slow  # starts processes or trains
def test_the_stamp_skips_pip_and_says_so(tmp_path):
    root = _layout(tmp_path / "done", venv=True, stamped=True)
    res = _setup(root, "--dry-run")
    assert res.returncode == 0, res.stdout + res.stderr
    assert "setup: virtual environment .venv present (Python" in res.stdout
    assert "already installed for this pyproject.toml" in res.stdout and "pip skipped" in res.stdout
    assert "pip install" not in res.stdout


@pytest.mark.slow  # starts processes or trains
def test_unknown_option_is_a_usage_error(tmp_path):
    res = _setup(_layout(tmp_path / "x", venv=False), "--fast")
    assert res.returncode == 2 and "unknown option --fast" in res.stderr
