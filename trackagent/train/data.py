"""Training data: observed point pools of synthetic scenes, and trajectory batches.

Each training scene (a randomised layout of YCB-V objects from ``trackagent.data.synth``, along a
synthetic or a real YCB-V training camera path) is rendered once, in memory, with the depth
sensor model. Per frame and object we keep a pool of foreground points (observed pixels of
the object's visible mask) and of background points (observed pixels of a dilated box around
it, outside the mask), plus the ground-truth pose. Trajectory sampling then draws segments
with ~80 % foreground / 20 % background — the outliers the segmentation branch must reject.
Pools are cached as one ``.npz`` per scene, so a resumed training does not re-render.
"""

from __future__ import annotations

import hashlib
import json
import logging
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Callable, Iterable, Sequence

import numpy as np
from scipy import ndimage

from trackagent.data.bop import BopScene, SceneFrame
from trackagent.data.synth import SynthConfig, read_tum_path, synth_scene_frames
from trackagent.data.synth.noise import NoiseConfig
from trackagent.files import atomic_path
from trackagent.geometry import depth_normals, depth_to_points

__all__ = ["PoolConfig", "ScenePools", "build_pools", "frame_pools", "bop_scene_pools", "TrajectorySampler",
           "TEST_SCENES"]

log = logging.getLogger("trackagent")

TEST_SCENES = frozenset(range(48, 60))
"""YCB-V test videos: never used as training scene ids."""


@dataclass(frozen=True)
class PoolConfig:
    """How training scenes are rendered and reduced to point pools."""

    frames: int = 60
    """Frames per scene (30 fps)."""
    fg_points: int = 384
    """Foreground points kept per frame and object."""
    bg_points: int = 128
    """Background points kept per frame and object."""
    bg_margin_px: int = 12
    """Background points come from the mask's bounding box grown by this many pixels."""
    min_points: int = 40
    """Objects with fewer visible observed pixels are not kept for that frame."""
    normals: bool = False
    """Also keep every pool point's normal from the depth image's pixel grid
    (``geometry.depth_normals``): the dense P_{t-1} of ``AgentConfig.dense_prev``."""


@dataclass
class ScenePools:
    """Point pools of one scene: arrays over (frame, object)."""

    scene_id: int
    obj_ids: np.ndarray
    """(O,) object ids."""
    gt: np.ndarray
    """(T, O, 4, 4) cam_from_model, metres."""
    fg: np.ndarray
    """(T, O, F, 3) foreground points, camera frame (rows beyond ``n_fg`` repeat)."""
    bg: np.ndarray
    """(T, O, G, 3) background points (rows beyond ``n_bg`` repeat)."""
    n_fg: np.ndarray
    """(T, O) valid foreground rows (0: object not usable in that frame)."""
    n_bg: np.ndarray
    """(T, O) valid background rows."""
    fg_normals: np.ndarray | None = None
    """(T, O, F, 3) pixel-grid normals of ``fg`` (``PoolConfig.normals``; zero: none there)."""
    bg_normals: np.ndarray | None = None
    """(T, O, G, 3) pixel-grid normals of ``bg``."""

    def save(self, path: Path) -> None:
        normals = {} if self.fg_normals is None else {"fg_normals": self.fg_normals.astype(np.float16),
                                                      "bg_normals": self.bg_normals.astype(np.float16)}
        with atomic_path(path) as tmp:
            np.savez(tmp, scene_id=self.scene_id, obj_ids=self.obj_ids, gt=self.gt, fg=self.fg.astype(np.float32),
                     bg=self.bg.astype(np.float32), n_fg=self.n_fg, n_bg=self.n_bg, **normals)

    @classmethod
    def load(cls, path: Path) -> "ScenePools":
        with np.load(path) as z:
            normals = (z["fg_normals"].astype(np.float32), z["bg_normals"].astype(np.float32)) \
                if "fg_normals" in z.files else (None, None)
            return cls(int(z["scene_id"]), z["obj_ids"], z["gt"], z["fg"], z["bg"], z["n_fg"], z["n_bg"], *normals)


