"""The learning benchmark: does the agent see rotation, translation, and alignment?

A fixed, held-out set of single-frame alignment samples, rendered like the training scenes
(synthetic YCB-V layouts of scene ids 3001.. that cover all 21 objects, the depth-sensor
model, segments of ~80 % foreground / 20 % background points), each started from the
ground truth perturbed by up to ``rot_deg`` / ``trans_m`` (uniform angle and length, random
axis and direction). For a network it reports:

- per-axis **sign accuracy** of the first step against the expert's residual: rotation on
  components >= 1°, translation on components >= 2 mm (a "stay" action counts as wrong);
- the median rotation (°) and translation (mm) error, and ADD (mm), of the start and after
  ``iterations`` greedy steps (through ``AgentUpdater``, the tracker's code path);
- the same after ``iterations`` steps from the *exact* ground truth: an aligned object must
  stay aligned;
- segmentation: precision / recall, against the true inliers (the segment points from the
  object's visible mask), of the network's segmentation branch and of the robust
  median-distance weights of the state's Gauss-Newton solve, at the start and at the final
  pose.

A **real split** (``build_real_probe_set``) cuts the same samples from a BOP folder with depth
and visible masks (``../shared/data/ycbv/real_dev``: Asus Xtion depth): the same pools
(``train.data.frame_pools``: visible mask = foreground, a ring around it = background), the same
segment sampling and perturbation; only the depth (and which objects, at which distances)
differs. real_dev is for measuring only, never for training.

Symmetric objects are scored against the ground-truth variant closest to the estimate.
"""

from __future__ import annotations

import hashlib
import json
import logging
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import torch

from trackagent.agent.actions import matrix_to_euler
from trackagent.agent.align import ObjectBank, to_normalised
from trackagent.agent.network import AgentNet
from trackagent.agent.updater import AgentUpdater
from trackagent.data.bop import BopDataset
from trackagent.data.objects import YCBV_IDS, ycbv_object
from trackagent.data.synth import SynthConfig
from trackagent.data.synth.scenes import synth_plan
from trackagent.files import atomic_path
from trackagent.geometry import invert_transform, perturb_transform, rotation_angle
from trackagent.score.metrics import add_error
from trackagent.score.stats import proportion_interval
from trackagent.track.updater import UpdateRequest
from trackagent.train.data import PoolConfig, ScenePools, bop_scene_pools, scene_pools

__all__ = ["ProbeConfig", "ProbeSet", "build_probe_set", "build_real_probe_set", "run_probe", "PROBE_SCENE_BASE"]

log = logging.getLogger("trackagent")

PROBE_SCENE_BASE = 3000
"""Probe scenes get ids 3001.. (training: 1001.., validation: 2001.., test 48-59 never)."""


@dataclass(frozen=True)
class ProbeConfig:
    """The held-out probe set."""

    samples: int = 504
    """Samples, balanced over the objects (504 = 24 per YCB-V object)."""
    rot_deg: float = 5.0
    """Start rotation error up to this, degrees (uniform)."""
    trans_m: float = 0.02
    """Start translation error up to this, metres (uniform)."""
    fg_fraction: float = 0.8
    """Foreground share of each segment."""
    scene_frames: int = 12
    """Frames rendered per probe scene."""
    max_scenes: int = 30
    """Probe scenes are added until every object appears, at most this many."""
    rot_min_deg: float = 1.0
    """Rotation components below this are not scored for sign."""
    trans_min_m: float = 0.002
    """Translation components below this are not scored for sign."""
    seed: int = 7

    def to_dict(self) -> dict:
        return asdict(self)


@dataclass
class ProbeSet:
    """Fixed probe samples (camera frame, metres)."""

    obj_ids: np.ndarray
    """(S,) object ids."""
    gt: np.ndarray
    """(S, 4, 4) ground-truth cam_from_model."""
    start: np.ndarray
    """(S, 4, 4) perturbed start poses."""
    segments: np.ndarray
    """(S, N, 3) observed segments (foreground first, then background)."""
    labels: np.ndarray
    """(S, N) bool: the true inliers, True = the point is from the object's visible mask."""

    def save(self, path: Path) -> None:
        with atomic_path(path) as tmp:
            np.savez(tmp, obj_ids=self.obj_ids, gt=self.gt, start=self.start, segments=self.segments,
                     labels=self.labels)

    @classmethod
    def load(cls, path: Path) -> "ProbeSet":
        with np.load(path) as z:
            return cls(z["obj_ids"], z["gt"], z["start"], z["segments"], z["labels"])


