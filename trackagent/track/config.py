"""The tracking loop's settings (``TrackerConfig``), apart from the loop itself: standard
library only, so the CLI reads its defaults and field docs for ``--help`` without numpy."""

from __future__ import annotations

from dataclasses import dataclass

from trackagent.runtime import check_seed


@dataclass(frozen=True)
class TrackerConfig:
    """Configuration of the tracking loop."""

    points_per_segment: int = 1024
    """Observed points sampled per object and frame (with replacement if fewer). A pose
    updater with a fixed input size (``points_per_segment`` attribute: the agent) overrides
    it, so the recorded segment is exactly what the updater saw."""
    min_segment_points: int = 30
    """Fewer observed points than this is an ``empty_segment`` event: the pose is held."""
    visibility_tau: float = 0.01
    """Metres; a rendered pixel counts as visible if it lies at most this far behind the
    observed depth (used for the visibility score; the ``visibility`` policy sets its own)."""
    init_noise_deg: float = 0.0
    """Rotation perturbation of every (re)initialisation, degrees (robustness studies)."""
    init_noise_mm: float = 0.0
    """Translation perturbation of every (re)initialisation, millimetres."""
    seed: int = 0
    """Seed for segment sampling and init noise."""
    render_faces: int | None = 2000
    """Triangles per object mesh for mask rendering (a quadric-decimated copy); None renders
    the full mesh. Silhouette pixels that differ from the full mesh's, over the 21 YCB-V
    objects at 6 random poses 0.9 m away (``benchmarks/mask_faces.py``): 2,000 faces median
    0.49 %, max 2.6 %; 4,000 faces (the default before) 0.23 %, max 1.2 %. Drawing costs about
    a millisecond per object less at 2,000 (the render stage is the loop's largest after the
    update at five objects)."""
    mask_scale: int = 1
    """Render the propagated masks at 1/N of the depth image's width and height and upsample
    them (nearest) to full size: N = 2 draws a quarter of the pixels (the render stage is
    the loop's largest after the update). 1 = full resolution."""
    history_arrays: bool = False
    """Keep segments and images in the returned history too (the tracer always sees them);
    off keeps a long sequence's history small."""

    def __post_init__(self):
        if not isinstance(self.mask_scale, int) or self.mask_scale < 1:
            raise ValueError(f"mask_scale must be an integer >= 1, got {self.mask_scale!r}")
        check_seed(self.seed)
