"""Configs of the two generators (``SynthConfig``, ``ReplicaConfig``) and shared constants."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field, fields, replace

from trackagent.data.synth.background import BackgroundConfig
from trackagent.data.synth.noise import NoiseConfig
from trackagent.data.sources.intrinsics import ASPECT_RANGE
from trackagent.runtime import check_seed

__all__ = ["SynthConfig", "ReplicaConfig", "Progress", "DEPTH_SCALE", "YCBV_K"]


Progress = Callable[[int, int], None]


DEPTH_SCALE = 0.1
"""Millimetres per depth-PNG unit of the written scenes (as YCB-V)."""


YCBV_K = (1066.778, 1067.487, 312.9869, 241.3109)
"""YCB-V test intrinsics (fx, fy, cx, cy) at 640x480, pixels."""


def check_image_size(width: int, height: int, intrinsics=YCBV_K, size: tuple[int, int] = (640, 480)) -> None:
    """ValueError when the intrinsics (fx, fy, cx, cy) at ``size``, scaled to ``width`` x
    ``height``, get a pixel aspect fy / fx outside ``ASPECT_RANGE`` (the scenes would hold a
    camera that ``track --source`` refuses as implausible): keep near the source's aspect."""
    aspect = (intrinsics[1] * height / size[1]) / (intrinsics[0] * width / size[0])
    lo, hi = ASPECT_RANGE
    if not lo <= aspect <= hi:
        w = round(height * size[0] / size[1])
        raise ValueError(f"{width}x{height} images: the camera's {size[0]}x{size[1]} intrinsics scaled to them have "
                         f"fy / fx = {aspect:.3g}, outside the plausible {lo:g}-{hi:g}; keep near {size[0]}:{size[1]} "
                         f"(e.g. {w}x{height})")


_TEST_SCENES = tuple(range(48, 60))


_TRAIN_SCENES = tuple(range(1, 21))


@dataclass(frozen=True)
class SynthConfig:
    """A synthetic YCB-V-like dataset (``generate_synth``)."""

    split: str = "test"
    """``test`` (object sets of the YCB-V test videos 48-59) or ``train`` (random subsets)."""
    scenes: tuple[int, ...] | None = None
    """Scene ids; None = 48..59 for test, 1..20 for train."""
    frames: int = 90
    """Frames per scene (30 fps); the default keeps the default test split near 1 minute
    on a 2-core machine (llvmpipe)."""
    seed: int = 0
    """Master seed; every scene derives its own streams from (seed, split, scene id)."""
    width: int = 640
    """Image width, pixels."""
    height: int = 480
    """Image height, pixels."""
    intrinsics: tuple[float, float, float, float] = YCBV_K
    """(fx, fy, cx, cy) at ``intrinsics_size``, pixels; scaled to width x height."""
    intrinsics_size: tuple[int, int] = (640, 480)
    """(width, height) the intrinsics refer to, pixels."""
    fps: float = 30.0
    """Frame rate, Hz."""
    distance_m: tuple[float, float] = (0.6, 1.3)
    """Camera distance to the objects' centre, metres."""
    elevation_deg: tuple[float, float] = (20.0, 60.0)
    """Camera elevation above the table plane, degrees."""
    speed_mps: tuple[float, float] = (0.015, 0.05)
    """Mean orbit speed of the hand-held camera per scene (drawn uniformly), m/s. YCB-V-like:
    the 80 real training camera paths have median per-frame speeds of 1.1 / 2.8 / 4.6 cm/s
    (10th / 50th / 90th percentile over videos; measured on ../shared train_camera_paths)."""
    lookat_jitter_m: float = 0.03
    """Amplitude of the wander of the look-at point (0.3-1 Hz hand wobble), metres."""
    train_objects: tuple[int, int] = (3, 6)
    """Objects per training scene, inclusive range."""
    keyframe_gap: tuple[int, int] = (3, 9)
    """Gap between consecutive keyframes, frames, inclusive range."""
    background: BackgroundConfig = field(default_factory=BackgroundConfig)
    """Table, wall and clutter."""
    noise: bool = True
    """Apply the depth-sensor model (False: exact rendered depth)."""
    noise_model: NoiseConfig = field(default_factory=NoiseConfig)
    """The depth-sensor model."""

    def __post_init__(self):
        if self.split not in ("test", "train"):
            raise ValueError(f"SynthConfig.split must be 'test' or 'train', got {self.split!r}")
        if self.frames < 1 or self.width < 1 or self.height < 1:
            raise ValueError("SynthConfig.frames, width and height must be >= 1")
        check_seed(self.seed)
        check_image_size(self.width, self.height, self.intrinsics, self.intrinsics_size)
        if self.split == "test" and self.scenes is not None:
            bad = sorted(set(self.scenes) - set(_TEST_SCENES))
            if bad:
                raise ValueError(f"test scenes must be YCB-V test videos 48..59, got {bad}; "
                                 "use split='train' for other ids")
        for name in ("distance_m", "elevation_deg", "speed_mps", "train_objects", "keyframe_gap"):
            lo, hi = getattr(self, name)
            if lo > hi:
                raise ValueError(f"SynthConfig.{name} must be (min, max), got {(lo, hi)}")

    def resolved(self) -> SynthConfig:
        """This config with the split's default scene ids filled in."""
        if self.scenes is not None:
            return self
        return replace(self, scenes=_TEST_SCENES if self.split == "test" else _TRAIN_SCENES)

    @classmethod
    def from_dict(cls, d: dict) -> SynthConfig:
        """The config from its ``asdict`` / JSON form (e.g. a manifest's); unknown keys ignored."""
        kw = _known_fields(cls, d)
        if isinstance(kw.get("background"), dict):
            kw["background"] = BackgroundConfig(**_known_fields(BackgroundConfig, kw["background"]))
        if isinstance(kw.get("noise_model"), dict):
            kw["noise_model"] = NoiseConfig(**_known_fields(NoiseConfig, kw["noise_model"]))
        return cls(**kw)


