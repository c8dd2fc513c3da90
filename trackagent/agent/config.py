"""``AgentConfig``: the network and inference settings of the agent, saved inside every
checkpoint. Kept apart from the network (no torch import), so the CLI can read its defaults
and docstrings at start-up."""

from __future__ import annotations

import importlib.util
from dataclasses import asdict, dataclass

__all__ = ["FUSIONS", "ENCODERS", "KERNEL_FUSIONS", "AgentConfig", "kernel_supports", "use_kernel"]

FUSIONS = ("hybrid", "reg", "ref", "early", "late")
ENCODERS = ("pointnet", "geo")


@dataclass(frozen=True)
class AgentConfig:
    """Network and inference settings of the agent (saved inside every checkpoint).

    The defaults are those of a checkpoint that lacks a key (the first networks had neither
    ``encoder`` nor the fields after it); the network ``trackagent train`` trains is
    ``trackagent.train.config.TRAIN_AGENT``."""

    fusion: str = "hybrid"
    """hybrid (registration + refinement features) | reg | ref | early (merged target
    cloud, one encoder) | late (two policies, distributions averaged)."""
    widths: tuple[int, ...] = (64, 128, 256)
    """Per-point MLP widths of each encoder; the last is the global feature size."""
    head_width: int = 256
    """Hidden width of the policy / value trunk."""
    seg_width: int = 32
    """Hidden width of the segmentation branch."""
    source_points: int = 256
    """Points of the observed segment P_t (and P_{t-1}) fed to the network per object."""
    target_points: int = 256
    """Points of the model O_t per object."""
    iterations: int = 10
    """Alignment iterations per frame."""
    input_scale: float = 10.0
    """Point coordinates (normalised model frame) are multiplied by this before the encoders:
    tracking residuals are ~0.01-0.1 units, and a larger input scale made the encoders
    sensitive to them much sooner (measured: translation-direction accuracy 0.74 vs 0.51 after
    200 supervised steps with x20)."""

    encoder: str = "pointnet"
    """pointnet (each cloud embedded on its own, global max-pool; the paper's design) | geo
    (P_t embedded against each target through per-point point-to-plane terms; learns rotation
    at CPU scale, see ``trackagent.agent.geo``)."""
    gn_state: bool = False
    """geo only: add the robust point-to-plane solve of the inliers (``icp_step``) to the state."""
    gn_iterations: int = 3
    """geo: Gauss-Newton iterations of the state's point-to-plane solve (``gn_state``;
    correspondences re-found each time); 0, with ``gn_state`` off: no solve in the state."""
    model_grid: int = 0
    """geo: O_t for the refinement encoder as a surface grid of this many cells per axis over
    all the model's surface points (``trackagent.agent.geo.surface_grid``); 0: exact nearest
    neighbours among ``target_points`` samples."""
    dense_prev: int = 0
    """geo: P_{t-1} as a dense target of this many points of the previous frame's observed
    segment with normals from its depth image's pixel grid (``geometry.depth_points_normals``;
    after a (re)init: as many of O_t's points with their mesh normals); 0: a ``source_points``
    resample of the previous segment, normals from its k nearest neighbours."""
    separate_trunks: bool = False
    """Separate rotation and translation trunks (state -> head_width -> head_width/2 each, value
    on both outputs), as in ReAgent / SporeAgent; False: one shared trunk."""
    final_relu: bool = True
    """ReLU after the encoder's last layer (False: linear last layer before the max-pool, as in
    ReAgent / SporeAgent)."""

    def __post_init__(self):
        if self.fusion not in FUSIONS:
            raise ValueError(f"unknown fusion {self.fusion!r}: use one of {', '.join(FUSIONS)}")
        if self.encoder not in ENCODERS:
            raise ValueError(f"unknown encoder {self.encoder!r}: use one of {', '.join(ENCODERS)}")
        if self.gn_state and self.encoder != "geo":
            raise ValueError("gn_state needs encoder='geo'")
        if self.gn_iterations < 0 or (self.gn_state and self.gn_iterations == 0):
            raise ValueError(f"gn_iterations {self.gn_iterations}: the state's solve needs at least 1 "
                             "iteration (0: no solve in the state, gn_state=False)")
        if self.model_grid and self.encoder != "geo":
            raise ValueError("model_grid needs encoder='geo'")
        if self.dense_prev and (self.encoder != "geo" or self.dense_prev < 16):
            raise ValueError(f"dense_prev {self.dense_prev}: needs encoder='geo' and at least 16 points (0: off)")

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> "AgentConfig":
        d = dict(d)
        d["widths"] = tuple(d.get("widths", cls.widths))
        return cls(**d)


KERNEL_FUSIONS = ("hybrid", "reg", "ref", "early")
"""The fusions whose inference ``trackagent.agent.kernel`` computes (one policy head)."""


def kernel_supports(config: AgentConfig) -> bool:
    """Whether the compiled kernel computes this agent's forward: the ``geo`` encoder with the
    Gauss-Newton state and one policy head (``KERNEL_FUSIONS``)."""
    return config.encoder == "geo" and config.gn_state and config.fusion in KERNEL_FUSIONS


def use_kernel(device, supported: bool = True) -> bool:
    """Whether an updater runs its frames in the compiled kernel: on the CPU, where numba is
    installed (elsewhere, or with an updater's ``kernel=False``, the torch forward)."""
    return supported and str(device) == "cpu" and importlib.util.find_spec("numba") is not None
