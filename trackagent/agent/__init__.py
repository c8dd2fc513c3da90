"""The TrackAgent agent: actions and expert, network, checkpoints, the tracking updater."""

from .checkpoint import CheckpointError, load_agent, load_checkpoint, save_checkpoint
from .network import FUSIONS, AgentConfig, AgentNet
from .updater import AgentUpdater, default_checkpoint

__all__ = ["AgentConfig", "AgentNet", "FUSIONS", "AgentUpdater", "default_checkpoint", "CheckpointError",
           "load_agent", "load_checkpoint", "save_checkpoint"]
