"""The depth-sensor model: a Primesense / Kinect-v1 camera (YCB-V: Asus Xtion) applied to a
clean rendered depth image (``apply_depth_noise``, configured by ``NoiseConfig``)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import ndimage, special

__all__ = ["NoiseConfig", "NOISE_PRESETS", "apply_depth_noise"]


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
    edge_bleed: tuple[tuple[float, float], ...] = ()
    """(depth m, probability) over the edge band, linear in depth, clamped: a band pixel takes
    the depth of the farther side (background seen inside the silhouette), more often nearer
    the edge (weights 3 : 2 : 1 over a 3-px band). Empty: off (the model before issue 16)."""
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


NOISE_PRESETS: dict[str, NoiseConfig] = {
    "default": NoiseConfig(),
    "v1": NoiseConfig(axial_sigma_m=0.0012, axial_sigma_quad_m=0.0019, edge_bleed=()),
    "real_dev": NoiseConfig(axial_sigma_m=0.0010, axial_sigma_quad_m=0.0050,
                            edge_bleed=((0.57, 0.02), (1.05, 0.5))),
}
"""Named sensor models (``benchmarks/depth_stats.py --noise``): ``default`` = ``NoiseConfig()``;
``v1`` the model before issue 16 (Nguyen et al.'s axial noise, no edge bleed); ``real_dev``
calibrated on real_dev's real Asus Xtion depth (robust sigma 1.27 mm at 0.52-0.60 m and
3.0 mm at 0.92-1.09 m, band outliers 4.8 % | 17 %: docs/results.md, "Noise model vs real depth")."""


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


def _bleed(out: np.ndarray, z: np.ndarray, valid: np.ndarray, dist: np.ndarray, rng: np.random.Generator,
           cfg: NoiseConfig) -> None:
    """``NoiseConfig.edge_bleed``, in place on ``out``: band pixels at distance r (1..band)
    from a discontinuity take the farthest depth within r pixels (0 when that is empty)."""
    band = dist > 0
    if not band.any():
        return
    zk, pk = np.asarray(cfg.edge_bleed, dtype=np.float64).T
    d = dist[band].astype(np.float32)
    weight = (cfg.edge_band_px - d + 1) * 2.0 / (cfg.edge_band_px + 1)  # mean 1 over the band
    hit = np.zeros_like(band)
    hit[band] = rng.random(int(band.sum()), dtype=np.float32) < np.interp(z[band], zk, pk) * weight
    far = np.where(valid, z, np.float32(np.inf))
    for r in range(1, cfg.edge_band_px + 1):
        far = _extremum3(far, np.maximum)
        sel = hit & (dist == r)
        out[sel] = np.where(np.isfinite(far[sel]), far[sel], np.float32(0.0))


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
       by round(N(0, 0.8 px)) (Nguyen et al.); with ``edge_bleed``, band pixels also take the
       farther side's depth (real YCB-V: 5 % | 17 % of the band near | far, see
       ``NOISE_PRESETS``);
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
    if cfg.edge_bleed:
        _bleed(out, z, valid, dist, rng, cfg)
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