def _pick(rng: np.random.Generator, pts: np.ndarray, n: int) -> tuple[np.ndarray, int]:
    """``n`` rows of ``pts`` (any width; zeros when there are none) and how many are distinct."""
    if len(pts) == 0:
        return np.zeros((n, pts.shape[1] if pts.ndim == 2 else 3)), 0
    idx = rng.choice(len(pts), size=n, replace=len(pts) < n)
    return pts[idx], min(len(pts), n)


def scene_pools(scene_id: int, synth: SynthConfig, cfg: PoolConfig,
                world_from_cam: np.ndarray | None = None) -> ScenePools:
    """Render one training scene and reduce it to point pools."""
    if scene_id in TEST_SCENES:
        raise ValueError(f"scene id {scene_id} is a YCB-V test video id (48-59); never train on those")
    obj_ids, frames = synth_scene_frames(synth, scene_id, world_from_cam)
    rng = np.random.default_rng([synth.seed, scene_id, 17])
    T = synth.frames if world_from_cam is None else min(synth.frames, len(world_from_cam))
    return frame_pools(scene_id, obj_ids, frames, T, cfg, rng)


def frame_pools(scene_id: int, obj_ids: Sequence[int], frames: Iterable[SceneFrame], n_frames: int,
                cfg: PoolConfig, rng: np.random.Generator) -> ScenePools:
    """Reduce ``n_frames`` frames (observed depth, K, GT and visible masks, GT instances in
    ``obj_ids`` order in every frame) to point pools: foreground = observed pixels of the
    visible mask, background = observed pixels of the mask's grown box outside the mask
    dilated by 2 px. Rendered scenes and real BOP folders (``bop_scene_pools``) go through
    this same code, so their segments differ only in the depth."""
    T, O = n_frames, len(obj_ids)
    gt = np.tile(np.eye(4), (T, O, 1, 1))
    fg = np.zeros((T, O, cfg.fg_points, 3), np.float32)
    bg = np.zeros((T, O, cfg.bg_points, 3), np.float32)
    n_fg = np.zeros((T, O), np.int32)
    n_bg = np.zeros((T, O), np.int32)
    nf = np.zeros((T, O, cfg.fg_points, 3), np.float32) if cfg.normals else None
    nb = np.zeros((T, O, cfg.bg_points, 3), np.float32) if cfg.normals else None
    for t, frame in enumerate(frames):
        depth, K = frame.depth, frame.camera.K
        valid = depth > 0
        normals = depth_normals(depth, K) if cfg.normals else None
        if [a.obj_id for a in frame.gt] != list(obj_ids):
            raise ValueError(f"scene {scene_id}, image {frame.im_id}: GT objects {[a.obj_id for a in frame.gt]} "
                             f"differ from the scene's {list(obj_ids)}")
        for o, (ann, mask) in enumerate(zip(frame.gt, frame.masks_visib)):
            gt[t, o] = ann.cam_from_model
            pts = _with_normals(depth, K, mask & valid, normals)
            if len(pts) < cfg.min_points:
                continue
            picked, n_fg[t, o] = _pick(rng, pts, cfg.fg_points)
            fg[t, o] = picked[:, :3]
            if normals is not None:
                nf[t, o] = picked[:, 3:]
            v, u = np.nonzero(mask)
            m = cfg.bg_margin_px
            box = np.zeros_like(mask)
            box[max(v.min() - m, 0):v.max() + m + 1, max(u.min() - m, 0):u.max() + m + 1] = True
            ring = box & ~ndimage.binary_dilation(mask, iterations=2) & valid
            picked, n_bg[t, o] = _pick(rng, _with_normals(depth, K, ring, normals), cfg.bg_points)
            bg[t, o] = picked[:, :3]
            if normals is not None:
                nb[t, o] = picked[:, 3:]
    return ScenePools(scene_id, np.asarray(obj_ids), gt, fg, bg, n_fg, n_bg, nf, nb)


