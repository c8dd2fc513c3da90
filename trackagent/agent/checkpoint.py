"""Checkpoint I/O: weights (plain tensors) + the full config + training stats + git revision.

Written atomically (temporary file, then rename) so an interrupted save never leaves a
half-written checkpoint; read with ``torch.load(weights_only=True)`` so loading a file
cannot execute code. Every failure is one ``CheckpointError`` line naming the file.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import torch

from trackagent.agent.network import AgentConfig, AgentNet
from trackagent.files import atomic_path

__all__ = ["CheckpointError", "Checkpoint", "save_checkpoint", "load_checkpoint", "load_agent", "FORMAT"]

FORMAT = "trackagent-checkpoint-v1"


class CheckpointError(RuntimeError):
    """A checkpoint is missing, corrupt or does not match the network (message names the fix)."""


@dataclass
class Checkpoint:
    """The content of a checkpoint file."""

    agent: AgentConfig
    state_dict: dict
    train_config: dict = field(default_factory=dict)
    """The training run's ``TrainConfig.to_dict()`` (nested; older checkpoints hold a flat dict:
    ``TrainConfig.from_dict`` reads both)."""
    stats: dict = field(default_factory=dict)
    """Training progress: epoch, steps, seconds, last validation, ..."""
    optimizer: dict | None = None
    rng: dict | None = None
    git_rev: str = "unknown"


def save_checkpoint(path: str | Path, ckpt: Checkpoint) -> Path:
    """Write ``ckpt`` to ``path`` atomically; returns the path."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    blob = {"format": FORMAT, "agent": ckpt.agent.to_dict(), "state_dict": ckpt.state_dict,
            "train_config": ckpt.train_config, "stats": ckpt.stats, "git_rev": ckpt.git_rev}
    if ckpt.optimizer is not None:
        blob["optimizer"] = ckpt.optimizer
    if ckpt.rng is not None:
        blob["rng"] = ckpt.rng
    with atomic_path(path) as tmp:
        torch.save(blob, tmp)
    return path


def load_checkpoint(path: str | Path) -> Checkpoint:
    """Read a checkpoint (weights_only); CheckpointError when missing, corrupt or foreign."""
    path = Path(path)
    if path.is_dir():
        raise CheckpointError(f"checkpoint {path} is a directory: give the .pt file (a training run's final.pt, "
                              "last.pt or epoch_NNN.pt)")
    if not path.is_file():
        raise CheckpointError(f"checkpoint {path} not found: train one with `trackagent train` or pass "
                              "--checkpoint PATH")
    if path.stat().st_size == 0:
        raise CheckpointError(f"checkpoint {path} is empty (0 bytes): an interrupted copy or download? "
                              "copy it again, retrain it, or pass another --checkpoint")
    try:
        blob = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as e:  # pickle, zip and tensor errors all mean the same to a user
        first = (str(e).strip().splitlines() or ["no details"])[0][:120]
        raise CheckpointError(f"checkpoint {path} is corrupt or not a torch file ({type(e).__name__}: "
                              f"{first}); re-download or retrain it") from None
    if not isinstance(blob, dict) or blob.get("format") != FORMAT:
        raise CheckpointError(f"{path} is not a TrackAgent checkpoint (no '{FORMAT}' marker); "
                              "train one with `trackagent train`")
    try:
        agent = AgentConfig.from_dict(blob["agent"])
    except (TypeError, ValueError, KeyError) as e:
        raise CheckpointError(f"checkpoint {path} has a bad agent config ({e}); retrain it") from None
    return Checkpoint(agent, blob["state_dict"], blob.get("train_config", {}), blob.get("stats", {}),
                      blob.get("optimizer"), blob.get("rng"), blob.get("git_rev", "unknown"))


def build_network(ckpt: Checkpoint, path: str | Path = "checkpoint") -> AgentNet:
    """The network of ``ckpt`` with its weights; CheckpointError when they do not fit."""
    net = AgentNet(ckpt.agent)
    try:
        net.load_state_dict(ckpt.state_dict, strict=True)
    except RuntimeError as e:
        first = [ln.strip() for ln in str(e).splitlines() if ln.strip()][1:2] or [str(e)[:120]]
        raise CheckpointError(f"checkpoint {path} does not match the {ckpt.agent.fusion} network of its "
                              f"config ({first[0][:160]}); it was written by another version, retrain it") from None
    return net


def load_agent(path: str | Path) -> tuple[AgentNet, Checkpoint]:
    """Load a checkpoint and build its network (eval mode)."""
    ckpt = load_checkpoint(path)
    net = build_network(ckpt, path)
    net.eval()
    return net, ckpt