def _tuples(v):
    """JSON lists back to the configs' tuples (nested)."""
    return tuple(_tuples(x) for x in v) if isinstance(v, list) else v


def _known_fields(cls, d: dict) -> dict:
    names = {f.name for f in fields(cls)}
    return {k: _tuples(v) for k, v in d.items() if k in names}


@dataclass(frozen=True)
class ReplicaConfig:
    """Re-render annotated BOP pose folders (``make_replica``)."""

    frames: str = "keyframes"
    """``keyframes`` (the folder's keyframes.json) or ``all`` image ids."""
    max_frames: int | None = None
    """Render at most this many of those frames per scene (None = all)."""
    split: str = "test"
    """Split folder written under the output root."""
    width: int | None = None
    """Output width, pixels; None = ``source_size``."""
    height: int | None = None
    """Output height, pixels; None = ``source_size``."""
    source_size: tuple[int, int] = (640, 480)
    """(width, height) the source intrinsics refer to, pixels (YCB-V: 640x480)."""
    seed: int = 0
    """Seed of the clutter layout and noise (combined with the scene id)."""
    background: BackgroundConfig = field(default_factory=BackgroundConfig)
    """Table, wall and clutter."""
    noise: bool = True
    """Apply the depth-sensor model."""
    noise_model: NoiseConfig = field(default_factory=NoiseConfig)
    """The depth-sensor model."""

    def __post_init__(self):
        if self.frames not in ("keyframes", "all"):
            raise ValueError(f"ReplicaConfig.frames must be 'keyframes' or 'all', got {self.frames!r}")
        if self.max_frames is not None and self.max_frames < 1:
            raise ValueError(f"ReplicaConfig.max_frames must be >= 1, got {self.max_frames}")
        check_seed(self.seed)

    @property
    def size(self) -> tuple[int, int]:
        """Output (width, height), pixels."""
        return (self.width or self.source_size[0], self.height or self.source_size[1])
