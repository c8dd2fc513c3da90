"""Synthetic YCB-V-like datasets and the YCB-V "replica", written in BOP format.

* ``generate_synth``: YCB-V objects resting stably on a table (world frame: table top is
  z = 0, z up), background clutter, a smooth hand-held camera orbit at 30 fps, a
  Primesense / Kinect-v1 depth-noise model, GT poses, visible masks, visib_fract and a
  YCB-V-like keyframe list (gaps of 3-9 frames). Deterministic given the seed.
* ``make_replica``: the same rendering for real annotated poses (YCB-V ``test_gt`` scenes:
  real intrinsics, object layouts and camera motion) with a support plane fitted under
  the objects.
* ``apply_depth_noise``: the sensor model on its own.

Everything is metres / radians internally; BOP's millimetres only appear in ``bop``.
"""

from __future__ import annotations

import functools
import json
import logging
import os
from collections.abc import Callable, Hashable, Iterator, Sequence
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

import numpy as np
from scipy import ndimage, special
from scipy.spatial import ConvexHull

from .bop import BopError, BopScene, CameraInfo, ObjectAnnotation, SceneFrame, write_models_info, write_scene
from .geometry import invert_transform, make_transform, transform_points
from .objects import YCBV_IDS, decimated_mesh, ycbv_object, ycbv_test_scenes

__all__ = [
    "NoiseConfig",
    "BackgroundConfig",
    "SynthConfig",
    "ReplicaConfig",
    "apply_depth_noise",
    "camera_path",
    "fit_support_plane",
    "scale_intrinsics",
    "synth_scene_frames",
    "with_camera_motion",
    "read_tum_path",
    "generate_synth",
    "make_replica",
    "MANIFEST_NAME",
]

log = logging.getLogger("trackagent")

Progress = Callable[[int, int], None]
MANIFEST_NAME = "synth_config.json"
"""Marker written to ROOT/<split>/ after generation: the resolved config of every scene."""
DEPTH_SCALE = 0.1
"""Millimetres per depth-PNG unit of the written scenes (as YCB-V)."""
YCBV_K = (1066.778, 1067.487, 312.9869, 241.3109)
"""YCB-V test intrinsics (fx, fy, cx, cy) at 640x480, pixels."""
_TEST_SCENES = tuple(range(48, 60))
_TRAIN_SCENES = tuple(range(1, 21))


# =========================================================================================
# Configs


@dataclass(frozen=True)
class NoiseConfig:
    """Depth-sensor model of a Primesense / Kinect-v1 camera (YCB-V: Asus Xtion).

    Defaults follow Nguyen et al. 2012 (axial/lateral noise), Khoshelham & Elberink 2012
    (disparity geometry and quantisation) and are calibrated on the real YCB-V statistics
    in ``shared/data/ycbv/README.md`` (edge-band and interior dropout rates).
    """

    axial_sigma_m: float = 0.0012
    """Constant term of the axial noise sigma_z, metres."""
    axial_sigma_quad_m: float = 0.0019
    """Quadratic term: sigma_z += this * (z / 1 m - axial_z0_m)^2, metres."""
    axial_z0_m: float = 0.4
    """Depth at which the quadratic term vanishes, metres."""
    angle_sigma_m: float = 0.00005
    """Angle term: sigma_z += this / sqrt(z / 1 m) * theta^2 / (pi/2 - theta)^2, metres
    (theta = angle between surface normal and viewing ray). Nguyen et al. give 0.1 mm;
    half of it matches the README's robust sigma (1.2 mm near, 1.8 mm far) best."""
    baseline_m: float = 0.075
    """Projector-camera baseline, metres (Kinect v1 / Xtion: 7.5 cm)."""
    ir_focal_px: float = 580.0
    """IR camera focal length at 640x480, pixels: disparity d = baseline * f / z."""
    disparity_step_px: float = 0.125
    """Disparity quantisation step, IR pixels (1/8 sub-pixel)."""
    range_m: tuple[float, float] = (0.35, 3.5)
    """Working range (min, max), metres; depth outside becomes 0."""
    edge_jump_rel: float = 0.025
    """A depth discontinuity: a neighbour farther by more than this fraction of z (unitless)."""
    edge_band_px: int = 3
    """Width of the dropout band on the near side of depth discontinuities, pixels."""
    edge_dropout: tuple[tuple[float, float], ...] = ((0.57, 0.18), (0.80, 0.44))
    """(depth m, dropout probability) over the edge band, linear in depth, clamped; with
    the grazing / hole dropouts the band's missing rate matches the README's 34 % / 52 %."""
    lateral_sigma_px: float = 0.8
    """Lateral noise at discontinuities, pixels: edge pixels take the depth of a neighbour
    offset by round(N(0, sigma)) (Nguyen et al.: 0.8 px)."""
    grazing_deg: tuple[float, float] = (75.0, 85.0)
    """Dropout probability ramps 0 -> 1 between these normal-vs-ray angles, degrees."""
    hole_fraction: float = 0.028
    """Fraction of pixels dropped in small blobs (unitless)."""
    blob_px: float = 1.5
    """Correlation length of edge-band dropouts and holes (Gaussian-smoothed field), pixels."""
    pixel_dropout: float = 0.01
    """Fraction of isolated single-pixel dropouts (unitless)."""
    shadows: bool = True
    """Drop pixels the projector cannot see (projector baseline_m to the camera's +x)."""
    shadow_tol_px: float = 0.5
    """Tolerance of the projector visibility test, image pixels."""


@dataclass(frozen=True)
class BackgroundConfig:
    """Table, floor, back wall and clutter around the objects (all rendered, none in GT)."""

    clutter: tuple[int, int] = (2, 5)
    """Number of clutter primitives (boxes / cylinders), inclusive range."""
    clutter_size_m: tuple[float, float] = (0.03, 0.12)
    """Footprint side / diameter of a clutter primitive, metres."""
    clutter_height_m: tuple[float, float] = (0.02, 0.15)
    """Height of a clutter primitive, metres."""
    clutter_ring_m: float = 0.25
    """Clutter lies within this distance beyond the objects' region, metres."""
    table_size_m: tuple[float, float, float, float] = (1.0, 1.8, 0.7, 1.1)
    """Table top length range and width range (min_l, max_l, min_w, max_w), metres."""
    table_height_m: float = 0.74
    """Table top above the floor, metres."""
    wall_prob: float = 0.7
    """Probability of a back wall behind the objects (seen from the cameras)."""
    wall_distance_m: tuple[float, float] = (0.5, 1.2)
    """Distance of the back wall from the objects' centre, metres."""
    margin_m: float = 0.005
    """Minimum gap between footprints on the table, metres."""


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

    @property
    def size(self) -> tuple[int, int]:
        """Output (width, height), pixels."""
        return (self.width or self.source_size[0], self.height or self.source_size[1])


# =========================================================================================
# Depth-sensor model


