"""Training of the TrackAgent network (BC + PPO on synthetic depth)."""

from trackagent.train.trainer import FINAL, LAST, LOG, TrainConfig, TrainError, export_checkpoint, train, validate

__all__ = ["TrainConfig", "TrainError", "train", "validate", "export_checkpoint", "LAST", "FINAL", "LOG"]
