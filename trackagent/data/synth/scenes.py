"""Synthetic YCB-V-like scenes: objects resting on a table along a hand-held camera orbit,
written to disk (``generate_synth``) or rendered in memory (``synth_scene_frames``)."""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import asdict, replace
from pathlib import Path

import numpy as np

from trackagent.data.bop import SceneFrame
from trackagent.data.objects import YCBV_IDS, ycbv_test_scenes
from trackagent.data.synth.background import make_background
from trackagent.data.synth.camera import (
    k_matrix,
    pick_keyframes,
    camera_path,
    scale_intrinsics,
)
from trackagent.data.synth.config import Progress, SynthConfig
from trackagent.data.synth.frames import (
    FrameRenderer,
    RenderJob,
    rendered_frames,
    ScenePlan,
)
from trackagent.data.synth.layout import footprint_hull, hull_vertices, object_layout
from trackagent.data.synth.manifest import scene_status
from trackagent.data.synth.writer import SceneSpec, write_scenes
from trackagent.geometry import invert_transform, transform_points

__all__ = ["generate_synth", "synth_scene_status", "synth_scene_frames", "with_camera_motion"]


def _scene_objects(cfg: SynthConfig, scene_id: int, rng: np.random.Generator) -> list[int]:
    if cfg.split == "test":
        return list(ycbv_test_scenes()[scene_id]["obj_ids"])
    n = int(rng.integers(cfg.train_objects[0], cfg.train_objects[1] + 1))
    return sorted(int(i) for i in rng.choice(YCBV_IDS, size=min(n, len(YCBV_IDS)), replace=False))


def synth_plan(cfg: SynthConfig, scene_id: int) -> ScenePlan:
    """Layout, camera path, background and keyframes of one synthetic scene."""
    split_code = 0 if cfg.split == "test" else 1
    s_layout, s_path, s_bg, s_noise, s_keys = np.random.SeedSequence([cfg.seed, split_code, scene_id]).spawn(5)
    rng = np.random.default_rng(s_layout)
    objects = object_layout(rng, _scene_objects(cfg, scene_id, rng), cfg.background.margin_m)
    world_pts = [transform_points(T, hull_vertices(oid)) for oid, T in objects]
    allpts = np.concatenate(world_pts)
    cams = camera_path(np.random.default_rng(s_path), cfg.frames, 0.5 * (allpts.min(0) + allpts.max(0)), cfg)
    cam_xy = np.stack([invert_transform(T)[:2, 3] for T in cams])
    parts = make_background(np.random.default_rng(s_bg), cfg.background,
                        [footprint_hull(p[:, :2]) for p in world_pts], cam_xy)
    K = scale_intrinsics(k_matrix(cfg.intrinsics), cfg.intrinsics_size, (cfg.width, cfg.height))
    im_ids = list(range(1, cfg.frames + 1))
    jobs = [RenderJob(im, K, T, tuple((oid, T @ P) for oid, P in objects)) for im, T in zip(im_ids, cams)]
    keyframes = pick_keyframes(np.random.default_rng(s_keys), im_ids, cfg.keyframe_gap)
    return ScenePlan(scene_id, jobs, parts, keyframes, [oid for oid, _ in objects], s_noise)


def _synth_specs(cfg: SynthConfig) -> list[SceneSpec]:
    return [SceneSpec(sid, (synth_plan, (cfg, sid)), cfg.frames) for sid in cfg.scenes]


def generate_synth(root: str | Path, cfg: SynthConfig | None = None, progress: Progress | None = None,
                   workers: int | None = None) -> list[int]:
    """Generate a synthetic YCB-V-like split: ROOT/<split>/<scene:06d>/ (BOP) and ROOT/models.

    Scene by scene: a scene already complete with this config (``synth_scene_status`` "done")
    is kept, any other is (re)rendered and recorded in ROOT/<split>/synth_config.json as soon
    as it is in place, so an interrupted call resumes when called again.
    ``progress(done_frames, total_frames)`` is called as frames complete (frames still to
    render). ``workers``: processes rendering scenes in parallel (None = one per core for
    bigger jobs; the output does not depend on it). Returns the config's scene ids.
    """
    cfg = (cfg or SynthConfig()).resolved()
    return write_scenes(Path(root), cfg.split, "synth", asdict(cfg), _synth_specs(cfg), (cfg.width, cfg.height),
                         cfg.noise_model if cfg.noise else None, progress, workers)


def synth_scene_status(root: str | Path, cfg: SynthConfig | None = None) -> dict[int, str]:
    """Per scene id of ``cfg`` and of every scene folder already in ROOT/<split>: "done"
    (complete, made with this config), "missing" (absent, or left unfinished by an interrupted
    generation) or "different" (made with other settings, or not by this generator)."""
    cfg = (cfg or SynthConfig()).resolved()
    split_dir = Path(root) / cfg.split
    present = {int(d.name) for d in split_dir.glob("[0-9]*") if d.is_dir() and d.name.isdigit()}
    ids = sorted(set(cfg.scenes) | present)
    return scene_status(split_dir, "synth", asdict(cfg), {sid: {} for sid in ids})


def with_camera_motion(plan: ScenePlan, world_from_cam: np.ndarray) -> ScenePlan:
    """The plan re-shot along a real camera trajectory: the relative motion of
    ``world_from_cam`` (n, 4, 4) (e.g. a YCB-V training video's path) replaces the synthetic
    path, starting from the plan's first camera. Frames beyond the path's length are dropped."""
    base = invert_transform(plan.jobs[0].cam_from_world)  # world_from_cam0 of the plan
    rel0 = invert_transform(world_from_cam[0])
    world_from_model = [(oid, base @ T) for oid, T in plan.jobs[0].objects]
    jobs = []
    for job, w_from_c in zip(plan.jobs, world_from_cam):
        cam_from_world = invert_transform(base @ rel0 @ w_from_c)
        jobs.append(RenderJob(job.im_id, job.K, cam_from_world,
                         tuple((oid, cam_from_world @ P) for oid, P in world_from_model)))
    return replace(plan, jobs=jobs, keyframes=None)


def synth_scene_frames(cfg: SynthConfig, scene_id: int,
                       world_from_cam: np.ndarray | None = None) -> tuple[list[int], Iterator[SceneFrame]]:
    """One synthetic scene rendered in memory (nothing written): its object ids and an
    iterator of its noisy ``SceneFrame`` s. ``world_from_cam`` (n, 4, 4) replaces the
    synthetic camera path by a real one's motion (``with_camera_motion``)."""
    plan = synth_plan(cfg, scene_id)
    if world_from_cam is not None:
        plan = with_camera_motion(plan, world_from_cam)

    def frames() -> Iterator[SceneFrame]:
        fr = FrameRenderer(cfg.width, cfg.height)
        try:
            yield from rendered_frames(fr, plan, cfg.noise_model if cfg.noise else None, lambda: None)
        finally:
            fr.close()

    return list(plan.obj_ids), frames()