def _normals_cos(z: np.ndarray, K: np.ndarray) -> np.ndarray:
    """|cos| of the angle between surface normal and viewing ray per pixel, (H, W) float32.

    From the depth gradient (z_u, z_v) in depth per pixel: the back-projected surface has
    normal n ~ (-fx z_u, -fy z_v, z + (u - cx) z_u + (v - cy) z_v) with n . ray = z, so
    cos = z / (|n| |ray|), ray = ((u - cx) / fx, (v - cy) / fy, 1). Each gradient uses the
    one-sided difference with the smaller step, so pixels at a discontinuity get their own
    surface's normal; pixels without a valid neighbour count as facing the camera.
    """
    H, W = z.shape
    big = np.float32(1e9)

    def grad_u(a: np.ndarray) -> np.ndarray:  # along axis 1
        d = np.diff(a, axis=1)
        step = np.where((a[:, 1:] > 0) & (a[:, :-1] > 0), np.abs(d), big)  # big: a pair with a hole
        fwd, bwd = step[:, 1:], step[:, :-1]
        g = np.empty_like(a)
        g[:, 1:-1] = np.where(fwd < bwd, d[:, 1:], d[:, :-1])
        g[:, 1:-1][np.minimum(fwd, bwd) >= big] = 0.0
        g[:, 0] = np.where(step[:, 0] < big, d[:, 0], 0.0)
        g[:, -1] = np.where(step[:, -1] < big, d[:, -1], 0.0)
        return g

    du = np.arange(W, dtype=np.float32)[None, :] - np.float32(K[0, 2])
    dv = np.arange(H, dtype=np.float32)[:, None] - np.float32(K[1, 2])
    fx, fy = np.float32(K[0, 0]), np.float32(K[1, 1])
    zu, zv = grad_u(z), grad_u(np.ascontiguousarray(z.T)).T
    nz = z + du * zu + dv * zv
    ray2 = 1.0 + (du / fx) ** 2 + (dv / fy) ** 2
    norm = np.sqrt(((fx * zu) ** 2 + (fy * zv) ** 2 + nz * nz) * ray2)
    with np.errstate(invalid="ignore", divide="ignore"):
        cos = np.minimum(z / norm, np.float32(1.0))
    return np.where(norm > 0, cos, np.float32(1.0))


def _blob_field(rng: np.random.Generator, shape: tuple[int, int], sigma_px: float) -> np.ndarray:
    """Spatially correlated, close to standard-normal field, (H, W) float32: uniform white
    noise (4x cheaper to draw than normal) smoothed by a Gaussian of ``sigma_px`` (the sum of
    ~4 pi sigma^2 samples is near-normal) and renormalised; thresholding it gives blobs."""
    g = rng.random(shape, dtype=np.float32) - np.float32(0.5)
    if sigma_px > 0:
        g = ndimage.gaussian_filter(g, sigma_px, mode="reflect", truncate=2.0)
        g /= max(float(g.std()), 1e-6)
    return g


def _extremum3(a: np.ndarray, op: np.ufunc) -> np.ndarray:
    """3x3 min/max filter (``op`` = np.minimum / np.maximum), edges replicated; (H, W)."""
    p = np.pad(a, 1, mode="edge")
    r = op(op(p[:, :-2], p[:, 1:-1]), p[:, 2:])
    return op(op(r[:-2], r[1:-1]), r[2:])


def _edge_band(z: np.ndarray, valid: np.ndarray, rel: float, band: int) -> np.ndarray:
    """Chebyshev distance (1..band) to a farther neighbour on the near side of a depth
    discontinuity (empty pixels count as infinitely far); 0 outside the band. (H, W) int8."""
    far = np.where(valid, z, np.float32(np.inf))
    dist = np.zeros(z.shape, np.int8)
    zmax = far
    for r in range(1, band + 1):
        zmax = _extremum3(zmax, np.maximum)
        dist[valid & (dist == 0) & (zmax - z > rel * z)] = r
    return dist


def _projector_shadow(z: np.ndarray, valid: np.ndarray, fx: float, cfg: NoiseConfig) -> np.ndarray:
    """Pixels the projector (at +baseline along camera x) cannot see, (H, W) bool.

    In a rectified pair, pixel u with disparity d maps to projector column q = u - d; it is
    occluded when a pixel to its right reaches the same or a smaller projector column.
    """
    W = z.shape[1]
    with np.errstate(divide="ignore"):
        q = np.where(valid, np.arange(W, dtype=np.float32)[None, :] - cfg.baseline_m * fx / z, np.inf)
    right_min = np.minimum.accumulate(q[:, ::-1], axis=1)[:, ::-1]
    beyond = np.full_like(q, np.inf)
    beyond[:, :-1] = right_min[:, 1:]
    return valid & (q > beyond + cfg.shadow_tol_px)