def _probe_scene_ids(synth: SynthConfig, objects: tuple[int, ...], max_scenes: int,
                     cover_only: bool = False) -> list[int]:
    """The probe scenes in order until every object in ``objects`` has appeared. ``cover_only``
    (a smoke run's few objects): only the scenes that show an object not seen yet, so that
    ``--probe-samples 3`` renders 2 scenes, not the 9 its first three objects took in order."""
    seen: set[int] = set()
    ids = []
    for k in range(1, max_scenes + 1):
        sid = PROBE_SCENE_BASE + k
        shown = set(int(o) for o in synth_plan(synth, sid).obj_ids)
        if cover_only and not (shown & set(objects)) - seen:
            continue
        ids.append(sid)
        seen |= shown
        if seen >= set(objects):
            break
    return ids


def _config_tag(synth: SynthConfig) -> str:
    """8 hex digits of the rendering config (noise model included): a changed sensor model
    never reuses a cached probe set."""
    return hashlib.sha1(json.dumps(asdict(synth), sort_keys=True, default=str).encode()).hexdigest()[:8]


def build_probe_set(cfg: ProbeConfig, points: int, cache_dir: str | Path | None = None,
                    objects: tuple[int, ...] = YCBV_IDS, synth: SynthConfig | None = None) -> ProbeSet:
    """Render (or load from ``cache_dir``) the probe set with segments of ``points`` points.
    Fewer samples than objects (a smoke run's ``--probe-samples 3``) draw one sample each from
    the first ``cfg.samples`` objects, so only the scenes those objects need are rendered."""
    cover_only = cfg.samples < len(objects)
    objects = tuple(objects)[:max(cfg.samples, 1)]
    synth = synth or SynthConfig(split="train", frames=cfg.scene_frames, seed=cfg.seed)
    path = None
    if cache_dir is not None:
        tag = (f"probe_s{cfg.seed}_n{cfg.samples}_p{points}_r{cfg.rot_deg:g}_t{cfg.trans_m:g}_o{len(objects)}"
               + ("_cover" if cover_only else ""))
        path = Path(cache_dir) / f"{tag}_{synth.width}x{synth.height}_{_config_tag(synth)}.npz"
        if path.is_file():
            try:
                return ProbeSet.load(path)
            except (OSError, ValueError, KeyError):
                log.warning("re-rendering the probe set: %s unreadable", path)
    pools = [scene_pools(sid, synth, PoolConfig(frames=cfg.scene_frames))
             for sid in _probe_scene_ids(synth, objects, cfg.max_scenes, cover_only)]
    ps = _probe_samples(pools, cfg, points, objects)
    if path is not None:
        path.parent.mkdir(parents=True, exist_ok=True)
        ps.save(path)
    return ps


def build_real_probe_set(cfg: ProbeConfig, points: int, root: str | Path, objects: tuple[int, ...] = YCBV_IDS,
                         max_frames: int | None = None) -> ProbeSet:
    """The real split: probe samples of ``points`` points cut from every scene of the BOP
    dataset at ``root`` (depth, ``scene_gt.json``, ``mask_visib``; e.g. real_dev), its first
    ``max_frames`` images per scene (None: all), sampled and perturbed as ``build_probe_set``'s."""
    dataset = BopDataset(root)
    pools = [bop_scene_pools(dataset.scene(sid), PoolConfig(), cfg.seed, max_frames)
             for sid in dataset.scene_ids()]
    return _probe_samples(pools, cfg, points, objects)


