"""Where named datasets live, whatever the working directory: ``$TRACKAGENT_DATA``, else the
per-user cache (``$XDG_CACHE_HOME/trackagent``, else ``~/.cache/trackagent``). Standard
library only, so the CLI can name the folder without loading the data layer."""

from __future__ import annotations

import os
from pathlib import Path

DATA_ENV = "TRACKAGENT_DATA"
"""The environment variable that moves the dataset root."""


def data_root() -> Path:
    """Where named datasets (``ycbv-synth``, ``ycbv-replica``, ``ycbv``) live:
    ``$TRACKAGENT_DATA`` when set, else ``$XDG_CACHE_HOME/trackagent`` (an absolute
    ``XDG_CACHE_HOME``, as the XDG spec says), else ``~/.cache/trackagent``."""
    env = os.environ.get(DATA_ENV)
    if env:
        return Path(env).expanduser()
    xdg = os.environ.get("XDG_CACHE_HOME")
    cache = Path(xdg) if xdg and Path(xdg).is_absolute() else Path.home() / ".cache"
    return cache / "trackagent"


CACHE_ENV = "TRACKAGENT_CACHE"
"""The environment variable that moves the cache of derived arrays."""


def cache_root() -> Path:
    """Where arrays derived from meshes are kept between processes (decimated meshes, surface
    grids, symmetries; each file named by a hash of what it was computed from, so any process
    may share it): ``$TRACKAGENT_CACHE`` when set, else ``data_root()/cache``."""
    env = os.environ.get(CACHE_ENV)
    return Path(env).expanduser() if env else data_root() / "cache"