def apply_depth_noise(depth: np.ndarray, K: np.ndarray, rng: np.random.Generator,
                      cfg: NoiseConfig | None = None, incidence: np.ndarray | None = None) -> np.ndarray:
    """Simulate a Primesense / Kinect-v1 sensor on a clean rendered depth image.

    ``depth`` (H, W) metres (0 = nothing), ``K`` (3, 3) intrinsics of that image,
    ``incidence`` (H, W) optional |cos| of the normal-vs-ray angle (e.g. the renderer's;
    estimated from the depth gradient when None). Returns (H, W) float32 metres with 0
    where the sensor gives no depth. Steps, all vectorised:

    1. lateral noise at discontinuities: edge pixels copy the depth of a neighbour offset
       by round(N(0, 0.8 px)) (Nguyen et al.);
    2. axial noise sigma_z(z, theta) = 1.2 mm + 1.9 mm (z/1 m - 0.4)^2 + a / sqrt(z)
       theta^2 / (pi/2 - theta)^2 (Nguyen, Izadi & Lovell 2012, "Modeling Kinect sensor
       noise for improved 3D reconstruction and tracking"; a = 0.05 mm, half theirs, see
       ``NoiseConfig.angle_sigma_m``), added in disparity space and quantised to 1/8 px of
       disparity d = b f / z, b = 7.5 cm, f = 580 px (Khoshelham & Elberink 2012,
       "Accuracy and resolution of Kinect depth data for indoor mapping applications");
       the Gaussian part is reduced so that Gaussian + quantisation variance equals
       sigma_z^2, since Nguyen et al. measured sigma_z on quantised output;
    3. dropouts: a 3-px band on the near side of depth discontinuities (probability rising
       with depth, spatially correlated), grazing angles (75-85 deg), projector shadows,
       blob holes, single pixels, out-of-range depth.

    Measured on YCB-V replica / synthetic frames against the README's real statistics
    (objects at 0.5-0.65 m | 0.7-0.9 m): missing in the 3-px silhouette band 36 % | 51 %
    (real 34 | 52), interior 5.9 % | 7.5 % (6.4 | 6.7), robust sigma 1.4 | 1.75 mm
    (1.2 | 1.8). About 25 ms per 640x480 frame with ``incidence`` given, 50 ms without.
    """
    cfg = cfg or NoiseConfig()
    z = np.asarray(depth, dtype=np.float32)
    if z.ndim != 2:
        raise ValueError(f"depth must be (H, W), got {z.shape}")
    z = np.where(np.isfinite(z) & (z > 0), z, np.float32(0.0))
    valid = z > 0
    H, W = z.shape

    # Geometry of the clean image.
    if incidence is None:
        cos = _normals_cos(z, K)
    else:
        cos = np.asarray(incidence, dtype=np.float32)
        if cos.shape != z.shape:
            raise ValueError(f"incidence must have the depth's shape {z.shape}, got {cos.shape}")
    dist = _edge_band(z, valid, cfg.edge_jump_rel, cfg.edge_band_px)
    with np.errstate(invalid="ignore"):
        zf = np.where(valid, z, np.float32(np.inf))
        far_side = zf - _extremum3(zf, np.minimum) > cfg.edge_jump_rel * zf
    edge1 = (dist == 1) | far_side

    # 1. Lateral noise: edge pixels sample a neighbour.
    out = z.copy()
    vv, uu = np.nonzero(edge1)
    if len(vv):
        lim = 2
        dv = np.clip(np.rint(rng.normal(0.0, cfg.lateral_sigma_px, len(vv))), -lim, lim).astype(int)
        du = np.clip(np.rint(rng.normal(0.0, cfg.lateral_sigma_px, len(vv))), -lim, lim).astype(int)
        out[vv, uu] = z[np.clip(vv + dv, 0, H - 1), np.clip(uu + du, 0, W - 1)]
    ok = out > 0

    # 2. Axial noise in disparity space + quantisation.
    theta = np.arccos(np.clip(cos, 0.0, 1.0)).clip(0.0, float(np.deg2rad(85.0)))
    zs = np.where(ok, out, np.float32(1.0))
    sigma = (cfg.axial_sigma_m + cfg.axial_sigma_quad_m * (zs - cfg.axial_z0_m) ** 2
             + cfg.angle_sigma_m / np.sqrt(zs) * theta ** 2 / (np.pi / 2 - theta) ** 2)
    bf = cfg.baseline_m * cfg.ir_focal_px
    q_step_z = zs ** 2 * cfg.disparity_step_px / bf
    sigma_g = np.sqrt(np.maximum(sigma ** 2 - q_step_z ** 2 / 12.0, (0.5 * sigma) ** 2))
    disp = bf / zs + rng.standard_normal((H, W), dtype=np.float32) * (sigma_g * bf / zs ** 2)
    if cfg.disparity_step_px > 0:
        disp = np.rint(disp / cfg.disparity_step_px) * cfg.disparity_step_px
    with np.errstate(divide="ignore"):
        noisy = np.where(ok & (disp > 0), bf / disp, np.float32(0.0))

    # 3. Dropouts (decided on the clean geometry).
    # Edge-band and blob holes share one correlated field: a pixel drops where the field
    # falls below the probit of its dropout probability.
    threshold = np.full((H, W), special.ndtri(cfg.hole_fraction) if cfg.hole_fraction > 0 else -np.inf,
                        dtype=np.float32)
    band_px = dist > 0
    if band_px.any():
        zk, pk = np.asarray(cfg.edge_dropout, dtype=np.float64).T
        d = dist[band_px].astype(np.float32)
        weight = 2.0 * (cfg.edge_band_px - d + 0.5) / cfg.edge_band_px  # mean 1 over the band
        p_edge = np.clip(np.interp(z[band_px], zk, pk) * weight, max(cfg.hole_fraction, 1e-6), 1 - 1e-6)
        threshold[band_px] = special.ndtri(p_edge)
    drop = _blob_field(rng, (H, W), cfg.blob_px) < threshold
    g0, g1 = (float(np.cos(np.deg2rad(a))) for a in cfg.grazing_deg)
    p_graze = np.clip((g0 - cos) / max(g0 - g1, 1e-6), 0.0, 1.0)
    drop |= rng.random((H, W), dtype=np.float32) < p_graze
    if cfg.shadows:
        drop |= _projector_shadow(z, valid, float(K[0, 0]), cfg)
    if cfg.pixel_dropout > 0:
        drop |= rng.random((H, W), dtype=np.float32) < cfg.pixel_dropout
    drop |= (noisy < cfg.range_m[0]) | (noisy > cfg.range_m[1])
    noisy[drop] = 0.0
    return noisy


# =========================================================================================
# Geometry helpers: intrinsics, stable poses, footprints, support plane


def scale_intrinsics(K: np.ndarray, src_size: tuple[int, int], dst_size: tuple[int, int]) -> np.ndarray:
    """(3, 3) intrinsics for an image resized from ``src_size`` to ``dst_size`` (w, h)
    pixels, keeping OpenCV's integer pixel centres: c' = (c + 0.5) s - 0.5."""
    sx, sy = dst_size[0] / src_size[0], dst_size[1] / src_size[1]
    K = np.asarray(K, dtype=np.float64)
    out = np.eye(3)
    out[0] = [K[0, 0] * sx, K[0, 1] * sx, (K[0, 2] + 0.5) * sx - 0.5]
    out[1] = [0.0, K[1, 1] * sy, (K[1, 2] + 0.5) * sy - 0.5]
    return out


def _k_matrix(fx_fy_cx_cy: Sequence[float]) -> np.ndarray:
    fx, fy, cx, cy = fx_fy_cx_cy
    return np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])