def _probe_samples(pools: list[ScenePools], cfg: ProbeConfig, points: int, objects: tuple[int, ...]) -> ProbeSet:
    """``cfg.samples`` samples balanced over the ``objects`` visible in ``pools``: a (frame,
    object) drawn at random, a segment of ~``fg_fraction`` foreground points (all foreground
    where the frame has no background pool), the start = the GT perturbed (uniform angle up
    to ``rot_deg``, length up to ``trans_m``)."""
    rng = np.random.default_rng([cfg.seed, 99])
    slots: dict[int, list[tuple[int, int, int]]] = {}
    for si, p in enumerate(pools):
        for t, o in zip(*np.nonzero(p.n_fg > 0)):
            slots.setdefault(int(p.obj_ids[o]), []).append((si, int(t), int(o)))
    present = [o for o in objects if o in slots]
    if not present:
        raise ValueError("no object is visible in the probe scenes")
    n_fg = int(round(cfg.fg_fraction * points))
    ids, gts, starts, segs, labels = [], [], [], [], []
    for k in range(cfg.samples):
        oid = present[k % len(present)]
        si, t, o = slots[oid][rng.integers(len(slots[oid]))]
        p = pools[si]
        nb = points - n_fg if p.n_bg[t, o] > 0 else 0
        seg = np.concatenate([p.fg[t, o, rng.integers(0, p.n_fg[t, o], points - nb)],
                              p.bg[t, o, rng.integers(0, max(p.n_bg[t, o], 1), nb)]])
        gt = p.gt[t, o]
        ids.append(oid)
        gts.append(gt)
        starts.append(perturb_transform(gt, rng.uniform(0, cfg.rot_deg), rng.uniform(0, cfg.trans_m), rng))
        segs.append(seg)
        labels.append(np.arange(points) < points - nb)
    return ProbeSet(np.array(ids), np.stack(gts), np.stack(starts), np.stack(segs).astype(np.float32),
                    np.stack(labels))


