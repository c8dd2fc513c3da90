"""Does the observed depth look like the model at its initial pose? The check a live run makes on
its first frame (``trackagent.Tracker``, ``track --source``, ``trackagent node``), and the cheap
per-frame depth-units check after it.

The model is rendered at each initial pose; inside its silhouette the observed depth is compared
with the rendered one: the median ratio observed / rendered and the coverage (the fraction of
silhouette pixels with valid depth). A correct setup gives a ratio near 1 (below 1 where an
occluder stands in front, above where a loose pose shows the background); unit mistakes are
factors of 10 or 1000 (0.1 mm BOP depth read as mm; metres read as mm), so ``RATIO_RANGE`` is
wide on purpose. Low coverage at a pose that projects into the image means the depth has no
return where the object should be: a wrong pose, wrong intrinsics or a transposed image.
"""

from __future__ import annotations

import collections
from dataclasses import dataclass

import numpy as np

from trackagent.data.sources.checks import DEPTH_RANGE_M

__all__ = ["RATIO_RANGE", "MIN_COVERAGE", "MIN_PIXELS", "DepthAgreement", "depth_agreement", "diagnose",
           "frame_depth_median", "check_frame_depth", "DEPTH_JUMP", "DepthJumps"]

RATIO_RANGE = (0.4, 2.5)
"""Median observed / rendered depth inside the silhouette outside this: refused."""
MIN_COVERAGE = 0.05
"""Fewer silhouette pixels than this fraction with valid depth: refused."""
MIN_PIXELS = 50
"""Silhouettes smaller than this many pixels are not judged (too few to say)."""


@dataclass(frozen=True)
class DepthAgreement:
    """One object's observed against rendered depth at its initial pose."""

    pixels: int
    """Pixels of the rendered silhouette."""
    coverage: float
    """Fraction of them with valid observed depth (NaN: no silhouette)."""
    ratio: float
    """Median observed / rendered depth over those (NaN: none)."""


def depth_agreement(rendered: np.ndarray, instance: np.ndarray, index: int, observed: np.ndarray) -> DepthAgreement:
    """The agreement of instance ``index`` of a render (``RenderOutput`` depth and instance
    images, metres) with the ``observed`` depth (metres, 0 = none), all the same (H, W)."""
    sil = (instance == index) & (rendered > 0)
    n = int(sil.sum())
    if not n:
        return DepthAgreement(0, float("nan"), float("nan"))
    obs = observed[sil]
    ok = obs > 0
    ratio = float(np.median(obs[ok] / rendered[sil][ok])) if ok.any() else float("nan")
    return DepthAgreement(n, float(ok.sum()) / n, ratio)


def diagnose(obj_id: int, a: DepthAgreement) -> str | None:
    """The one line that names the likely cause, or None when the agreement is plausible."""
    if a.pixels < MIN_PIXELS:
        return None
    if a.coverage < MIN_COVERAGE:
        return (f"object {obj_id} at its initial pose: only {100 * a.coverage:.0f} % of the {a.pixels} pixels of its "
                "rendered silhouette have depth: check the initial pose, the intrinsics (fx, fy, cx, cy of this "
                "image size) and that the depth image is not transposed")
    lo, hi = RATIO_RANGE
    if not lo <= a.ratio <= hi:
        return (f"object {obj_id} at its initial pose: the observed depth inside its rendered silhouette is "
                f"{a.ratio:.3g}x the rendered depth (median over {a.pixels} pixels; expected {lo:g}-{hi:g}): "
                "check the depth scale (--depth-scale, mm per unit: 0.1 for BOP's 0.1 mm, 1000 for metres), "
                "the mesh units (--model-units) and the initial pose's translation (metres)")
    return None


def frame_depth_median(depth: np.ndarray, stride: int = 8) -> float:
    """The median valid depth (metres) of every ``stride``-th pixel in each direction (NaN: none)."""
    d = depth[::stride, ::stride]
    d = d[d > 0]
    return float(np.median(d)) if d.size else float("nan")


def check_frame_depth(depth: np.ndarray, index: int) -> str | None:
    """A message when frame ``index`` 's median depth (subsampled) leaves ``DEPTH_RANGE_M``."""
    med = frame_depth_median(depth)
    lo, hi = DEPTH_RANGE_M
    if med == med and not lo <= med <= hi:
        return (f"frame {index}: the median depth is {med:.4g} m after scaling (expected {lo:g}-{hi:g} m): "
                "the depth units changed, or the first frames had no depth to check them on "
                "(--depth-scale is mm per unit)")
    return None


DEPTH_JUMP = 3.0
"""A recorded frame whose median depth differs from the running median of the frames before it
by more than this factor is refused (``DepthJumps``): unit mistakes of 10 or 1000 (0.1 mm read as
mm, metres read as mm) are caught. Measured on 2026-12-24 (``frame_depth_median`` against the
median of up to 9 frames before): at most 1.52 on the replica 48-53 keyframes, 1.04 on
real_dev, 1.03 on ycbv-synth 48."""


class DepthJumps:
    """The per-frame depth-units check of a recorded sequence: each frame's median depth
    (``frame_depth_median``) against the median of the ``window`` frames before it. A
    scene_camera.json whose depth_scale is wrong for one image (or a PNG written in other units)
    passes the first frame's check and the range check, but jumps by its factor here."""

    def __init__(self, window: int = 9, factor: float = DEPTH_JUMP):
        self.factor = factor
        self.recent: collections.deque[float] = collections.deque(maxlen=window)

    def check(self, depth: np.ndarray, where: str) -> str | None:
        """A message when the frame at ``where`` (e.g. "scene 48 image 45") jumps; None otherwise."""
        med = frame_depth_median(depth)
        if med != med:  # no valid depth: nothing to compare
            return None
        if self.recent:
            ref = float(np.median(self.recent))
            ratio = med / ref
            if not 1 / self.factor <= ratio <= self.factor:
                return (f"{where}: the median depth is {med:.4g} m, {ratio:.3g} x the {ref:.4g} m of the frames before "
                        "it: the depth units changed (its depth_scale in scene_camera.json, or its image written in "
                        "other units)")
        self.recent.append(med)
        return None