def _rot_z(angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


@functools.lru_cache(maxsize=64)
def _hull_vertices(obj_id: int) -> np.ndarray:
    """(M, 3) convex-hull vertices of a YCB-V model, metres (cheap stand-in for the mesh)."""
    v = ycbv_object(obj_id).vertices
    return v[ConvexHull(v).vertices]


@functools.lru_cache(maxsize=64)
def _stable_rotations(obj_id: int) -> tuple[np.ndarray, np.ndarray]:
    """Stable resting rotations ``table_from_model`` (P, 3, 3) and their probabilities (P,).

    trimesh's quasi-static analysis on the convex hull snapped to a 3 mm grid (7x faster
    than on the full mesh); the centre of mass is the mesh's when it is watertight, else
    the hull's. Poses below 5 % probability are dropped. The caller re-seats the mesh so
    its lowest vertex touches the table.
    """
    import trimesh

    model = ycbv_object(obj_id)
    mesh = trimesh.Trimesh(model.vertices, model.faces, process=False)
    hull_pts = _hull_vertices(obj_id)
    com = mesh.center_mass if mesh.is_watertight else trimesh.convex.convex_hull(hull_pts).center_mass
    snapped = np.unique(np.round(hull_pts / 0.003), axis=0) * 0.003
    transforms, probs = trimesh.poses.compute_stable_poses(trimesh.convex.convex_hull(snapped), center_mass=com)
    keep = probs >= 0.05
    if not keep.any():
        keep = probs >= probs.max()
    probs = probs[keep] / probs[keep].sum()
    return np.asarray(transforms)[keep, :3, :3], probs


def _footprint(pts_xy: np.ndarray) -> np.ndarray:
    """(M, 2) convex polygon (counter-clockwise) of (N, 2) points."""
    return pts_xy[ConvexHull(pts_xy).vertices]


def _overlap(a: np.ndarray, b: np.ndarray, margin: float) -> bool:
    """Do convex polygons (Na, 2) and (Nb, 2) come closer than ``margin`` (separating axes)?"""
    ca, cb = a.mean(0), b.mean(0)
    reach = np.linalg.norm(a - ca, axis=1).max() + np.linalg.norm(b - cb, axis=1).max() + margin
    if np.sum((ca - cb) ** 2) > reach ** 2:  # bounding circles apart
        return False
    for poly in (a, b):
        e = np.roll(poly, -1, axis=0) - poly
        n = np.stack([e[:, 1], -e[:, 0]], axis=1)
        n /= np.linalg.norm(n, axis=1, keepdims=True) + 1e-12
        pa, pb = a @ n.T, b @ n.T
        if np.any(pa.max(0) + margin < pb.min(0)) or np.any(pb.max(0) + margin < pa.min(0)):
            return False
    return True


def _place(rng: np.random.Generator, footprint: np.ndarray, placed: list[np.ndarray], centre: np.ndarray,
           radius: float, margin: float, inside=None, tries: int = 200, grow: float = 0.0):
    """Rejection-sample a yaw and an xy position for ``footprint`` (M, 2, centred) in a disk
    of ``radius`` metres (growing by ``grow`` every 20 tries) around ``centre``, clear of
    ``placed`` polygons. Returns (yaw, xy, polygon) or None."""
    for k in range(tries):
        r = radius + grow * (k // 20)
        yaw = rng.uniform(-np.pi, np.pi)
        rho, phi = r * np.sqrt(rng.random()), rng.uniform(-np.pi, np.pi)
        xy = centre + rho * np.array([np.cos(phi), np.sin(phi)])
        poly = footprint @ _rot_z(yaw)[:2, :2].T + xy
        if inside is not None and not inside(poly):
            continue
        if not any(_overlap(poly, p, margin) for p in placed):
            return yaw, xy, poly
    return None


def fit_support_plane(pts_per_object: Sequence[np.ndarray], up_hint: np.ndarray,
                      stack_gap_m: float = 0.02, contact_m: float = 0.003) -> np.ndarray:
    """``world_from_table`` (4, 4) of the plane the objects rest on (table z = 0, z up).

    ``pts_per_object``: per object (N_i, 3) world points (e.g. hull vertices); ``up_hint``
    (3,) rough world up. Objects whose lowest point is more than ``stack_gap_m`` above the
    lowest object are treated as stacked and ignored; the plane is fitted (SVD) through the
    contact points (within ``contact_m`` of each object's lowest point) and re-iterated with
    the new normal; a fit tilted > 20 deg from the hint or degenerate keeps the hint.
    """
    hint = np.asarray(up_hint, dtype=np.float64)
    hint /= np.linalg.norm(hint)
    up = hint
    for _ in range(3):
        lows = np.array([(p @ up).min() for p in pts_per_object])
        support = [i for i, h in enumerate(lows) if h <= lows.min() + stack_gap_m]
        contact = np.concatenate([pts_per_object[i][pts_per_object[i] @ up <= lows[i] + contact_m]
                                  for i in support])
        if len(contact) < 3:
            break
        _, s, vt = np.linalg.svd(contact - contact.mean(0), full_matrices=False)
        n = vt[2] * np.sign(vt[2] @ hint)
        if s[1] < 0.1 * s[0] or np.degrees(np.arccos(min(1.0, float(n @ hint)))) > 20:
            break  # collinear contacts or implausible tilt: keep the current normal
        up = n
    lows = np.array([(p @ up).min() for p in pts_per_object])
    height = float(np.median(lows[lows <= lows.min() + stack_gap_m]))
    centre = np.concatenate(pts_per_object).mean(0)
    origin = centre - (centre @ up - height) * up
    x = np.cross([0.0, 1.0, 0.0], up) if abs(up[0]) > 0.9 else np.array([1.0, 0.0, 0.0]) - up[0] * up
    x /= np.linalg.norm(x)
    return make_transform(np.stack([x, np.cross(up, x), up], axis=1), origin)


# =========================================================================================
# Camera path


def _smooth_wave(rng: np.random.Generator, t: np.ndarray, amplitude: float, freq_hz: tuple[float, float],
                 dims: int = 1) -> np.ndarray:
    """Sum of two sinusoids with random phases/frequencies, (len(t), dims)."""
    out = np.zeros((len(t), dims))
    for _ in range(2):
        f = rng.uniform(*freq_hz, size=dims)
        ph = rng.uniform(0, 2 * np.pi, size=dims)
        out += 0.5 * amplitude * np.sin(2 * np.pi * f * t[:, None] + ph)
    return out


def _look_at(pos: np.ndarray, target: np.ndarray, roll: float) -> np.ndarray:
    """``cam_from_world`` (4, 4) of an OpenCV camera at ``pos`` looking at ``target``, z up."""
    z = target - pos
    z /= np.linalg.norm(z)
    x = np.cross(z, [0.0, 0.0, 1.0])
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    c, s = np.cos(roll), np.sin(roll)
    x, y = c * x + s * y, -s * x + c * y
    return invert_transform(make_transform(np.stack([x, y, z], axis=1), pos))


def camera_path(rng: np.random.Generator, n_frames: int, target: np.ndarray, cfg: SynthConfig) -> np.ndarray:
    """A smooth hand-held orbit around ``target`` (3,) in a z-up world: (n, 4, 4) cam_from_world.

    Distance and elevation drift slowly inside the config's ranges, the azimuth advances at
    the scene's orbit speed (+-30 %), the look-at point wobbles by ``lookat_jitter_m``, and
    a small tremor (2 mm, 1-3 Hz) and roll (+-3 deg) imitate a hand-held camera. With the
    defaults: 8-15 cm/s and 8-12 deg/s (10th-90th percentile of scene means).
    """
    t = np.arange(n_frames) / cfg.fps
    d0, d1 = cfg.distance_m
    e0, e1 = np.deg2rad(cfg.elevation_deg)
    r_mid = rng.uniform(d0 + 0.25 * (d1 - d0), d1 - 0.25 * (d1 - d0))
    el_mid = rng.uniform(e0 + 0.2 * (e1 - e0), e1 - 0.2 * (e1 - e0))
    r = np.clip(r_mid + _smooth_wave(rng, t, 0.2 * (d1 - d0), (0.03, 0.1))[:, 0], d0, d1)
    el = np.clip(el_mid + _smooth_wave(rng, t, 0.2 * (e1 - e0), (0.03, 0.1))[:, 0], e0, e1)
    speed = rng.uniform(*cfg.speed_mps) * rng.choice([-1.0, 1.0])
    omega = speed / (r * np.cos(el)) * (1.0 + _smooth_wave(rng, t, 0.3, (0.05, 0.2))[:, 0])
    az = rng.uniform(-np.pi, np.pi) + np.cumsum(omega) / cfg.fps
    pos = target + r[:, None] * np.stack([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)], 1)
    pos += _smooth_wave(rng, t, 0.002, (1.0, 3.0), dims=3)
    look = target + _smooth_wave(rng, t, cfg.lookat_jitter_m, (0.3, 1.0), dims=3)
    roll = _smooth_wave(rng, t, np.deg2rad(3.0), (0.05, 0.3))[:, 0]
    return np.stack([_look_at(pos[i], look[i], roll[i]) for i in range(n_frames)])


def _keyframes(rng: np.random.Generator, im_ids: Sequence[int], gap: tuple[int, int]) -> list[int]:
    """The first id, then ids at random gaps in ``gap`` (inclusive)."""
    out, k = [], 0
    while k < len(im_ids):
        out.append(int(im_ids[k]))
        k += int(rng.integers(gap[0], gap[1] + 1))
    return out


# =========================================================================================
# Scene content: background parts, plans and the frame renderer


@dataclass(frozen=True, eq=False)
class _Part:
    """A background primitive: a unit mesh under an affine ``world_from_part`` (scaled)."""

    key: str
    world_from_part: np.ndarray
    occluder: bool
    """False when it cannot hide an object: support planes seen from above, a wall behind."""


@dataclass(frozen=True, eq=False)
class _Job:
    """One frame to render: GT objects are (obj_id, cam_from_model (4, 4)) in GT order."""

    im_id: int
    K: np.ndarray
    cam_from_world: np.ndarray
    objects: tuple[tuple[int, np.ndarray], ...]


@dataclass(frozen=True, eq=False)
class _ScenePlan:
    """Everything needed to render one scene; ``noise_seed`` spawns one stream per image."""

    scene_id: int
    jobs: list[_Job]
    parts: list[_Part]
    keyframes: list[int] | None
    obj_ids: list[int]
    noise_seed: np.random.SeedSequence


def _unit_meshes() -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """Unit primitives: box and cylinder with base at z = 0 (1 x 1 x 1), quad in z = 0."""
    import trimesh

    box = trimesh.creation.box(extents=(1.0, 1.0, 1.0))
    cyl = trimesh.creation.cylinder(radius=0.5, height=1.0, sections=24)
    quad_v = np.array([[-0.5, -0.5, 0.0], [0.5, -0.5, 0.0], [0.5, 0.5, 0.0], [-0.5, 0.5, 0.0]])
    lift = np.array([0.0, 0.0, 0.5])
    return {
        "prim:box": (np.asarray(box.vertices) + lift, np.asarray(box.faces)),
        "prim:cylinder": (np.asarray(cyl.vertices) + lift, np.asarray(cyl.faces)),
        "prim:quad": (quad_v, np.array([[0, 1, 2], [0, 2, 3]])),
    }


def _count_mesh(obj_id: int, faces: int = 2000) -> tuple[np.ndarray, np.ndarray]:
    """A decimated copy of a YCB-V mesh, used only to count the pixels of the unoccluded
    silhouette for visib_fract (the decimated silhouette covers ~1 % fewer pixels)."""
    return decimated_mesh(ycbv_object(obj_id), faces)


def _affine(R: np.ndarray, t: np.ndarray, scale: Sequence[float]) -> np.ndarray:
    T = make_transform(R, t)
    T[:3, :3] = T[:3, :3] * np.asarray(scale, dtype=np.float64)[None, :]
    return T


def _background(rng: np.random.Generator, cfg: BackgroundConfig, obstacles: list[np.ndarray],
                cam_xy: np.ndarray) -> list[_Part]:
    """Floor, table, clutter and an optional back wall, in the table frame (z up, top z = 0).

    ``obstacles``: footprints (M, 2) of the objects; ``cam_xy`` (N, 2) camera positions
    projected on the table (the wall goes behind the objects, away from every camera).
    """
    pts = np.concatenate(obstacles)
    centre = 0.5 * (pts.min(0) + pts.max(0))
    r_obj = float(np.linalg.norm(pts - centre, axis=1).max())
    floor = _Part("prim:quad", _affine(np.eye(3), [0, 0, -cfg.table_height_m], (20.0, 20.0, 1.0)), False)
    parts: list[_Part] = []

    l0, l1, w0, w1 = cfg.table_size_m
    size = np.maximum([rng.uniform(l0, l1), rng.uniform(w0, w1)], 2 * r_obj + 0.1)
    R_tab = _rot_z(rng.uniform(-np.pi, np.pi))
    slack = np.maximum(size / 2 - r_obj - 0.05, 0.0)
    t_centre = centre + R_tab[:2, :2] @ (rng.uniform(-1, 1, 2) * slack)
    parts.append(_Part("prim:quad", _affine(R_tab, [*t_centre, 0.0], (*size, 1.0)), False))

    def on_table(poly: np.ndarray) -> bool:
        return bool(np.all(np.abs((poly - t_centre) @ R_tab[:2, :2]) < size / 2))

    placed = list(obstacles)
    square = np.array([[-0.5, -0.5], [0.5, -0.5], [0.5, 0.5], [-0.5, 0.5]])
    angles = np.linspace(0, 2 * np.pi, 16, endpoint=False)
    circle = 0.5 * np.stack([np.cos(angles), np.sin(angles)], 1)
    for _ in range(int(rng.integers(cfg.clutter[0], cfg.clutter[1] + 1))):
        is_box = rng.random() < 0.5
        sx, sy = rng.uniform(*cfg.clutter_size_m, size=2)
        sy = sy if is_box else sx
        h = rng.uniform(*cfg.clutter_height_m)
        fp = square * [sx, sy] if is_box else circle * sx
        spot = _place(rng, fp, placed, centre, r_obj + cfg.clutter_ring_m, 2 * cfg.margin_m, inside=on_table)
        if spot is not None:
            yaw, xy, poly = spot
            placed.append(poly)
            parts.append(_Part("prim:box" if is_box else "prim:cylinder",
                               _affine(_rot_z(yaw), [*xy, 0.0], (sx, sy, h)), True))

    toward = cam_xy.mean(0) - centre if len(cam_xy) else np.zeros(2)
    if rng.random() < cfg.wall_prob and np.linalg.norm(toward) > 1e-6:
        a = toward / np.linalg.norm(toward)
        dist = max(rng.uniform(*cfg.wall_distance_m), r_obj + 0.1)
        if np.all((cam_xy - centre) @ a > -dist + 0.3):  # every camera well in front of it
            R = np.stack([[-a[1], a[0], 0.0], [0.0, 0.0, 1.0], [a[0], a[1], 0.0]], axis=1)
            height = 2.5
            origin = [*(centre - dist * a), -cfg.table_height_m + height / 2]
            # Every object is on the cameras' side of the wall plane: it can never hide one.
            parts.append(_Part("prim:quad", _affine(R, origin, (4.0, height, 1.0)), False))
    return parts + [floor]  # drawn last: mostly hidden, so early depth test rejects it


def _aabb_corners(vertices: np.ndarray) -> np.ndarray:
    """(8, 3) corners of the axis-aligned box of (V, 3) vertices."""
    lo, hi = vertices.min(0), vertices.max(0)
    return np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])


