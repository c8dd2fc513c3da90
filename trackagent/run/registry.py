"""The updater registry: tracker names (``trackagent``, ``reg``, ``ref``, ``early``, ``late``,
``gn``, ``gn-unquantised``, ``icp``, ``icp-open3d``) and the pose updater each builds, with its checkpoint."""

from __future__ import annotations

import logging
import os
from pathlib import Path

from trackagent.errors import EvalError
from trackagent.run.config import (AGENT_TRACKERS, GN_TRACKERS, ICP_TRACKERS, STEP_SIZE_TRACKERS, TRACKERS,
                                   check_tracker)
from trackagent.track.icp import IcpConfig

__all__ = ["AGENT_TRACKERS", "GN_TRACKERS", "TRACKERS", "STEP_SIZE_TRACKERS", "make_updater", "load_updater"]

log = logging.getLogger("trackagent")

def make_updater(name: str, trace_iterations: bool = False, checkpoint: str | Path | None = None,
                 device: str = "cpu"):
    """The pose updater called ``name`` (see ``TRACKERS``); ``trace_iterations`` makes it
    record every alignment iteration (for the viewer's iteration level). Agent trackers load
    ``checkpoint`` (default: the shipped ``data/checkpoints/trackagent_<fusion>.pt``); the gn
    trackers need none and take their points, grid and iterations from ``checkpoint``'s config
    when one is given (default: ``GnConfig``'s, the shipped agent's)."""
    if name in ICP_TRACKERS:
        if checkpoint is not None:  # not ignored: the user believes a network is in play
            raise EvalError(f"tracker {name} takes no checkpoint (the agent trackers and gn do): leave the "
                            "checkpoint out, or name an agent tracker")
        return IcpConfig(trace_iterations=trace_iterations, engine=ICP_TRACKERS[name]).build(name)
    if name in GN_TRACKERS:
        # local: the solve imports torch (~1 s), which ICP-only commands never need
        from trackagent.agent.checkpoint import CheckpointError
        from trackagent.agent.gn import GnConfig, GnUpdater

        if checkpoint is None:
            return GnConfig(quantise=GN_TRACKERS[name]).build(name, trace_iterations, device)
        try:  # the checkpoint's points, grid and iterations; its weights are not used
            return GnUpdater.from_checkpoint(checkpoint, GN_TRACKERS[name], name=name,
                                             trace_iterations=trace_iterations, device=device)
        except CheckpointError as exc:
            raise EvalError(str(exc)) from None
    if name in AGENT_TRACKERS:
        # local: the agent imports torch (~1 s), which ICP-only commands never need
        from trackagent.agent.checkpoint import CheckpointError
        from trackagent.agent.updater import AgentUpdater, default_checkpoint

        fusion = AGENT_TRACKERS[name]
        path = Path(checkpoint) if checkpoint else default_checkpoint(fusion)
        if not checkpoint and not path.is_file():
            raise EvalError(f"tracker {name}: no checkpoint {path}; train one with `trackagent train --fusion "
                            f"{fusion} --export {path}` or pass --checkpoint PATH")
        try:
            updater = AgentUpdater.from_checkpoint(path, name=name, trace_iterations=trace_iterations,
                                                   device=device)
        except CheckpointError as exc:
            raise EvalError(str(exc)) from None
        if updater.config.fusion != fusion:
            raise EvalError(f"tracker {name} needs a {fusion} checkpoint; {path} holds a "
                            f"{updater.config.fusion} network (use --tracker {_tracker_of(updater.config.fusion)})")
        return updater
    check_tracker(name)
    raise AssertionError(f"tracker {name!r} is listed in TRACKERS but has no updater here")


def _tracker_of(fusion: str) -> str:
    return next(t for t, f in AGENT_TRACKERS.items() if f == fusion)


_UPDATERS: dict[tuple, object] = {}


def load_updater(tracker: str, checkpoint: str | None = None):
    """This process's pose updater of (tracker, checkpoint), made once (reset by the
    tracker at every sequence). EvalError explains an unknown tracker or a missing / wrong checkpoint."""
    key = (tracker, checkpoint, tuple(checkpoint_stamp(checkpoint) or ()))
    if key not in _UPDATERS:
        _UPDATERS[key] = make_updater(tracker, checkpoint=checkpoint)
    return _UPDATERS[key]  # the tracker resets it at every sequence (``TrackingLoop.start``)


def checkpoint_stamp(path: str | None) -> list | None:
    """Size and mtime of a checkpoint file: a retrained checkpoint is a different job."""
    try:
        st = os.stat(path) if path else None
    except OSError:
        return None
    return [st.st_size, st.st_mtime_ns] if st else None
