"""A scene as a render plan (``ScenePlan`` of per-frame ``RenderJob``s) and the renderer that turns
it into noisy ``SceneFrame``s with masks and visib_fract."""

from __future__ import annotations

from collections.abc import Callable, Hashable, Iterator, Sequence
from dataclasses import dataclass, replace

import numpy as np

from trackagent.data.bop import SceneFrame
from trackagent.data.frame import CameraInfo, ObjectAnnotation
from trackagent.data.objects import decimated_mesh, ycbv_object
from trackagent.data.synth.background import Part, unit_meshes
from trackagent.data.synth.config import DEPTH_SCALE
from trackagent.data.synth.noise import NoiseConfig, apply_depth_noise
from trackagent.geometry import transform_points
from trackagent.render import Renderer


@dataclass(frozen=True, eq=False)
class RenderJob:
    """One frame to render: GT objects are (obj_id, cam_from_model (4, 4)) in GT order."""

    im_id: int
    K: np.ndarray
    cam_from_world: np.ndarray
    objects: tuple[tuple[int, np.ndarray], ...]


@dataclass(frozen=True, eq=False)
class ScenePlan:
    """Everything needed to render one scene; ``noise_seed`` spawns one stream per image."""

    scene_id: int
    jobs: list[RenderJob]
    parts: list[Part]
    keyframes: list[int] | None
    obj_ids: list[int]
    noise_seed: np.random.SeedSequence


def _count_mesh(obj_id: int, faces: int = 2000) -> tuple[np.ndarray, np.ndarray]:
    """A decimated copy of a YCB-V mesh, used only to count the pixels of the unoccluded
    silhouette for visib_fract (the decimated silhouette covers ~1 % fewer pixels)."""
    return decimated_mesh(ycbv_object(obj_id), faces)


def _aabb_corners(vertices: np.ndarray) -> np.ndarray:
    """(8, 3) corners of the axis-aligned box of (V, 3) vertices."""
    lo, hi = vertices.min(0), vertices.max(0)
    return np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])


class FrameRenderer:
    """Renders GT objects + background parts into clean-depth ``SceneFrame``s."""

    def __init__(self, width: int, height: int):

        self.renderer = Renderer(width, height)
        self.size = (width, height)
        self.corners: dict[Hashable, np.ndarray] = {}
        for key, (v, f) in unit_meshes().items():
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

    def frame(self, job: RenderJob, parts: Sequence[Part]) -> tuple[SceneFrame, np.ndarray]:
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


def rendered_frames(fr: FrameRenderer, plan: ScenePlan, noise: NoiseConfig | None,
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