class _FrameRenderer:
    """Renders GT objects + background parts into clean-depth ``SceneFrame``s."""

    def __init__(self, width: int, height: int):
        from .render import Renderer

        self.renderer = Renderer(width, height)
        self.size = (width, height)
        self.corners: dict[Hashable, np.ndarray] = {}
        for key, (v, f) in _unit_meshes().items():
            self.renderer.add_mesh(key, v, f)
            self.corners[key] = _aabb_corners(v)

    def close(self) -> None:
        self.renderer.release()

    def _object_key(self, obj_id: int) -> tuple[str, int]:
        key = ("obj", obj_id)
        if key not in self.renderer:
            model = ycbv_object(obj_id)
            self.renderer.add_mesh(key, model.vertices, model.faces)
            self.renderer.add_mesh(("count", obj_id), *_count_mesh(obj_id))
            self.corners[key] = _aabb_corners(model.vertices)
        return key

    def _maybe_occluded(self, K: np.ndarray, poses: list, occluders: list[bool], n_objects: int) -> list[bool]:
        """Conservative per-object test: does an occluder's projected box overlap the
        object's projected box while starting in front of the object's far end?"""
        W, H = self.size
        rects = []
        for key, T in poses:
            c = transform_points(T, self.corners[key])
            if c[:, 2].min() <= 1e-3:  # crosses the camera plane: assume it covers everything
                rects.append((-np.inf, -np.inf, np.inf, np.inf, -np.inf, np.inf))
                continue
            uv = c[:, :2] / c[:, 2:3] * [K[0, 0], K[1, 1]] + [K[0, 2], K[1, 2]]
            rects.append((*uv.min(0), *uv.max(0), c[:, 2].min(), c[:, 2].max()))
        out = []
        for k in range(n_objects):
            a = rects[k]
            inside = a[2] >= -0.5 and a[3] >= -0.5 and a[0] <= W - 0.5 and a[1] <= H - 0.5
            out.append(inside and any(
                occluders[j] and j != k and b[0] <= a[2] and a[0] <= b[2] and b[1] <= a[3] and a[1] <= b[3]
                and b[4] < a[5] for j, b in enumerate(rects)))
        return out

    def frame(self, job: _Job, parts: Sequence[_Part]) -> tuple[SceneFrame, np.ndarray]:
        """Render one frame: depth (exact), visible masks from the instance map, and
        visib_fract = visible / unoccluded pixels (the object rendered alone with a 2k-face
        decimated mesh: about 1 % fewer pixels than the full mesh, so slightly high).
        Also returns the (H, W) incidence image for the sensor model."""
        poses = [(self._object_key(oid), T) for oid, T in job.objects]
        poses += [(p.key, job.cam_from_world @ p.world_from_part) for p in parts]
        occluders = [True] * len(job.objects) + [p.occluder for p in parts]
        out = self.renderer.render(job.K, poses, incidence=True)
        masks = tuple(out.instance == k for k in range(len(job.objects)))
        occluded = self._maybe_occluded(job.K, poses, occluders, len(job.objects))
        todo = [k for k in range(len(job.objects)) if occluded[k]]
        alone = self.renderer.pixel_counts(job.K, [(("count", job.objects[k][0]), job.objects[k][1]) for k in todo])
        full_counts = dict(zip(todo, alone.tolist()))
        gt = []
        for k, (oid, T) in enumerate(job.objects):
            visible = int(masks[k].sum())
            full = max(full_counts.get(k, visible), visible)
            gt.append(ObjectAnnotation(oid, np.asarray(T, dtype=np.float64),
                                       visib_fract=visible / full if full > 0 else 0.0))
        camera = CameraInfo(K=job.K, depth_scale=DEPTH_SCALE, cam_from_world=job.cam_from_world)
        return SceneFrame(im_id=job.im_id, camera=camera, depth=out.depth, gt=tuple(gt),
                          masks_visib=masks), out.incidence


