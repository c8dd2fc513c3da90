"""The TrackAgent agent: actions and expert, network, checkpoints, the tracking updater, and
its Gauss-Newton state solve as a tracker without a network (``gn``).

The names load on first use, so ``trackagent.agent.config`` (read by the CLI at start-up)
does not import torch."""

import importlib

__all__ = ["AgentConfig", "AgentNet", "FUSIONS", "AgentUpdater", "GnConfig", "GnUpdater", "default_checkpoint",
           "CheckpointError",
           "load_agent", "load_checkpoint", "save_checkpoint"]

_LAZY = {"AgentConfig": "config", "FUSIONS": "config", "AgentNet": "network", "AgentUpdater": "updater",
         "default_checkpoint": "updater", "CheckpointError": "checkpoint", "load_agent": "checkpoint",
         "load_checkpoint": "checkpoint", "save_checkpoint": "checkpoint", "GnConfig": "gn", "GnUpdater": "gn"}


def __getattr__(name: str):
    if name not in _LAZY:
        raise AttributeError(f"module 'trackagent.agent' has no attribute {name!r}")
    return getattr(importlib.import_module(f"{__name__}.{_LAZY[name]}"), name)