def _with_normals(depth: np.ndarray, K: np.ndarray, mask: np.ndarray, normals: np.ndarray | None) -> np.ndarray:
    """(N, 3) back-projected pixels of ``mask``, or (N, 6) with their rows of ``normals``."""
    pts = depth_to_points(depth, K, mask)
    if normals is None:
        return pts
    keep = mask & np.isfinite(depth) & (depth > 0)  # depth_to_points' pixels, in the same order
    return np.concatenate([pts, normals[keep]], 1)


def bop_scene_pools(scene: BopScene, cfg: PoolConfig, seed: int = 0, max_frames: int | None = None) -> ScenePools:
    """Point pools of a BOP scene with depth and visible masks (e.g. real depth:
    ``../shared/data/ycbv/real_dev``), its first ``max_frames`` images (None: all), reduced
    exactly as a rendered scene's (``frame_pools``)."""
    ids = scene.im_ids[:max_frames] if max_frames else scene.im_ids
    obj_ids = [a.obj_id for a in scene.gt(ids[0])]
    rng = np.random.default_rng([seed, scene.scene_id, 17])
    return frame_pools(scene.scene_id, obj_ids, (scene.scene_frame(i) for i in ids), len(ids), cfg, rng)


def build_pools(cache_dir: str | Path, scene_ids: Sequence[int], synth: SynthConfig, cfg: PoolConfig,
                camera_paths: Sequence[Path] | None = None,
                progress: Callable[[int, int], None] | None = None) -> list[ScenePools]:
    """Pools of ``scene_ids`` (cached in ``cache_dir``; existing files are reused). With
    ``camera_paths`` (TUM files), scene k follows a window of path k mod len(paths)."""
    cache = Path(cache_dir)
    cache.mkdir(parents=True, exist_ok=True)
    out = []
    tag = f"s{synth.seed}_f{synth.frames}_{'real' if camera_paths else 'synth'}{'_n' if cfg.normals else ''}"
    if synth.noise_model != NoiseConfig():  # another sensor model never reuses the default's pools
        tag += "_noise" + hashlib.sha1(json.dumps(asdict(synth.noise_model), sort_keys=True).encode()).hexdigest()[:8]
    for k, sid in enumerate(scene_ids):
        path = cache / f"scene_{sid:06d}_{tag}.npz"
        if path.is_file():
            try:
                out.append(ScenePools.load(path))
                if progress:
                    progress(k + 1, len(scene_ids))
                continue
            except (OSError, ValueError, KeyError):
                log.warning("re-rendering training scene %d: cached pools %s unreadable", sid, path)
        w_from_c = None
        if camera_paths:  # a window of a real path, at a start frame fixed by the scene id
            full = read_tum_path(camera_paths[k % len(camera_paths)])
            start = int(np.random.default_rng([synth.seed, sid]).integers(0, max(len(full) - synth.frames, 1)))
            w_from_c = full[start:start + synth.frames]
        pools = scene_pools(sid, synth, cfg, w_from_c)
        pools.save(path)
        out.append(pools)
        if progress:
            progress(k + 1, len(scene_ids))
    return out


@dataclass
class TrajectoryBatch:
    """B trajectories of L frames: what the trainer needs per frame (numpy, camera frame)."""

    obj_ids: np.ndarray
    """(B,) object ids."""
    gt: np.ndarray
    """(B, L, 4, 4) ground-truth cam_from_model per frame."""
    segments: np.ndarray
    """(B, L, N, 3) sampled observed segments."""
    labels: np.ndarray
    """(B, L, N) bool, True = foreground (object) point."""
    dense: np.ndarray | None = None
    """(B, L, M, 6) a second, denser draw of each frame's segment with pixel-grid normals (the
    dense P_{t-1} of the next frame; ``dense_points`` of the sampler), or None."""