def _rendered_frames(fr: _FrameRenderer, plan: _ScenePlan, noise: NoiseConfig | None,
                     on_frame: Callable[[], None]) -> Iterator[SceneFrame]:
    """Render the plan's frames and apply the sensor model (one random stream per image,
    so a frame's noise does not depend on which other frames are rendered).

    Serial on purpose: llvmpipe already uses every core, and a noise thread beside it was
    measured slower than this loop."""
    for job in plan.jobs:
        frame, incidence = fr.frame(job, plan.parts)
        if noise is not None:
            seq = np.random.SeedSequence(plan.noise_seed.entropy,
                                         spawn_key=(*plan.noise_seed.spawn_key, job.im_id))
            depth = apply_depth_noise(frame.depth, job.K, np.random.default_rng(seq), noise, incidence)
            frame = replace(frame, depth=depth)
        yield frame
        on_frame()


_PlanTask = tuple[Callable[..., "_ScenePlan"], tuple]
"""A picklable recipe for one scene: (top-level plan builder, its arguments)."""


def _render_scenes(tasks: Sequence[_PlanTask], root: Path, split: str, size: tuple[int, int],
                   noise: NoiseConfig | None, tick: Callable[[], None]) -> list[tuple[int, list[int]]]:
    """Build, render and write each task's scene as ROOT/<split>/<scene:06d>/ in this
    process; ``tick()`` after every frame. Returns (scene_id, obj_ids) per scene."""
    out = []
    fr = _FrameRenderer(*size)
    try:
        for build, args in tasks:
            plan = build(*args)
            write_scene(root / split / f"{plan.scene_id:06d}", _rendered_frames(fr, plan, noise, tick),
                        keyframes=plan.keyframes, depth_scale=DEPTH_SCALE)
            out.append((plan.scene_id, plan.obj_ids))
            log.info("scene %d: objects %s, %d frames", plan.scene_id, plan.obj_ids, len(plan.jobs))
    finally:
        fr.close()
    return out


_PROGRESS_QUEUE = None
"""In a worker process: the queue that receives one item per rendered frame."""


def _init_worker(queue) -> None:
    global _PROGRESS_QUEUE
    _PROGRESS_QUEUE = queue


def _scene_worker(task: _PlanTask, root: Path, split: str, size: tuple[int, int],
                  noise: NoiseConfig | None) -> list[tuple[int, list[int]]]:
    """Process-pool entry point: one scene, a queue item per frame for the progress bar."""
    return _render_scenes([task], root, split, size, noise, lambda: _PROGRESS_QUEUE.put(1))


def _render_in_processes(tasks: Sequence[_PlanTask], workers: int, args: tuple,
                         report: Callable[[int], None]) -> list[tuple[int, list[int]]]:
    """Scenes spread over ``workers`` spawned processes (own GL context each); output is
    identical to the serial path because every scene and frame has its own seed."""
    import multiprocessing
    import queue as queue_mod
    from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait

    ctx = multiprocessing.get_context("spawn")
    q = ctx.Queue()

    def drain() -> None:
        n = 0
        while True:
            try:
                n += q.get_nowait()
            except queue_mod.Empty:
                break
        if n:
            report(n)

    pool = ProcessPoolExecutor(max_workers=workers, mp_context=ctx, initializer=_init_worker, initargs=(q,))
    try:
        futures = [pool.submit(_scene_worker, task, *args) for task in tasks]
        pending = set(futures)
        while pending:
            finished, pending = wait(pending, timeout=0.25, return_when=FIRST_COMPLETED)
            drain()
            for f in finished:
                f.result()  # re-raise a worker's error now
        drain()
        return [r for f in futures for r in f.result()]
    except BaseException:
        pool.shutdown(wait=False, cancel_futures=True)
        raise
    finally:
        pool.shutdown(wait=True)
        q.close()


def _auto_workers(workers: int | None, n_scenes: int, total_frames: int) -> int:
    if workers is not None:
        return max(1, min(int(workers), n_scenes))
    if total_frames < 64:  # not worth the process start-up (~2 s)
        return 1
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)
    return max(1, min(cores, n_scenes))


