"""Start-up time of the CLI: how long ``trackagent --version``, ``--help``, ``track --help``
and two usage errors take, each in a fresh process, as a user first meets them.

Every run starts in an empty working directory with an empty ``TRACKAGENT_DATA`` (a first
hour: no dataset made yet), so a command that does work before it checks its arguments
shows up here, cut at ``--timeout`` seconds. Three reference rows give the floor: the bare
interpreter, importing typer + rich, and a two-line typer app showing a subcommand's help
(typer 0.29 imports pydantic to coerce the options' values: what any typer CLI pays).

Python compiles what it imports unless a bytecode cache is there: with
``PYTHONDONTWRITEBYTECODE`` set every run compiles everything again (the JSON says which);
``--pycache-prefix DIR`` keeps the cache in DIR (``PYTHONPYCACHEPREFIX``), writing nothing
into the installed tree, and ``--warmup`` runs fill it before the timed runs.

    python benchmarks/startup.py --runs 5 --json runs/startup.json
    python benchmarks/startup.py --pycache-prefix /tmp/pycache --json runs/startup_cached.json
    python benchmarks/startup.py --exe /path/to/.venv/bin/trackagent   # another checkout's CLI
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

TYPER_APP = """
import sys, typer
app = typer.Typer(add_completion=False, rich_markup_mode=None)
@app.callback()
def main(verbose: bool = typer.Option(False, "--verbose")): pass
@app.command()
def sub(n: int = typer.Option(1, "--n")): pass
@app.command()
def other(): pass
sys.argv = ["app", "sub", "--help"]
app()
"""
"""The smallest CLI shaped like trackagent's: a callback option and two commands."""

COMMANDS = {
    "python -c pass": ("{python}", "-c", "pass"),
    "import typer+rich": ("{python}", "-c", "import typer, rich.console"),
    "typer app: sub --help": ("{python}", "-c", TYPER_APP),
    "--version": ("{exe}", "--version"),
    "--help": ("{exe}", "--help"),
    "track --help": ("{exe}", "track", "--help"),
    "track 48 --frames foo": ("{exe}", "track", "48", "--frames", "foo"),
    "eval --trackers nosuch": ("{exe}", "eval", "--trackers", "nosuch"),
}
"""Name -> argv ({exe}: the trackagent console script, {python}: its interpreter)."""

TARGET_S = {"--version": 1.0, "--help": 1.0, "track --help": 1.0, "track 48 --frames foo": 2.0,
            "eval --trackers nosuch": 2.0}
"""Issue 18's targets, seconds."""


def cpu_model() -> str:
    """The CPU's model name (``/proc/cpuinfo``) and core count."""
    name = platform.machine()
    try:
        with open("/proc/cpuinfo") as f:
            name = next((ln.split(":", 1)[1].strip() for ln in f if ln.startswith("model name")), name)
    except OSError:
        pass
    return f"{name}, {os.cpu_count()} cores"


def time_once(argv: list[str], timeout: float, data: Path | None = None,
              pycache: Path | None = None) -> tuple[float, int | None]:
    """Seconds one fresh process took (cut at ``timeout``) and its exit code (None: cut), with
    ``TRACKAGENT_DATA`` at ``data`` (default: an empty folder) and the bytecode cache in
    ``pycache`` (default: as the environment says)."""
    with tempfile.TemporaryDirectory() as tmp:
        env = {**os.environ, "TRACKAGENT_DATA": str(data or Path(tmp) / "data"), "OMP_NUM_THREADS": "1"}
        if pycache is not None:
            env.pop("PYTHONDONTWRITEBYTECODE", None)
            env["PYTHONPYCACHEPREFIX"] = str(pycache)
        t0 = time.perf_counter()
        try:
            rc = subprocess.run(argv, cwd=tmp, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                                timeout=timeout).returncode
        except subprocess.TimeoutExpired:
            rc = None
        return time.perf_counter() - t0, rc


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=5, help="Fresh processes per command.")
    ap.add_argument("--timeout", type=float, default=30.0, help="Cut a run after this many seconds.")
    ap.add_argument("--exe", type=Path, default=Path(sys.executable).with_name("trackagent"),
                    help="The trackagent console script (default: beside this interpreter).")
    ap.add_argument("--data", type=Path, default=None,
                    help="TRACKAGENT_DATA for the runs (default: a new empty folder for each run).")
    ap.add_argument("--pycache-prefix", type=Path, default=None,
                    help="Keep the bytecode cache here (PYTHONPYCACHEPREFIX; PYTHONDONTWRITEBYTECODE dropped).")
    ap.add_argument("--warmup", type=int, default=1, help="Untimed runs per command first.")
    ap.add_argument("--only", default=None, help="Comma-separated command names (default: all).")
    ap.add_argument("--json", type=Path, default=Path("runs/startup.json"))
    a = ap.parse_args()
    exe = a.exe.absolute()  # not resolved: a venv's python must stay the venv's
    python = exe.with_name("python")
    names = [n.strip() for n in a.only.split(",")] if a.only else list(COMMANDS)
    pycache = a.pycache_prefix and a.pycache_prefix.absolute()
    if pycache is not None:
        bytecode = f"cached in {pycache} (PYTHONPYCACHEPREFIX)"
    elif os.environ.get("PYTHONDONTWRITEBYTECODE"):
        bytecode = "not written (PYTHONDONTWRITEBYTECODE): every run compiles every module it imports"
    else:
        bytecode = f"__pycache__ beside the sources{' under ' + os.environ['PYTHONPYCACHEPREFIX'] if os.environ.get('PYTHONPYCACHEPREFIX') else ''}"
    out = {"command": sys.argv, "machine": cpu_model(), "python": platform.python_version(), "exe": str(exe),
           "runs": a.runs, "warmup": a.warmup, "timeout_s": a.timeout, "bytecode": bytecode,
           "data": str(a.data.absolute()) if a.data else "empty", "loadavg_before": [round(x, 2) for x in os.getloadavg()],
           "commands": {}}
    for name in names:
        argv = [s.format(exe=exe, python=python) for s in COMMANDS[name]]
        times, codes = [], []
        for _ in range(a.warmup):
            time_once(argv, a.timeout, a.data and a.data.absolute(), pycache)
        for _ in range(a.runs):
            s, rc = time_once(argv, a.timeout, a.data and a.data.absolute(), pycache)
            times.append(round(s, 3))
            codes.append(rc)
        row = {"argv": argv[1:], "median_s": round(statistics.median(times), 3), "min_s": min(times),
               "seconds": times, "exit_codes": codes, "timed_out": codes.count(None),
               "target_s": TARGET_S.get(name)}
        out["commands"][name] = row
        print(f"{name:24s} median {row['median_s']:6.2f} s  min {row['min_s']:6.2f} s  exit {codes}"
              + (f"  (target {row['target_s']:g} s)" if row["target_s"] else ""), flush=True)
    out["loadavg_after"] = [round(x, 2) for x in os.getloadavg()]
    a.json.parent.mkdir(parents=True, exist_ok=True)
    a.json.write_text(json.dumps(out, indent=2) + "\n")
    print(f"bytecode {bytecode}; load average before {out['loadavg_before']}, after {out['loadavg_after']}; "
          f"wrote {a.json}")


if __name__ == "__main__":
    main()