class TrajectorySampler:
    """Draws trajectories of ``length`` frames (stride 1..max_stride) where the object stays
    observable, with segments of ``points`` points, ``fg_fraction`` of them foreground."""

    def __init__(self, pools: Sequence[ScenePools], length: int, points: int, fg_fraction: float = 0.8,
                 max_stride: int = 4, dense_points: int = 0):
        self.pools = list(pools)
        self.length, self.points, self.fg_fraction, self.max_stride = length, points, fg_fraction, max_stride
        self.dense_points = dense_points
        """With > 0, each frame also gets a ``dense`` draw of this many points with normals
        (the pools must hold normals: ``PoolConfig.normals``); it uses its own generator, so
        the segments are the same as without."""
        if dense_points and any(p.fg_normals is None for p in self.pools):
            raise ValueError("dense_points needs pools with normals (PoolConfig(normals=True))")
        self._starts = []  # (scene index, object index, stride, start frame)
        for si, p in enumerate(self.pools):
            ok = p.n_fg > 0
            T = len(ok)
            for o in range(ok.shape[1]):
                for stride in range(1, max_stride + 1):
                    span = (length - 1) * stride
                    for t0 in range(0, T - span):
                        if ok[t0:t0 + span + 1:stride, o].all():
                            self._starts.append((si, o, stride, t0))
        if not self._starts:
            raise ValueError("no trajectory fits the training scenes: render more frames per scene")

    def __len__(self) -> int:
        return len(self._starts)

    def sample(self, rng: np.random.Generator, batch: int) -> TrajectoryBatch:
        picks = [self._starts[i] for i in rng.integers(0, len(self._starts), batch)]
        L, N = self.length, self.points
        n_fg = int(round(self.fg_fraction * N))
        ids, gts = np.zeros(batch, np.int64), np.zeros((batch, L, 4, 4))
        segs, labels = np.zeros((batch, L, N, 3), np.float32), np.zeros((batch, L, N), bool)
        for b, (si, o, stride, t0) in enumerate(picks):
            p = self.pools[si]
            ids[b] = p.obj_ids[o]
            for j in range(L):
                t = t0 + j * stride
                gts[b, j] = p.gt[t, o]
                nb = N - n_fg if p.n_bg[t, o] > 0 else 0
                fi = rng.integers(0, p.n_fg[t, o], N - nb)
                segs[b, j, :N - nb] = p.fg[t, o, fi]
                labels[b, j, :N - nb] = True
                if nb:
                    segs[b, j, N - nb:] = p.bg[t, o, rng.integers(0, p.n_bg[t, o], nb)]
        dense = self._dense(picks, np.random.default_rng(rng.integers(2**63))) if self.dense_points else None
        return TrajectoryBatch(ids, gts, segs, labels, dense)

    def _dense(self, picks, rng: np.random.Generator) -> np.ndarray:
        """(B, L, M, 6) points + normals of every frame of ``picks``, ``fg_fraction`` foreground."""
        L, M = self.length, self.dense_points
        m_fg = int(round(self.fg_fraction * M))
        out = np.zeros((len(picks), L, M, 6), np.float32)
        for b, (si, o, stride, t0) in enumerate(picks):
            p = self.pools[si]
            for j in range(L):
                t = t0 + j * stride
                nb = M - m_fg if p.n_bg[t, o] > 0 else 0
                fi = rng.integers(0, p.n_fg[t, o], M - nb)
                out[b, j, :M - nb, :3], out[b, j, :M - nb, 3:] = p.fg[t, o, fi], p.fg_normals[t, o, fi]
                if nb:
                    bi = rng.integers(0, p.n_bg[t, o], nb)
                    out[b, j, M - nb:, :3], out[b, j, M - nb:, 3:] = p.bg[t, o, bi], p.bg_normals[t, o, bi]
        return out