def _write_scenes(root: Path, split: str, tasks: Sequence[_PlanTask], size: tuple[int, int],
                  noise: NoiseConfig | None, total_frames: int, progress: Progress | None,
                  workers: int | None) -> list[int]:
    """Render and write every task's scene and the used models; returns the scene ids."""
    done = 0

    def report(n: int) -> None:
        nonlocal done
        done += n
        if progress is not None:
            progress(done, total_frames)

    report(0)
    n_workers = _auto_workers(workers, len(tasks), total_frames)
    args = (root, split, size, noise)
    results = None
    if n_workers > 1:
        from concurrent.futures.process import BrokenProcessPool

        try:
            results = _render_in_processes(tasks, n_workers, args, report)
            report(total_frames - done)  # frame ticks still in flight in the queue
        except BrokenProcessPool:
            log.warning("the scene worker processes died (a calling script without "
                        "`if __name__ == '__main__':`?); generating in this process instead")
            done = 0
    if results is None:
        results = _render_scenes(tasks, *args, lambda: report(1))
    used = sorted({oid for _, ids in results for oid in ids})
    write_models_info(root / "models", [ycbv_object(i) for i in used])
    return [sid for sid, _ in results]


def _write_manifest(split_dir: Path, kind: str, config: dict, scenes: dict[int, dict]) -> None:
    """Merge per-scene entries into ROOT/<split>/synth_config.json (written last: complete)."""
    path = split_dir / MANIFEST_NAME
    data: dict = {"generator": "trackagent.synth", "scenes": {}}
    if path.is_file():
        try:
            old = json.loads(path.read_text())
            if isinstance(old.get("scenes"), dict):
                data["scenes"] = old["scenes"]
        except (OSError, ValueError, AttributeError):
            log.warning("replacing unreadable %s", path)
    data["kind"], data["config"] = kind, config
    for sid, entry in scenes.items():
        data["scenes"][f"{sid:06d}"] = {"kind": kind, "config": config, **entry}
    data["scenes"] = dict(sorted(data["scenes"].items()))
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(data, indent=1) + "\n")
    tmp.replace(path)


# =========================================================================================
# Synthetic scenes


def _layout(rng: np.random.Generator, obj_ids: Sequence[int], margin: float) -> list[tuple[int, np.ndarray]]:
    """Stable, non-overlapping resting poses on the table: [(obj_id, world_from_model)]."""
    items = []
    for oid in obj_ids:
        rots, probs = _stable_rotations(oid)
        R = rots[rng.choice(len(rots), p=probs)]
        fp = _footprint((_hull_vertices(oid) @ R.T)[:, :2])
        c = 0.5 * (fp.min(0) + fp.max(0))
        items.append((oid, R, fp - c, c))
    items.sort(key=lambda it: -np.ptp(it[2], axis=0).prod())  # largest footprint first
    placed, poses = [], {}
    for oid, R, fp, c in items:
        spot = _place(rng, fp, placed, np.zeros(2), 0.06, margin, tries=600, grow=0.015)
        if spot is None:  # pragma: no cover - the disk grows to 0.5 m
            raise RuntimeError(f"could not place object {oid} without overlap (600 tries)")
        yaw, xy, poly = spot
        Rz = _rot_z(yaw)
        t = np.append(xy, 0.0) - Rz @ np.append(c, 0.0)
        t[2] = -(ycbv_object(oid).vertices @ R[2]).min()  # the lowest vertex touches z = 0
        placed.append(poly)
        poses[oid] = make_transform(Rz @ R, t)
    return [(oid, poses[oid]) for oid in obj_ids]


def _scene_objects(cfg: SynthConfig, scene_id: int, rng: np.random.Generator) -> list[int]:
    if cfg.split == "test":
        return list(ycbv_test_scenes()[scene_id]["obj_ids"])
    n = int(rng.integers(cfg.train_objects[0], cfg.train_objects[1] + 1))
    return sorted(int(i) for i in rng.choice(YCBV_IDS, size=min(n, len(YCBV_IDS)), replace=False))


def _synth_plan(cfg: SynthConfig, scene_id: int) -> _ScenePlan:
    """Layout, camera path, background and keyframes of one synthetic scene."""
    split_code = 0 if cfg.split == "test" else 1
    s_layout, s_path, s_bg, s_noise, s_keys = np.random.SeedSequence([cfg.seed, split_code, scene_id]).spawn(5)
    rng = np.random.default_rng(s_layout)
    objects = _layout(rng, _scene_objects(cfg, scene_id, rng), cfg.background.margin_m)
    world_pts = [transform_points(T, _hull_vertices(oid)) for oid, T in objects]
    allpts = np.concatenate(world_pts)
    cams = camera_path(np.random.default_rng(s_path), cfg.frames, 0.5 * (allpts.min(0) + allpts.max(0)), cfg)
    cam_xy = np.stack([invert_transform(T)[:2, 3] for T in cams])
    parts = _background(np.random.default_rng(s_bg), cfg.background,
                        [_footprint(p[:, :2]) for p in world_pts], cam_xy)
    K = scale_intrinsics(_k_matrix(cfg.intrinsics), cfg.intrinsics_size, (cfg.width, cfg.height))
    im_ids = list(range(1, cfg.frames + 1))
    jobs = [_Job(im, K, T, tuple((oid, T @ P) for oid, P in objects)) for im, T in zip(im_ids, cams)]
    keyframes = _keyframes(np.random.default_rng(s_keys), im_ids, cfg.keyframe_gap)
    return _ScenePlan(scene_id, jobs, parts, keyframes, [oid for oid, _ in objects], s_noise)


def generate_synth(root: str | Path, cfg: SynthConfig | None = None, progress: Progress | None = None,
                   workers: int | None = None) -> list[int]:
    """Generate a synthetic YCB-V-like split: ROOT/<split>/<scene:06d>/ (BOP) and ROOT/models.

    ``progress(done_frames, total_frames)`` is called as frames complete. ``workers``:
    processes rendering scenes in parallel (None = one per core for bigger jobs; the output
    does not depend on it). Returns the scene ids written. The resolved config lands in
    ROOT/<split>/synth_config.json.
    """
    cfg = (cfg or SynthConfig()).resolved()
    root = Path(root)
    tasks = [(_synth_plan, (cfg, sid)) for sid in cfg.scenes]
    written = _write_scenes(root, cfg.split, tasks, (cfg.width, cfg.height), cfg.noise_model if cfg.noise else None,
                            cfg.frames * len(cfg.scenes), progress, workers)
    _write_manifest(root / cfg.split, "synth", asdict(cfg), {sid: {} for sid in written})
    return written


# =========================================================================================
# Replica of annotated scenes


def _replica_ids(src: BopScene, cfg: ReplicaConfig) -> list[int]:
    if cfg.frames == "keyframes":
        if not src.keyframes:
            raise BopError(f"{src.path} has no keyframes.json; pass frames='all' (--frames all)")
        ids = list(src.keyframes)
    else:
        ids = list(src.im_ids)
    return ids[: cfg.max_frames] if cfg.max_frames else ids


def _up_hint(centre: np.ndarray, cam_pos: np.ndarray) -> np.ndarray:
    """World +-z when the cameras look down on the objects from that side (within 70 deg),
    else the mean direction to the cameras."""
    to_cam = cam_pos.mean(0) - centre
    to_cam /= np.linalg.norm(to_cam) + 1e-12
    if abs(to_cam[2]) >= np.cos(np.deg2rad(70.0)):
        return np.array([0.0, 0.0, np.sign(to_cam[2])])
    return to_cam


