"""Instant feedback: ``--version``, ``--help`` and usage errors answer before the library's
heavy dependencies are imported, and a usage error does no work (no dataset generated).
What is imported is checked, not how long it takes (timings: benchmarks/startup.py)."""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys

import pytest

HEAVY = ("numpy", "torch", "open3d", "moderngl", "rerun", "scipy", "trimesh", "PIL", "matplotlib", "rich")
"""Not needed to print a version, a help text or a usage error."""

PROBE = """
import json, sys
from trackagent.cli.main import run
sys.argv = ["trackagent"] + json.loads(sys.argv[1])
code = 0
try:
    run()
except SystemExit as exc:
    code = exc.code
sys.stdout.flush()
print("\\nPROBE " + json.dumps({"code": code, "modules": sorted({m.split(".")[0] for m in sys.modules})}))
"""


def cli_modules(*args: str) -> tuple[int, set[str], str]:
    """Run ``trackagent ARGS`` in a fresh interpreter: (exit code, top-level modules it imported, output)."""
    proc = subprocess.run([sys.executable, "-c", PROBE, json.dumps(list(args))], capture_output=True, text=True,
                          timeout=300, env={**os.environ, "OMP_NUM_THREADS": "1", "COLUMNS": "120"})
    head, _, probe = proc.stdout.rpartition("PROBE ")
    assert probe, proc.stdout + proc.stderr
    res = json.loads(probe)
    return res["code"], set(res["modules"]), head + proc.stderr


@pytest.mark.slow  # starts processes or trains
@pytest.mark.parametrize("args", [["--version"], ["--help"], ["track", "--help"], ["eval", "--help"],
                                  ["load", "--help"], ["load", "ycbv-synth", "--help"], ["train", "--help"]],
                         ids=" ".join)
def test_version_and_help_import_nothing_heavy(args):
    code, modules, out = cli_modules(*args)
    assert code == 0, out
    assert "trackagent" in out.lower()
    assert not modules & set(HEAVY), sorted(modules & set(HEAVY))


@pytest.mark.slow  # starts processes or trains
@pytest.mark.parametrize("args,option", [
    (["track", "48", "--frames", "foo"], "--frames"),
    (["track", "48", "--tracker", "nosuch"], "--tracker"),
    (["track", "48", "--reinit", "every:0"], "--reinit"),
    (["eval", "--trackers", "nosuch"], "--trackers"),
    (["eval", "--trackers", "icp", "--frames", "foo"], "--frames"),
], ids=lambda a: " ".join(a) if isinstance(a, list) else a)
def test_usage_error_before_any_work(args, option, tmp_path, monkeypatch):
    """Exit 2 naming the option, with no dataset generated for it and no numpy / torch loaded."""
    monkeypatch.setenv("TRACKAGENT_DATA", str(tmp_path / "data"))
    code, modules, out = cli_modules(*args)
    assert code == 2, out
    assert re.search(f"Invalid value for '?{option}'?:", out) and "Traceback" not in out, out
    assert not (tmp_path / "data").exists()  # the scene was not generated first
    assert not modules & set(HEAVY), sorted(modules & set(HEAVY))


@pytest.mark.slow  # starts processes or trains
def test_probe_sees_heavy_imports():
    """The probe can fail: a command that does load the library shows numpy among its modules."""
    code, modules, out = cli_modules("track", "foo")  # a bad sequence: EvalError, exit 1
    assert code == 1 and "bad sequence 'foo'" in out
    code, modules, _ = cli_modules("inspect", "nowhere")
    assert "numpy" in modules


@pytest.mark.slow  # starts processes or trains
def test_version_is_pyprojects_and_needs_no_metadata_scan():
    """``trackagent.__version__`` is pyproject.toml's version, and ``--version`` prints it
    without importing ``importlib.metadata`` (a scan of the installed distributions)."""
    import tomllib
    from pathlib import Path

    import trackagent
    from trackagent.runtime import package_version

    pyproject = tomllib.loads((Path(__file__).parents[1] / "pyproject.toml").read_text())
    assert trackagent.__version__ == pyproject["project"]["version"] == package_version()
    probe = ("import sys; sys.argv = ['trackagent', '--version']\nfrom trackagent.cli.main import run\n"
             "try:\n    run()\nexcept SystemExit:\n    pass\nprint('metadata' if 'importlib.metadata' in sys.modules else 'none')")
    out = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, timeout=120).stdout
    assert f"trackagent {trackagent.__version__} (git " in out
    assert out.strip().endswith("none"), out