def _residuals(ps: ProbeSet, bank: ObjectBank, poses: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The expert's residual of every sample at ``poses`` (S, 4, 4): (S, 3) rotation (rad,
    Euler about the source centroid) and (S, 3) translation (metres) in the normalised model
    frame."""
    rots, trans = [], []
    for oid, gt, est, seg in zip(ps.obj_ids, ps.gt, poses, ps.segments):
        obj = ycbv_object(int(oid))
        e = bank.get(obj)
        G = e.target_pose(gt, est)
        D = e.norm @ invert_transform(G) @ est @ np.linalg.inv(e.norm)
        c = to_normalised(e.norm, est, seg.astype(np.float64)).mean(0)
        R, t = D[:3, :3], D[:3, 3]
        rots.append(matrix_to_euler(torch.as_tensor(R[None])).numpy()[0])
        trans.append((R @ c + t - c) * obj.diameter / 2.0)
    return np.array(rots), np.array(trans)


def _sign_hits(actions: np.ndarray, rot_res: np.ndarray, trans_res: np.ndarray, cfg: "ProbeConfig"):
    """Per-component sign hits of (S, 6) signed actions on the scored components: (rotation
    hits, rotation mask, translation hits, translation mask), each (S, 3)."""
    rmask = np.abs(rot_res) >= np.deg2rad(cfg.rot_min_deg)
    tmask = np.abs(trans_res) >= cfg.trans_min_m
    return np.sign(actions[:, :3]) == np.sign(rot_res), rmask, np.sign(actions[:, 3:]) == np.sign(trans_res), tmask


def _pose_errors(ps: ProbeSet, poses: np.ndarray, bank: ObjectBank) -> dict:
    rot, tr, add = [], [], []
    for oid, gt, est in zip(ps.obj_ids, ps.gt, poses):
        obj = ycbv_object(int(oid))
        G = bank.get(obj).target_pose(gt, est)
        rot.append(np.rad2deg(rotation_angle(G[:3, :3].T @ est[:3, :3])))
        tr.append(1000 * np.linalg.norm(G[:3, 3] - est[:3, 3]))
        add.append(1000 * add_error(obj.points, est, G))
    return {"rot_deg": float(np.median(rot)), "trans_mm": float(np.median(tr)), "add_mm": float(np.median(add))}


def _run(updater: AgentUpdater, ps: ProbeSet, starts: np.ndarray, chunk: int):
    """Final poses (S, 4, 4), per-iteration signed actions (K, S, 6) and the pose each
    iteration started from (K, S, 4, 4), from ``starts``."""
    finals, actions, begins = [], [], []
    for a in range(0, len(starts), chunk):
        reqs = [UpdateRequest(ycbv_object(int(ps.obj_ids[i])), ps.segments[i].astype(np.float64), None,
                              starts[i], True) for i in range(a, min(a + chunk, len(starts)))]
        for req, res in zip(reqs, updater.update(reqs)):
            finals.append(res.cam_from_model)
            actions.append([it.info["action"] for it in res.iterations])
            begins.append([req.cam_from_model] + [it.cam_from_model for it in res.iterations[:-1]])
    return np.stack(finals), np.array(actions).transpose(1, 0, 2), np.array(begins).transpose(1, 0, 2, 3)


def _inliers(updater: AgentUpdater, ps: ProbeSet, poses: np.ndarray, chunk: int) -> tuple[np.ndarray, np.ndarray]:
    """(S, N) segmentation-branch inliers and (S, N) robust-weight inliers at ``poses``."""
    seg, rob = [], []
    for a in range(0, len(poses), chunk):
        reqs = [UpdateRequest(ycbv_object(int(ps.obj_ids[i])), ps.segments[i].astype(np.float64), None,
                              poses[i], True) for i in range(a, min(a + chunk, len(poses)))]
        s, r = updater.inlier_masks(reqs)
        seg.append(s)
        rob.append(r)
    return np.concatenate(seg), np.concatenate(rob)


def _precision_recall(pred: np.ndarray, truth: np.ndarray) -> tuple[float, float]:
    """Pooled over every point: (precision, recall) of (S, N) predicted against true inliers."""
    hits = float((pred & truth).sum())
    return hits / max(float(pred.sum()), 1.0), hits / max(float(truth.sum()), 1.0)


def _segmentation(updater: AgentUpdater, ps: ProbeSet, poses: np.ndarray, chunk: int, prefix: str) -> dict:
    """Precision / recall of the segmentation branch (``seg``), of the robust median-distance
    weights over all points (``robust``: what ``--tracker gn`` keeps) and of both together
    (``seg_robust``: what the network's own Gauss-Newton state keeps) at ``poses``."""
    seg, rob = _inliers(updater, ps, poses, chunk)
    out = {}
    for name, pred in (("seg", seg), ("robust", rob), ("seg_robust", seg & rob)):
        p, r = _precision_recall(pred, ps.labels)
        out[f"{prefix}{name}_precision"], out[f"{prefix}{name}_recall"] = p, r
    return out


def _ratio(hits: np.ndarray, mask: np.ndarray) -> float:
    return float(hits[mask].mean()) if mask.any() else float("nan")


def _ratio_ci(hits: np.ndarray, mask: np.ndarray) -> list[float]:
    """The 95 % Wilson interval of ``_ratio`` (the samples' axes counted as trials)."""
    return list(proportion_interval(int(hits[mask].sum()), int(mask.sum())))


def run_probe(net: AgentNet, ps: ProbeSet, cfg: ProbeConfig = ProbeConfig(), device: str = "cpu",
              chunk: int = 128) -> dict:
    """The learning-benchmark figures of ``net`` on ``ps`` (see the module docstring).
    ``*_sign_acc`` score the first step; ``*_sign_acc_path`` every step of the 10, against
    the residual where that step started; ``{start,after}_{seg,robust,seg_robust}_{precision,
    recall}`` the inlier choices at the start and the final pose against ``ps.labels``
    (``inlier_share``: the true inliers' share of the points, the precision of keeping all)."""
    was_training = net.training
    updater = AgentUpdater(net, trace_iterations=True, device=device, seed=cfg.seed)
    try:
        final, actions, begins = _run(updater, ps, ps.start, chunk)
        final0, _, _ = _run(updater, ps, ps.gt, chunk)
        seg = {**_segmentation(updater, ps, ps.start, chunk, "start_"),
               **_segmentation(updater, ps, final, chunk, "after_")}
    finally:
        net.train(was_training)
    rh, rm, th, tm = _sign_hits(actions[0], *_residuals(ps, updater.bank, ps.start), cfg)
    path = [_sign_hits(actions[k], *_residuals(ps, updater.bank, begins[k]), cfg) for k in range(len(actions))]
    prh, prm, pth, ptm = (np.concatenate([p[i] for p in path]) for i in range(4))
    start, after, exact = (_pose_errors(ps, p, updater.bank) for p in (ps.start, final, final0))
    out = {
        "rot_sign_acc": _ratio(rh, rm),
        "trans_sign_acc": _ratio(th, tm),
        "rot_sign_acc_ci": _ratio_ci(rh, rm),
        "trans_sign_acc_ci": _ratio_ci(th, tm),
        "rot_sign_acc_axes": [_ratio(rh[:, k], rm[:, k]) for k in range(3)],
        "trans_sign_acc_axes": [_ratio(th[:, k], tm[:, k]) for k in range(3)],
        "rot_sign_acc_path": _ratio(prh, prm),
        "trans_sign_acc_path": _ratio(pth, ptm),
        "samples": int(len(ps.obj_ids)),
        "inlier_share": float(ps.labels.mean()),
        **seg,
    }
    for name, d in (("start", start), ("after", after), ("exact_after", exact)):
        out.update({f"{name}_{k}": v for k, v in d.items()})
    return out