def _replica_plan(src: BopScene, ids: list[int], cfg: ReplicaConfig) -> _ScenePlan:
    """Real poses and cameras of ``ids``, a table fitted under the objects, clutter."""
    cams = {}
    for im in ids:
        cam = src.camera(im)
        if cam.cam_from_world is None:
            raise BopError(f"{src.path / 'scene_camera.json'} (image {im}) has no cam_R_w2c/cam_t_w2c; "
                           "the replica needs camera-from-world poses to place the table")
        cams[im] = cam
    per_obj: dict[int, list[np.ndarray]] = {}
    for im in ids[:: max(1, len(ids) // 5)][:5]:  # a few frames spread over the selection
        world_from_cam = invert_transform(cams[im].cam_from_world)
        for a in src.gt(im):
            per_obj.setdefault(a.obj_id, []).append(
                transform_points(world_from_cam @ a.cam_from_model, _hull_vertices(a.obj_id)))
    if not per_obj:
        raise BopError(f"{src.path / 'scene_gt.json'} has no object poses for the selected frames")
    pts = [np.concatenate(v) for v in per_obj.values()]
    cam_pos = np.stack([invert_transform(c.cam_from_world)[:3, 3] for c in cams.values()])
    world_from_table = fit_support_plane(pts, _up_hint(np.concatenate(pts).mean(0), cam_pos))
    table_from_world = invert_transform(world_from_table)
    footprints = [_footprint(transform_points(table_from_world, p)[:, :2]) for p in pts]
    cam_xy = transform_points(table_from_world, cam_pos)[:, :2]
    ss_bg, ss_noise = np.random.SeedSequence([cfg.seed, 2, src.scene_id]).spawn(2)
    parts = [_Part(p.key, world_from_table @ p.world_from_part, p.occluder)
             for p in _background(np.random.default_rng(ss_bg), cfg.background, footprints, cam_xy)]
    jobs = [_Job(im, scale_intrinsics(cams[im].K, cfg.source_size, cfg.size), cams[im].cam_from_world,
                 tuple((a.obj_id, a.cam_from_model) for a in src.gt(im))) for im in ids]
    keyframes = sorted(set(src.keyframes or []) & set(ids)) or None
    return _ScenePlan(src.scene_id, jobs, parts, keyframes, sorted(per_obj), ss_noise)


def _replica_task_plan(path: str, scene_id: int, ids: list[int], cfg: ReplicaConfig) -> _ScenePlan:
    return _replica_plan(BopScene(Path(path), scene_id), ids, cfg)


def make_replica(poses_dirs: Sequence[str | Path], out_root: str | Path, cfg: ReplicaConfig | None = None,
                 progress: Progress | None = None, workers: int | None = None) -> list[int]:
    """Render depth + masks for annotated BOP pose folders (e.g. shared ``test_gt/000048``).

    Each folder needs scene_gt.json and scene_camera.json (with cam_R_w2c / cam_t_w2c);
    its name is the scene id. Writes OUT/<split>/<scene:06d>/ with the folder's real
    intrinsics (scaled to the output size) and poses, the keyframe list restricted to the
    rendered frames, OUT/models, and OUT/<split>/synth_config.json. ``progress`` and
    ``workers`` as in ``generate_synth``. Returns the scene ids.
    """
    cfg = cfg or ReplicaConfig()
    out_root = Path(out_root)
    selected = []
    for d in map(Path, poses_dirs):
        if not d.name.isdigit():
            raise BopError(f"{d}: the folder name must be the scene id (e.g. 000048)")
        src = BopScene(d, int(d.name))
        selected.append((src, _replica_ids(src, cfg)))
    tasks = [(_replica_task_plan, (str(src.path), src.scene_id, ids, cfg)) for src, ids in selected]
    written = _write_scenes(out_root, cfg.split, tasks, cfg.size, cfg.noise_model if cfg.noise else None,
                            sum(len(ids) for _, ids in selected), progress, workers)
    entries = {src.scene_id: {"source": str(src.path.resolve()), "frames": len(ids)} for src, ids in selected}
    _write_manifest(out_root / cfg.split, "replica", asdict(cfg), entries)
    return written


# =========================================================================================
# In-memory scenes (training data)


def with_camera_motion(plan: _ScenePlan, world_from_cam: np.ndarray) -> _ScenePlan:
    """The plan re-shot along a real camera trajectory: the relative motion of
    ``world_from_cam`` (n, 4, 4) (e.g. a YCB-V training video's path) replaces the synthetic
    path, starting from the plan's first camera. Frames beyond the path's length are dropped."""
    base = invert_transform(plan.jobs[0].cam_from_world)  # world_from_cam0 of the plan
    rel0 = invert_transform(world_from_cam[0])
    world_from_model = [(oid, base @ T) for oid, T in plan.jobs[0].objects]
    jobs = []
    for job, w_from_c in zip(plan.jobs, world_from_cam):
        cam_from_world = invert_transform(base @ rel0 @ w_from_c)
        jobs.append(_Job(job.im_id, job.K, cam_from_world,
                         tuple((oid, cam_from_world @ P) for oid, P in world_from_model)))
    return replace(plan, jobs=jobs, keyframes=None)


def synth_scene_frames(cfg: SynthConfig, scene_id: int,
                       world_from_cam: np.ndarray | None = None) -> tuple[list[int], Iterator[SceneFrame]]:
    """One synthetic scene rendered in memory (nothing written): its object ids and an
    iterator of its noisy ``SceneFrame`` s. ``world_from_cam`` (n, 4, 4) replaces the
    synthetic camera path by a real one's motion (``with_camera_motion``)."""
    plan = _synth_plan(cfg, scene_id)
    if world_from_cam is not None:
        plan = with_camera_motion(plan, world_from_cam)

    def frames() -> Iterator[SceneFrame]:
        fr = _FrameRenderer(cfg.width, cfg.height)
        try:
            yield from _rendered_frames(fr, plan, cfg.noise_model if cfg.noise else None, lambda: None)
        finally:
            fr.close()

    return list(plan.obj_ids), frames()


def read_tum_path(path: str | Path) -> np.ndarray:
    """A TUM trajectory file (``t tx ty tz qx qy qz qw`` per line, camera-to-world, metres)
    -> (n, 4, 4) world_from_cam. BopError names the file when it cannot be parsed."""
    from scipy.spatial.transform import Rotation

    path = Path(path)
    try:
        rows = np.array([[float(x) for x in ln.split()] for ln in path.read_text().splitlines()
                         if ln.strip() and not ln.startswith("#")])
        if rows.ndim != 2 or rows.shape[1] != 8:
            raise ValueError(f"expected 8 columns, got shape {rows.shape}")
    except (OSError, ValueError) as e:
        raise BopError(f"{path}: not a TUM trajectory (t tx ty tz qx qy qz qw per line): {e}") from None
    out = np.tile(np.eye(4), (len(rows), 1, 1))
    out[:, :3, :3] = Rotation.from_quat(rows[:, 4:8]).as_matrix()
    out[:, :3, 3] = rows[:, 1:4]
    return out
