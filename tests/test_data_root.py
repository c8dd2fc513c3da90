"""Where named datasets go: ``$TRACKAGENT_DATA``, else ``$XDG_CACHE_HOME/trackagent``, else
``~/.cache/trackagent`` — never the working directory; and the CLI says so."""

from __future__ import annotations

import re
from pathlib import Path

import pytest
from typer.testing import CliRunner

from trackagent.cli.main import app
from trackagent.data.catalog import resolve_dataset
from trackagent.data.paths import cache_root, data_root


@pytest.fixture
def no_env(monkeypatch, tmp_path):
    """No TRACKAGENT_DATA / XDG_CACHE_HOME, HOME in tmp_path/home."""
    monkeypatch.delenv("TRACKAGENT_DATA", raising=False)
    monkeypatch.delenv("XDG_CACHE_HOME", raising=False)
    monkeypatch.setenv("HOME", str(tmp_path / "home"))
    return tmp_path


def test_trackagent_data_wins(no_env, monkeypatch):
    monkeypatch.setenv("XDG_CACHE_HOME", str(no_env / "xdg"))
    monkeypatch.setenv("TRACKAGENT_DATA", str(no_env / "mine"))
    assert data_root() == no_env / "mine"
    assert resolve_dataset("ycbv-replica") == no_env / "mine" / "ycbv-replica"


def test_derived_arrays_cache_beside_the_data_unless_moved(no_env, monkeypatch):
    monkeypatch.delenv("TRACKAGENT_CACHE", raising=False)
    assert cache_root() == no_env / "home" / ".cache" / "trackagent" / "cache"
    monkeypatch.setenv("TRACKAGENT_CACHE", str(no_env / "derived"))
    assert cache_root() == no_env / "derived"


def test_tilde_in_trackagent_data_is_the_home(no_env, monkeypatch):
    monkeypatch.setenv("TRACKAGENT_DATA", "~/datasets")
    assert data_root() == no_env / "home" / "datasets"


def test_xdg_cache_home_without_trackagent_data(no_env, monkeypatch):
    monkeypatch.setenv("XDG_CACHE_HOME", str(no_env / "xdg"))
    assert data_root() == no_env / "xdg" / "trackagent"


@pytest.mark.parametrize("xdg", ["", "relative/cache"])
def test_home_cache_otherwise(no_env, monkeypatch, xdg):
    """Empty or relative XDG_CACHE_HOME is ignored (the XDG spec), and so is an empty TRACKAGENT_DATA."""
    monkeypatch.setenv("XDG_CACHE_HOME", xdg)
    monkeypatch.setenv("TRACKAGENT_DATA", "")
    assert data_root() == no_env / "home" / ".cache" / "trackagent"


def test_default_does_not_follow_the_working_directory(no_env, monkeypatch):
    (no_env / "a").mkdir()
    (no_env / "b").mkdir()
    monkeypatch.chdir(no_env / "a")
    here = resolve_dataset("ycbv-synth")
    monkeypatch.chdir(no_env / "b")
    assert resolve_dataset("ycbv-synth") == here == no_env / "home" / ".cache" / "trackagent" / "ycbv-synth"
    assert here.is_absolute()


def _flat(text: str) -> str:
    return re.sub(r"[\s│╭╮╰╯─]+", " ", text)


@pytest.mark.parametrize("cmd", [["load", "--help"], ["load", "ycbv-synth", "--help"], ["load", "replica", "--help"],
                                 ["load", "ycbv", "--help"], ["track", "--help"], ["eval", "--help"]])
def test_help_names_the_variable(cmd):
    res = CliRunner().invoke(app, cmd, env={"COLUMNS": "200"})
    assert res.exit_code == 0, res.output
    assert "$TRACKAGENT_DATA" in _flat(res.output) and "~/.cache/trackagent" in _flat(res.output)


def test_load_prints_the_data_folder(monkeypatch, tmp_path):
    """Without --out, `load` says where the dataset goes (here before it fails on a missing archive)."""
    monkeypatch.setenv("TRACKAGENT_DATA", str(tmp_path / "store"))
    res = CliRunner().invoke(app, ["load", "ycbv", "--archive", str(tmp_path / "missing.zip")], env={"COLUMNS": "300"})
    assert res.exit_code == 1, res.output
    squeeze = lambda s: _flat(s).replace(" ", "")  # noqa: E731 (a long path may wrap anywhere)
    assert squeeze(f"dataset folder: {tmp_path / 'store' / 'ycbv'}") in squeeze(res.output)
    assert not Path("data").exists()  # nothing in the working directory
