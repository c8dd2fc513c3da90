"""Cameras: the hand-held orbit of synthetic scenes, keyframe gaps and
real trajectories read from TUM files."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from trackagent.data.bop import BopError
from trackagent.geometry import invert_transform, make_transform, scale_intrinsics

if TYPE_CHECKING:
    from trackagent.data.synth.config import SynthConfig

__all__ = ["scale_intrinsics", "camera_path", "read_tum_path"]


def k_matrix(fx_fy_cx_cy: Sequence[float]) -> np.ndarray:
    fx, fy, cx, cy = fx_fy_cx_cy
    return np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])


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


def pick_keyframes(rng: np.random.Generator, im_ids: Sequence[int], gap: tuple[int, int]) -> list[int]:
    """The first id, then ids at random gaps in ``gap`` (inclusive)."""
    out, k = [], 0
    while k < len(im_ids):
        out.append(int(im_ids[k]))
        k += int(rng.integers(gap[0], gap[1] + 1))
    return out


def read_tum_path(path: str | Path) -> np.ndarray:
    """A TUM trajectory file (``t tx ty tz qx qy qz qw`` per line, camera-to-world, metres)
    -> (n, 4, 4) world_from_cam. BopError names the file when it cannot be parsed."""
    from scipy.spatial.transform import (
        Rotation,  # local: scipy.spatial only where nearest neighbours are needed (start-up cost)
    )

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
