"""The YCB-V "replica": real annotated poses and cameras (``test_gt`` scenes) re-rendered with
a support plane fitted under the objects, clutter and the sensor model."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import asdict
from pathlib import Path

import numpy as np

from trackagent.data.bop import BopError, BopScene
from trackagent.data.synth.background import make_background, Part
from trackagent.data.synth.camera import scale_intrinsics
from trackagent.data.synth.config import Progress, ReplicaConfig
from trackagent.data.synth.frames import RenderJob, ScenePlan
from trackagent.data.synth.layout import footprint_hull, hull_vertices, fit_support_plane
from trackagent.data.synth.manifest import scene_status
from trackagent.data.synth.writer import SceneSpec, write_scenes
from trackagent.geometry import invert_transform, transform_points

__all__ = ["make_replica", "replica_scene_status"]


def _replica_ids(src: BopScene, cfg: ReplicaConfig) -> list[int]:
    if cfg.frames == "keyframes":
        if not src.keyframes:
            raise BopError(f"{src.path} has no keyframes.json; pass frames='all' (--frames all)")
        ids = list(src.keyframes)
    else:
        ids = list(src.im_ids)
        lacking = sorted(set(src.gt_im_ids()) - set(ids))
        if lacking:  # rendering only the images with a camera would drop these without a word
            raise BopError(f"{src.path / 'scene_gt.json'} has poses of image(s) {lacking[:8]} that "
                           f"{src.path / 'scene_camera.json'} lacks; the replica renders every annotated image: "
                           "add their cameras, or remove them from scene_gt.json")
    return ids[: cfg.max_frames] if cfg.max_frames else ids


def _up_hint(centre: np.ndarray, cam_pos: np.ndarray) -> np.ndarray:
    """World +-z when the cameras look down on the objects from that side (within 70 deg),
    else the mean direction to the cameras."""
    to_cam = cam_pos.mean(0) - centre
    to_cam /= np.linalg.norm(to_cam) + 1e-12
    if abs(to_cam[2]) >= np.cos(np.deg2rad(70.0)):
        return np.array([0.0, 0.0, np.sign(to_cam[2])])
    return to_cam


def _replica_plan(src: BopScene, ids: list[int], cfg: ReplicaConfig) -> ScenePlan:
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
                transform_points(world_from_cam @ a.cam_from_model, hull_vertices(a.obj_id)))
    if not per_obj:
        raise BopError(f"{src.path / 'scene_gt.json'} has no object poses for the selected frames")
    pts = [np.concatenate(v) for v in per_obj.values()]
    cam_pos = np.stack([invert_transform(c.cam_from_world)[:3, 3] for c in cams.values()])
    world_from_table = fit_support_plane(pts, _up_hint(np.concatenate(pts).mean(0), cam_pos))
    table_from_world = invert_transform(world_from_table)
    footprints = [footprint_hull(transform_points(table_from_world, p)[:, :2]) for p in pts]
    cam_xy = transform_points(table_from_world, cam_pos)[:, :2]
    ss_bg, ss_noise = np.random.SeedSequence([cfg.seed, 2, src.scene_id]).spawn(2)
    parts = [Part(p.key, world_from_table @ p.world_from_part, p.occluder)
             for p in make_background(np.random.default_rng(ss_bg), cfg.background, footprints, cam_xy)]
    jobs = [RenderJob(im, scale_intrinsics(cams[im].K, cfg.source_size, cfg.size), cams[im].cam_from_world,
                 tuple((a.obj_id, a.cam_from_model) for a in src.gt(im))) for im in ids]
    keyframes = sorted(set(src.keyframes or []) & set(ids)) or None
    return ScenePlan(src.scene_id, jobs, parts, keyframes, sorted(per_obj), ss_noise)


def _replica_task_plan(path: str, scene_id: int, ids: list[int], cfg: ReplicaConfig) -> ScenePlan:
    return _replica_plan(BopScene(Path(path), scene_id), ids, cfg)


def _replica_specs(poses_dirs: Sequence[str | Path], cfg: ReplicaConfig) -> list[SceneSpec]:
    specs = []
    for d in map(Path, poses_dirs):
        if not d.name.isdigit():
            raise BopError(f"{d}: the folder name must be the scene id (e.g. 000048)")
        src = BopScene(d, int(d.name))
        ids = _replica_ids(src, cfg)
        specs.append(SceneSpec(src.scene_id, (_replica_task_plan, (str(src.path), src.scene_id, ids, cfg)), len(ids),
                                {"source": str(src.path.resolve()), "frames": len(ids)}))
    return specs


def make_replica(poses_dirs: Sequence[str | Path], out_root: str | Path, cfg: ReplicaConfig | None = None,
                 progress: Progress | None = None, workers: int | None = None) -> list[int]:
    """Render depth + masks for annotated BOP pose folders (e.g. shared ``test_gt/000048``).

    Each folder needs scene_gt.json and scene_camera.json (with cam_R_w2c / cam_t_w2c);
    its name is the scene id. Writes OUT/<split>/<scene:06d>/ with the folder's real
    intrinsics (scaled to the output size) and poses, the keyframe list restricted to the
    rendered frames, OUT/models, and OUT/<split>/synth_config.json. Scene by scene and
    resumable as ``generate_synth``: a scene already made from the same folder with the same
    config is kept. ``progress`` and ``workers`` as there. Returns the scene ids.
    """
    cfg = cfg or ReplicaConfig()
    return write_scenes(Path(out_root), cfg.split, "replica", asdict(cfg), _replica_specs(poses_dirs, cfg), cfg.size,
                         cfg.noise_model if cfg.noise else None, progress, workers)


def replica_scene_status(poses_dirs: Sequence[str | Path], out_root: str | Path,
                         cfg: ReplicaConfig | None = None) -> dict[int, str]:
    """Per scene of ``poses_dirs``: "done", "missing" or "different" in OUT (as
    ``synth_scene_status``)."""
    cfg = cfg or ReplicaConfig()
    specs = _replica_specs(poses_dirs, cfg)
    return scene_status(Path(out_root) / cfg.split, "replica", asdict(cfg), {s.scene_id: s.entry for s in specs})
