"""What to track and how (``RunConfig``, shared by ``track`` and ``eval``) and the names its
fields take (trackers, frame selections): standard library only, so the CLI reads the
defaults and field docs for ``--help`` and checks a command's options before loading numpy,
torch or a dataset."""

from __future__ import annotations

from dataclasses import dataclass, field

from trackagent.errors import EvalError
from trackagent.track.config import TrackerConfig
from trackagent.track.policies import ReinitPolicy, parse_reinit_policy

__all__ = ["DEFAULT_TRACKER", "AGENT_TRACKERS", "GN_TRACKERS", "ICP_TRACKERS", "TRACKERS", "STEP_SIZE_TRACKERS", "FRAMES", "check_tracker",
           "RunConfig"]

AGENT_TRACKERS = {"trackagent": "hybrid", "reg": "reg", "ref": "ref", "early": "early", "late": "late"}
"""Agent trackers and their fusion variant (``trackagent`` is the paper's hybrid)."""
GN_TRACKERS = {"gn": True, "gn-unquantised": False}
"""The agent's Gauss-Newton solve without a network (``trackagent.agent.gn``), and whether its
steps are quantised to the agent's actions."""
ICP_TRACKERS = {"icp": "compiled", "icp-open3d": "open3d"}
"""Point-to-plane ICP (``trackagent.track.icp``) and its engine: the compiled kernel, or Open3D's
``registration_icp`` (the same algorithm; they differ by rounding)."""
TRACKERS = (*AGENT_TRACKERS, *GN_TRACKERS, *ICP_TRACKERS)
STEP_SIZE_TRACKERS = (*AGENT_TRACKERS, *GN_TRACKERS)
"""Trackers that report a final step size (what the ``auto`` reinit policy's uncertainty
part and its sweep parameters need)."""

DEFAULT_TRACKER = "ref"
"""The tracker of every command and of the API unless one is named: the refinement-only agent
(``data/checkpoints/trackagent_ref.pt``), the best tracker on real depth and on the replica,
measured with seeds and paired intervals (docs/results.md, "Current figures", 2026-12-22: ref −
trackagent +4.3 [+1.5, +12.2] ADD on real_dev over 10 tracker seeds, +3.3 [+1.4, +5.4] on the
replica 48-53 over 5; above gn and ICP on both, for each of three training seeds).
``trackagent`` stays the paper's hybrid (registration + refinement)."""

FRAMES = ("keyframes", "all")
"""``--frames``: the official keyframes (the headline protocol) or every frame."""


def check_tracker(name: str) -> None:
    """EvalError naming the available trackers unless ``name`` is one of ``TRACKERS``."""
    if name not in TRACKERS:
        raise EvalError(f"unknown tracker {name!r}: available trackers are {', '.join(TRACKERS)}")


@dataclass(frozen=True)
class RunConfig:
    """What to track and how (shared by ``track`` and ``eval``)."""

    tracker: str = DEFAULT_TRACKER
    """Pose updater: ref (the default: the refinement-only agent) | trackagent (the paper's hybrid
    agent) | reg | early | late | gn | gn-unquantised (the agent's Gauss-Newton solve, no network)
    | icp | icp-open3d (the same ICP in Open3D)."""
    checkpoint: str | None = None
    """Agent checkpoint (default: the shipped one of the tracker's fusion variant)."""
    reinit: str = "every:30"
    """Reinit policy: none | every:N | visibility[:TAU_MM,MIN_FRACTION] |
    auto[:TAU_MM,MIN_FRACTION,WINDOW,STEP_MAX] | learned[:P_MIN[,WINDOW[,SPIN[,SPIN_EVERY]]]] (the
    detector's loss probability; bodies of revolution with spin ambiguity under SPIN every SPIN_EVERY
    frames). A trigger may end with +budget:N (at most one GT reinit per N tracked frames of an
    object), learned also with +pool:N (that credit pooled over the objects). Plain auto is
    auto+budget:30 with the checkpoint's own step threshold; plain learned is learned+pool:30."""
    detector: str | None = None
    """Loss detector file of the learned reinit policy (default: the shipped one of the tracker)."""
    init: str = "gt"
    """Reinit source: gt | results:FILE (a BOP results CSV)."""
    frames: str = "keyframes"
    """Track the official keyframes (``keyframes``, the headline protocol) or every frame
    (``all``)."""
    max_frames: int | None = None
    """Track at most this many frames per sequence."""
    objects: tuple[int, ...] | None = None
    """Object ids to track (default: every annotated object of the sequence)."""
    keyframes_file: str | None = None
    """A keyframe list (YCB-V toolbox ``keyframe.txt`` or ``keyframes.json``) overriding the
    dataset's own."""
    tracker_config: TrackerConfig = field(default_factory=TrackerConfig)
    """The tracking loop's settings (observed points per object, init noise, ...)."""

    def __post_init__(self):
        """The reinit text is parsed once, here (ValueError explains a bad one; a parsed
        ``ReinitPolicy`` is kept as its text): ``policy`` is the object."""
        policy = parse_reinit_policy(self.reinit)
        if not isinstance(self.reinit, str):
            object.__setattr__(self, "reinit", str(policy))
        object.__setattr__(self, "_policy", policy)

    @property
    def policy(self) -> ReinitPolicy:
        """The parsed reinit policy."""
        return self._policy
