#!/usr/bin/env bash
# Install the Debian packages (Mesa EGL for headless rendering, libusb for open3d) and a
# virtual environment .venv with the project (editable) and its test dependencies.
set -euo pipefail
cd "$(dirname "$0")/.."
PKGS="libegl1 libgl1 libegl-mesa0 libgl1-mesa-dri libgbm1 libusb-1.0-0"
missing=""
for p in $PKGS; do dpkg -s "$p" >/dev/null 2>&1 || missing="$missing $p"; done
if [ -n "$missing" ]; then
  SUDO=""; [ "$(id -u)" -ne 0 ] && SUDO="sudo"
  echo "installing Debian packages:$missing"
  $SUDO apt-get update -qq
  DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq $missing >/dev/null
fi
PY=${PYTHON:-python3}
[ -x .venv/bin/python ] || "$PY" -m venv .venv
# torch is pinned (torch==2.13.0, CPU build); pip prints harmless "Location ... is ignored" lines.
# --no-compile: byte-compiling every installed file doubled pip's time (107 s of CPU against 52 s,
# measured); Python compiles what it imports on first use instead. The stamp skips pip when the
# editable install is already there for this pyproject.toml (a second `make demo`, `make test`).
stamp=".venv/.installed-$(sha256sum pyproject.toml | cut -c1-16)"
if [ ! -f "$stamp" ]; then
  .venv/bin/pip install -q --disable-pip-version-check --no-compile -e ".[test]" 2>&1 | grep -v "is ignored" || true
  rm -f .venv/.installed-*
  .venv/bin/python -c "import trackagent" && touch "$stamp"
fi
# The import check also byte-compiles, once, what the commands import: "compiles on first use"
# above is false where PYTHONDONTWRITEBYTECODE is set (many containers and CI images), and then
# every process recompiles torch, open3d & co. (~9 s of CPU per `trackagent` start, measured).
env -u PYTHONDONTWRITEBYTECODE .venv/bin/python -c "
import importlib
for m in ('trackagent.cli.main', 'trackagent.eval.evaluate', 'trackagent.eval.executors', 'trackagent.train.trainer',
          'trackagent.track.icp', 'trackagent.agent.updater', 'trackagent.render', 'trackagent.viewers.rerun_tracer',
          'trackagent.viewers.plots', 'open3d', 'moderngl', 'rerun', 'torch', 'torch.distributed', 'ray'):
    try:
        importlib.import_module(m)
    except ImportError:
        if m != 'ray': raise  # ray: the optional cluster extra
"
echo "set-up done: .venv/bin/trackagent --help"
