"""The TrackAgent agent: actions and expert, network, checkpoints, the tracking updater."""

from trackagent.agent.checkpoint import CheckpointError, load_agent, load_checkpoint, save_checkpoint
from trackagent.agent.network import FUSIONS, AgentConfig, AgentNet
from trackagent.agent.updater import AgentUpdater, default_checkpoint

__all__ = ["AgentConfig", "AgentNet", "FUSIONS", "AgentUpdater", "default_checkpoint", "CheckpointError",
           "load_agent", "load_checkpoint", "save_checkpoint"]
