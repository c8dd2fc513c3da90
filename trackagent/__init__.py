"""TrackAgent toolkit: depth-only 6D object pose tracking.

The Python API (see ``trackagent.api``)::

    import trackagent
    tracker = trackagent.Tracker.from_checkpoint(models=["mesh.ply"], init_pose="init_pose.json")
    for frame in trackagent.sources.open("recording.mcap"):
        poses = tracker.step(frame)

The names are loaded on first use, so ``import trackagent`` (every CLI command) stays cheap.
"""

import importlib

__all__ = ["Tracker", "PoseEstimate", "sources", "__version__"]

__version__ = "0.1.0"
"""The package version: pyproject.toml's ``version``, kept equal to it by
``tests/test_startup.py`` (read here, not from ``importlib.metadata``, which costs a scan of
the installed distributions at every ``trackagent --version``)."""

_LAZY = {"Tracker": ".api", "PoseEstimate": ".api", "sources": ".sources"}


def __getattr__(name: str):
    if name not in _LAZY:
        raise AttributeError(f"module 'trackagent' has no attribute {name!r}")
    module = importlib.import_module(_LAZY[name], __name__)
    return module if name == "sources" else getattr(module, name)
