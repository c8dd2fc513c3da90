"""``TrainConfig``: everything that determines a training run, saved beside the run
(``config.json``) and inside every checkpoint. One tree: the network it trains is an
``AgentConfig`` (``TrainConfig.agent``); the rest are the data, optimiser, BC and PPO settings.
No torch import, so the CLI reads its defaults and docstrings at start-up."""

from __future__ import annotations

from dataclasses import asdict, dataclass, fields, replace

from trackagent.agent.config import AgentConfig
from trackagent.runtime import check_seed

__all__ = ["TrainConfig", "TRAIN_AGENT", "AGENT_FIELDS", "ROLLOUTS"]

ROLLOUTS = ("sample", "greedy")

TRAIN_AGENT = AgentConfig(widths=(32, 64, 128), source_points=128, encoder="geo", gn_state=True,
                          model_grid=96, separate_trunks=True)
"""The network ``trackagent train`` trains unless told otherwise: the shipped agent's
(``data/checkpoints/trackagent_hybrid.pt``)."""

AGENT_FIELDS = frozenset(f.name for f in fields(AgentConfig))
"""The keys of a flat (older) ``train_config`` dict that belong to ``TrainConfig.agent``."""


@dataclass(frozen=True)
class TrainConfig:
    """Everything that determines a training run (saved in every checkpoint)."""

    agent: AgentConfig = TRAIN_AGENT
    """The network trained (fusion, encoder, widths, points, iterations per frame, ...)."""
    trajectory_frames: int = 10
    """Consecutive frames per trajectory."""
    init_rot_deg: float = 10.0
    """Each trajectory starts from its first frame's GT perturbed by up to this rotation
    (uniform angle, random axis), degrees: the expert's labels then span all step sizes."""
    init_trans_m: float = 0.02
    """... and up to this translation (uniform length, random direction), metres."""
    frame_rot_deg: float = 5.0
    """Every later frame's start pose (the previous final estimate) is perturbed by up to this
    rotation too, degrees, so that the expert's labels stay informative along the trajectory
    (without it most steps are 'stay' once the first frame has converged)."""
    frame_trans_m: float = 0.01
    """... and up to this translation, metres."""
    max_stride: int = 6
    """Trajectories step through a scene with a random stride of 1..max_stride frames."""
    scenes: int = 80
    """Training scenes rendered (ids 1001..)."""
    val_scenes: int = 4
    """Held-out validation scenes (ids 2001..)."""
    scene_frames: int = 60
    """Frames per rendered scene."""
    camera_paths: str | None = None
    """Directory of TUM camera paths (YCB-V training videos): scenes follow their motion."""
    noise: str = "default"
    """Sensor model of the rendered training and validation depth: a name of
    ``trackagent.data.synth.noise.NOISE_PRESETS`` (``default``; ``real_dev``: calibrated on real
    Asus Xtion depth)."""
    epochs: int = 10
    """Epochs to train."""
    batches_per_epoch: int = 50
    """Trajectory batches per epoch."""
    batch_size: int = 32
    """Trajectories per batch: their objects go through the network together (one optimizer
    step per frame of the batch)."""
    val_trajectories: int = 32
    """Validation trajectories (fixed)."""
    lr: float = 1e-3
    """Adam learning rate."""
    lr_drop_epoch: int = 8
    """From this epoch on the learning rate is 0.3 x lr (absolute epochs, so a longer run
    shares its first epochs with a shorter one)."""
    bc_coef: float = 1.0
    """Weight of the behavioural-cloning loss."""
    seg_coef: float = 1.0
    """Weight of the segmentation loss."""
    expert_mix: float = 0.2
    """Probability of taking the expert's action instead of the policy's in epoch 1; it moves
    linearly to ``expert_mix_final`` over ``expert_mix_epochs`` (by default both are 0.2: a
    constant share)."""
    expert_mix_epochs: int = 10
    """Epochs over which the expert share moves linearly from ``expert_mix`` to
    ``expert_mix_final``."""
    expert_mix_final: float = 0.2
    """Expert share once ``expert_mix_epochs`` epochs have passed."""
    rollout: str = "sample"
    """Non-expert actions: ``sample`` (from the policy, on-policy for PPO) or ``greedy``
    (argmax, DAgger-style: the states the tracker will visit)."""
    ppo: bool = True
    """Make PPO updates from the replay buffers (False: behavioural cloning only)."""
    ppo_clip: float = 0.2
    """PPO ratio clip."""
    gamma: float = 0.99
    """Discount."""
    gae_lambda: float = 0.95
    """GAE lambda."""
    value_coef: float = 0.3
    """Value-loss weight."""
    entropy_coef: float = 1e-3
    """Entropy bonus weight."""
    buffer_size: int = 128
    """Capacity of each replay buffer (in-frame steps, cross-frame final steps)."""
    buffer_fraction: float = 0.1
    """Fraction of the in-frame steps stored for PPO (bounds the PPO share of the compute)."""
    snapshot_every: int = 0
    """Also keep ``epoch_NNN.pt`` every this many epochs (0: only last.pt)."""
    seed: int = 0
    """Seed of scene rendering, sampling and initialisation."""
    device: str = "cpu"
    """Torch device (cpu | cuda)."""
    threads: int = 1
    """Torch CPU threads."""
    probe_samples: int = 504
    """Samples of the learning benchmark (``trackagent.train.probe``) run after every epoch
    (0: none)."""
    real_depth: str | None = None
    """A BOP dataset of real depth tracked after every epoch, to measure the sim-to-real gap
    (never trained on; e.g. ../shared/data/ycbv/real_dev): all frames, no reinit, from GT
    perturbed by 5 deg / 20 mm; logged as real_add_auc / real_adi_auc (None: not tracked)."""
    real_depth_frames: int | None = None
    """Frames per scene of that dataset to track (None: all)."""

    def __post_init__(self):
        if self.rollout not in ROLLOUTS:
            raise ValueError(f"rollout {self.rollout!r}: use {' or '.join(ROLLOUTS)}")
        check_seed(self.seed)

    def to_dict(self) -> dict:
        """Nested: ``{"agent": {...}, "epochs": ..., ...}``."""
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict, agent: AgentConfig | None = None) -> "TrainConfig":
        """From ``to_dict``'s nested form or the flat form of older checkpoints (the agent's
        fields beside the others; the ones it lacks take ``TRAIN_AGENT``'s values). Unknown
        keys are ignored. ``agent``, when given, is the network a checkpoint holds: it wins over
        the dict's (an older flat dict lacks some of the network's fields)."""
        known = {f.name for f in fields(cls)} - {"agent"}
        rest = {k: v for k, v in d.items() if k in known}
        if agent is None:
            if isinstance(d.get("agent"), dict):
                agent = AgentConfig.from_dict(d["agent"])
            else:
                flat = {k: v for k, v in d.items() if k in AGENT_FIELDS}
                if "widths" in flat:
                    flat["widths"] = tuple(flat["widths"])
                agent = replace(TRAIN_AGENT, **flat)
        return cls(agent=agent, **rest)

    def settings(self) -> dict:
        """Every setting by its own name, the agent's beside the others (flat; the names do not
        collide): what a resumed run is compared on and what the messages name."""
        out = {f.name: getattr(self, f.name) for f in fields(self) if f.name != "agent"}
        return {**{f.name: getattr(self.agent, f.name) for f in fields(AgentConfig)}, **out}
