"""Training of the TrackAgent network (BC + PPO on synthetic depth).

The names load on first use, so ``trackagent.train.config`` (read by the CLI at start-up)
does not import torch."""

import importlib

__all__ = ["TrainConfig", "TrainError", "train", "validate", "export_checkpoint", "LAST", "FINAL", "LOG"]


def __getattr__(name: str):
    if name == "TrainConfig":
        return importlib.import_module(f"{__name__}.config").TrainConfig
    if name not in __all__:
        raise AttributeError(f"module 'trackagent.train' has no attribute {name!r}")
    return getattr(importlib.import_module(f"{__name__}.trainer"), name)
