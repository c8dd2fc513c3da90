"""The TrackAgent agent: actions and expert, network, checkpoints, the tracking updater, and
its Gauss-Newton state solve as a tracker without a network (``gn``)."""

from trackagent.agent.checkpoint import CheckpointError, load_agent, load_checkpoint, save_checkpoint
from trackagent.agent.gn import GnConfig, GnUpdater
from trackagent.agent.network import FUSIONS, AgentConfig, AgentNet
from trackagent.agent.updater import AgentUpdater, default_checkpoint

__all__ = ["AgentConfig", "AgentNet", "FUSIONS", "AgentUpdater", "GnConfig", "GnUpdater", "default_checkpoint",
           "CheckpointError",
           "load_agent", "load_checkpoint", "save_checkpoint"]
