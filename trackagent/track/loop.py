"""The per-frame tracking loop, independent of the pose-update method.

Per frame: decide reinits, render every tracked object under its start pose (one pass, so
occlusion between tracked objects is respected), select each object's observed pixels with
its rendered mask (mask propagation), back-project and sample them, score visibility, then
let the pose updater refine all objects of the frame in one batch, and submit the next
frame's masks at the poses it ended with (rasterised while the frame is scored; used when no
reinit moves a pose before the next frame). The loop returns its history as ``FrameRecord`` s
and streams them to a ``Tracer``.
"""

from __future__ import annotations

import logging
import time
from dataclasses import asdict, replace
from typing import Iterable, Sequence

import numpy as np

from trackagent.data.frame import Frame
from trackagent.data.objects import ObjectModel, decimated_mesh
from trackagent.geometry import (
    depth_points_normals,
    perturb_transform,
    sample_points,
    scale_intrinsics,
)
from trackagent.render import Renderer, RenderOutput
from trackagent.runtime import interruptible
from trackagent.score.metrics import pose_errors_mm
from trackagent.score.quality import STEP_WINDOW, SurfaceIndex, detector_signals, pose_quality, spin_ambiguity
from trackagent.timing import section
from trackagent.track.config import TrackerConfig
from trackagent.track.detector import LossDetector
from trackagent.track.plausibility import depth_agreement
from trackagent.track.policies import AutoTrigger, VisibilityTrigger
from trackagent.track.reinit import GtSource, ReinitPolicy, ReinitSource
from trackagent.track.tracing import (
    FrameRecord,
    NullTracer,
    ObjectFrameRecord,
    SequenceInfo,
    Tracer,
    wants_id_images,
)
from trackagent.track.updater import PoseUpdater, UpdateRequest

__all__ = ["TrackerConfig", "TrackingLoop"]

log = logging.getLogger("trackagent")


def light_record(rec: FrameRecord) -> FrameRecord:
    """The record without its arrays (segments, images)."""
    objs = tuple(replace(o, segment=None, segment_inliers=None, prev_segment=None) for o in rec.objects)
    return replace(rec, objects=objs, rendered_ids=None, visible_ids=None)


def _upsample(image: np.ndarray, s: int, h: int, w: int) -> np.ndarray:
    """Nearest-neighbour upsampling by the integer factor ``s``, cropped to (h, w)."""
    return np.repeat(np.repeat(image, s, axis=0), s, axis=1)[:h, :w]


class _Crop:
    """One object's rendered mask restricted to its pixel box: ``box`` the (rows, cols) slices,
    ``mask`` the (h, w) bool mask inside it (the object has no pixel outside), ``origin`` the
    box's top-left pixel (u0, v0), ``pixels`` the mask's pixel count.

    Measured (2-core Xeon, 640x480, 5 objects, ``bench --profile``): the full-image masks,
    visibility and back-projection took 7 + 14 ms per frame, within the boxes 1 + 5 ms."""

    __slots__ = ("box", "mask", "origin", "pixels")

    def __init__(self, instance: np.ndarray, k: int, box):
        u0, v0, u1, v1 = (int(b) for b in box)
        self.box = (slice(v0, v1), slice(u0, u1))
        self.mask = instance[self.box] == k
        self.origin = (u0, v0)
        self.pixels = int(self.mask.sum())

    def full(self, shape: tuple[int, int], mask: np.ndarray | None = None) -> np.ndarray:
        """(H, W) bool: ``mask`` (default: the rendered mask) placed into a full image."""
        out = np.zeros(shape, dtype=bool)
        out[self.box] = self.mask if mask is None else mask
        return out


class _ObjectState:
    __slots__ = ("pose", "prev_segment", "prev_dense", "since_init", "initialised", "steps", "tracked", "spent", "p_lost")

    def __init__(self):
        self.pose: np.ndarray | None = None
        self.prev_segment: np.ndarray | None = None
        self.prev_dense: np.ndarray | None = None
        """(M, 6) the last segment's points with pixel-grid normals (a dense-P_{t-1} updater only)."""
        self.since_init = 0
        self.initialised = False
        self.steps: list[float] = []
        """The updater's final step sizes since the last reinit (the ``auto`` window)."""
        self.tracked = 0
        """Frames tracked since the first initialisation (a ``+budget:N`` policy's credit)."""
        self.spent = 0
        """Reinits the policy's triggers made (scheduled or lost), against that credit."""
        self.p_lost: list[float] = []
        """The loss detector's probabilities since the last reinit (the ``learned`` window)."""


class _FrameWork:
    """One frame's working values, handed from stage to stage of ``TrackingLoop._track_frame``:
    each stage fills the fields the later ones read."""

    __slots__ = ("frame", "obj_ids", "states", "depth", "reasons", "events", "held", "masks", "vis", "valid",
                 "has_depth", "requests", "req_ids", "segments", "n_points", "dense", "results", "by_id",
                 "start_poses", "prev_segments", "step_avgs", "render_ms", "preprocess_ms", "update_ms")

    def __init__(self, frame: Frame, obj_ids, states: dict[int, _ObjectState]):
        self.frame, self.obj_ids, self.states = frame, obj_ids, states
        self.depth = frame.depth  # float32 metres, 0 = no depth (``Frame`` validated it)
        self.reasons: dict[int, str] = {}
        self.events: dict[int, str] = {}
        self.held: dict[int, str] = {}
        """Triggers that fired without a pose to reinit from (pose held)."""
        self.masks: dict[int, _Crop] = {}
        self.vis: dict = {}
        self.valid: np.ndarray | None = None
        self.has_depth = False
        self.requests: list[UpdateRequest] = []
        self.req_ids: list[int] = []
        self.segments: dict[int, np.ndarray] = {}
        self.n_points: dict[int, int] = {}
        self.dense: dict[int, np.ndarray | None] = {}
        self.results: list = []
        self.by_id: dict = {}
        self.start_poses: dict[int, np.ndarray | None] = {}
        self.prev_segments: dict[int, np.ndarray | None] = {}
        self.step_avgs: dict[int, float | None] = {}
        self.render_ms = self.preprocess_ms = self.update_ms = 0.0


class TrackingLoop:
    """Tracks a set of objects through a sequence of frames with one pose updater."""

    def __init__(self, models: dict[int, ObjectModel], updater: PoseUpdater,
                 policy: ReinitPolicy, source: ReinitSource | None = None,
                 config: TrackerConfig | None = None, renderer=None, detector: LossDetector | None = None):
        if policy.uses_detector and detector is None:
            raise ValueError(f"reinit policy {policy} needs a loss detector (trackagent.track.detector)")
        self.models = models
        self.detector = detector
        """Gives each updated object a probability of being lost (None: no detector)."""
        self._surfaces = SurfaceIndex()
        spin = policy.spin_threshold
        self._spin_scheduled = {oid for oid, m in models.items() if spin > 0 and spin_ambiguity(m) < spin}
        """Objects a ``learned:...,SPIN`` policy reinitialises on its schedule, not by the detector."""
        self.updater = updater
        if isinstance(policy, AutoTrigger) and policy.own_threshold:  # plain auto: the checkpoint's threshold
            own = getattr(updater, "auto_step_max", None)
            policy = replace(policy, step_max=float(own) if own else policy.step_max, own_threshold=False)
        if isinstance(policy, AutoTrigger) and not getattr(updater, "reports_step_size", True):
            # its step part never fires without step sizes: the policy resolved (and recorded) is what acts
            policy = VisibilityTrigger(tau=policy.tau, min_fraction=policy.min_fraction, budget=policy.budget)
        self.policy = policy
        self.source = source or GtSource()
        self.config = config or TrackerConfig()
        fixed = updater.points_per_segment
        if fixed:
            self.config = replace(self.config, points_per_segment=int(fixed))
        self._renderer = renderer
        self._rng = np.random.default_rng(self.config.seed)
        self._dense_points = int(getattr(updater, "dense_prev_points", 0) or 0)
        """Points of the dense P_{t-1} the updater asks for (0: none, nothing computed)."""
        self._dense_rng = np.random.default_rng([self.config.seed, 1])  # the segments' draws stay as without
        self.prefetch_masks = True
        """Submit the next frame's masks at the end of each frame (``_submit_next``); the poses
        are the same either way (``tests/test_tracker.py``)."""
        self._next_pass = None

    def resolved_config(self) -> dict:
        """Everything that determines a run, for saving beside results."""
        return {"tracker": self.updater.name, "reinit": str(self.policy),
                "init": self.source.name, **asdict(self.config),
                "updater": self.updater.config_dict(),
                **({"detector": self.detector.path} if self.detector is not None else {})}

    def _get_renderer(self, width: int, height: int):

        r = self._renderer
        if r is None or (r.width, r.height) != (width, height):
            r = Renderer(width, height)
            faces = self.config.render_faces
            for oid, m in self.models.items():
                r.add_mesh(oid, *(decimated_mesh(m, faces) if faces else (m.vertices, m.faces)))
            self._renderer = r
        return r

    def _init_pose(self, frame: Frame, obj_id: int) -> np.ndarray | None:
        pose = self.source.pose(frame, obj_id)
        if pose is None:
            return None
        c = self.config
        if c.init_noise_deg > 0 or c.init_noise_mm > 0:
            pose = perturb_transform(pose, c.init_noise_deg, c.init_noise_mm / 1000.0, self._rng)
        return pose

    def _step_average(self, st: _ObjectState) -> float | None:
        """Mean of the last ``step_window`` final step sizes (None until the window is full)."""
        n = self.policy.step_window or 1
        if len(st.steps) < n:
            return None
        return float(np.mean(st.steps[-n:]))

    def _p_lost_average(self, st: _ObjectState) -> float | None:
        """Mean of the last ``detector_window`` loss probabilities (None until the window is full)."""
        n = self.policy.detector_window or 1
        if len(st.p_lost) < n:
            return None
        return float(np.mean(st.p_lost[-n:]))

    def _scheduled_reinit(self, oid: int, states: dict[int, _ObjectState]) -> str:
        st = states[oid]
        if not st.initialised:
            return "init"
        if oid in self._spin_scheduled:
            return self._budgeted(oid, states, self.policy.spin_scheduled(st.since_init))
        return self._budgeted(oid, states, self.policy.scheduled(st.since_init, self._step_average(st),
                                                                 self._p_lost_average(st)))

    def _budgeted(self, oid: int, states: dict[int, _ObjectState], reason: str) -> str:
        """``reason`` when the policy's budget allows a triggered reinit now, else ``""`` (the
        trigger is deferred, and a later frame's trigger spends the credit once earned). A
        pooled budget adds up the credits every object has earned (whole credits each, so the
        sequence never exceeds the sum of ``every:N`` 's per-object counts) and the reinits of all."""
        if not reason:
            return ""
        if self.policy.pooled:
            n = self.policy.budget
            tracked = n * sum(s.tracked // n for s in states.values())
            spent = sum(s.spent for s in states.values())
        else:
            tracked, spent = states[oid].tracked, states[oid].spent
        return reason if self.policy.within_budget(tracked, spent) else ""

    def start(self, obj_ids: Sequence[int], tracer: Tracer | None = None,
              resume: dict[int, tuple[np.ndarray, int]] | None = None, start_index: int = 0) -> "TrackingSession":
        """A session tracking ``obj_ids`` one frame at a time (live sources, the Python API);
        ``track`` runs one over a whole sequence. ``resume``, ``start_index``: see ``track``.
        The updater is reset first, so a sequence's result does not depend on what it
        tracked before."""
        self.updater.reset()
        return TrackingSession(self, obj_ids, tracer or NullTracer(), resume, start_index)

    def track(self, frames: Iterable[Frame], obj_ids: Sequence[int],
              tracer: Tracer | None = None,
              resume: dict[int, tuple[np.ndarray, int]] | None = None,
              start_index: int = 0) -> list[FrameRecord]:
        """Track ``obj_ids`` through ``frames``; returns one FrameRecord per frame.

        ``resume`` maps object ids to ``(cam_from_model (4, 4), frames since its last
        reinit)``: those objects continue from a saved state instead of initialising
        (used to replay a window of an earlier run). The updater is reset first, so a
        sequence's result does not depend on what it tracked before.
        ``start_index`` numbers the first frame (a resumed run continues its indices).
        """
        session = self.start(obj_ids, tracer, resume, start_index)
        records: list[FrameRecord] = []
        try:
            for frame in frames:
                rec = session.step(frame)
                records.append(rec if self.config.history_arrays else light_record(rec))
        finally:
            session.close()
        return records

    def _mask_pass(self, frame: Frame, obj_ids, states):
        """The renderer, intrinsics and ``(id, pose)`` list of the masks' pass for ``frame`` 's
        image size and camera at the objects' current poses."""
        h, w = frame.depth.shape
        s = self.config.mask_scale
        rw, rh = -(-w // s), -(-h // s)  # ceil: the low-resolution image covers the full one
        renderer = self._get_renderer(rw, rh)
        keyed = [(oid, states[oid].pose) for oid in obj_ids if states[oid].pose is not None]
        K = frame.K if s == 1 else scale_intrinsics(frame.K, (rw * s, rh * s), (rw, rh))
        return renderer, K, keyed

    def depth_agreement(self, frame: Frame, poses: dict[int, np.ndarray]) -> dict:
        """Each object's observed against rendered depth at ``poses`` on ``frame``
        (``track.plausibility.DepthAgreement``), rendered at the masks' resolution and compared
        with the depth sampled to it. Call it before the first ``step``: it renders, and a mask
        pass submitted at the end of a frame must be the renderer's next result."""
        keyed = [(oid, np.asarray(T, dtype=np.float64)) for oid, T in poses.items() if T is not None]
        if not keyed:
            return {}
        renderer, K, _ = self._mask_pass(frame, [], {})
        out = renderer.render(K, keyed)
        s = self.config.mask_scale
        observed = frame.depth[::s, ::s][:renderer.height, :renderer.width]
        return {oid: depth_agreement(out.depth, out.instance, k, observed) for k, (oid, _) in enumerate(keyed)}

    def _submit_next(self, frame: Frame, obj_ids, states) -> None:
        """Submit the masks' pass of the next frame now, at the poses this frame ended with and
        its camera (``Renderer.submit``): the renderer rasterises it while this frame is scored,
        and the next frame reads it back when its poses and camera are the same, bit for bit
        (no reinit moved an object), else renders afresh. A sensor's next frame arrives later
        than this one's scoring ends, so there the whole raster is off the frame's path."""
        renderer, K, keyed = self._mask_pass(frame, obj_ids, states)
        submit = getattr(renderer, "submit", None)  # a renderer given to the loop may have none
        self._next_pass = submit(K, keyed) if keyed and submit is not None else None

    def _render(self, frame: Frame, obj_ids, states):
        """Render all posed objects in one pass; returns the output and each object's
        rendered (propagated) mask, for the objects that have a pose, as a ``_Crop``: the
        mask within the object's pixel box (``RenderOutput.boxes``), False outside it."""
        h, w = frame.depth.shape
        s = self.config.mask_scale
        renderer, K, keyed = self._mask_pass(frame, obj_ids, states)
        rw, rh = renderer.width, renderer.height
        pending, self._next_pass = self._next_pass, None
        if pending is not None and pending.renderer is renderer and pending.matches(K, keyed):
            out = pending.result()
        else:
            out = renderer.render(K, keyed)
        boxes = out.boxes if out.boxes is not None else np.tile([0, 0, rw, rh], (len(keyed), 1))
        if s > 1:
            out = RenderOutput(depth=_upsample(out.depth, s, h, w), instance=_upsample(out.instance, s, h, w))
            boxes = np.minimum(boxes * s, [w, h, w, h])
        return out, {oid: _Crop(out.instance, k, boxes[k]) for k, (oid, _) in enumerate(keyed)}

    def _visibility(self, out, crop: "_Crop | None", observed: np.ndarray, tau: float):
        """Visibility score and mask (within ``crop`` 's box) of one object: rendered pixels
        lying at most ``tau`` behind the observed depth, over all rendered pixels of the object."""
        if crop is None:
            return float("nan"), None
        if crop.pixels == 0:
            return float("nan"), crop.mask
        obs = observed[crop.box]
        ok = crop.mask & (obs > 0) & (out.depth[crop.box] <= obs + tau)
        return float(ok.sum()) / crop.pixels, ok

    def _track_frame(self, frame: Frame, index: int, obj_ids, states, id_images: bool = True) -> FrameRecord:
        """Track one frame, stage by stage (each a method, in this order): the reinits the
        policy schedules, the masks' pass (with the reinits visibility triggers), the
        segments, the pose update, the poses adopted (and the next frame's masks submitted),
        then the scores and records. ``id_images``: also build the record's ``rendered_ids`` /
        ``visible_ids`` images (only a viewer draws them; they never change a pose)."""
        t0 = time.perf_counter()
        work = _FrameWork(frame, obj_ids, states)
        self._stage_reinit(work)
        self._stage_masks(work)
        self._stage_segments(work)
        self._stage_update(work)
        self._stage_poses(work)
        obj_records = self._stage_scoring(work)
        rendered_ids, visible_ids = self._stage_id_images(work) if id_images else (None, None)
        total_ms = (time.perf_counter() - t0) * 1000
        return FrameRecord(
            scene_id=frame.scene_id, im_id=frame.im_id, index=index, objects=tuple(obj_records),
            timings_ms={"render": work.render_ms, "preprocess": work.preprocess_ms, "update": work.update_ms,
                        "total": total_ms},
            seed=self.config.seed, rendered_ids=rendered_ids, visible_ids=visible_ids)

    def _stage_reinit(self, work: _FrameWork) -> None:
        """Reinitialise the objects the policy schedules (``_scheduled_reinit``) or the source
        asks for (``external``), in ``obj_ids`` order, before anything is rendered."""
        for oid in work.obj_ids:
            st = work.states[oid]
            reason = self._scheduled_reinit(oid, work.states) or ("external" if self.source.requested(oid) else "")
            if reason:
                self._apply_reinit(work.frame, oid, st, reason, work.reasons, work.events, work.held)

    def _stage_masks(self, work: _FrameWork) -> None:
        """The masks' pass: render all posed objects (the prefetched pass where it matches),
        score each object's visibility, and, under a visibility policy on a frame with depth,
        reinitialise the objects it judges lost, then render and score again."""
        frame, obj_ids, states, depth = work.frame, work.obj_ids, work.states, work.depth
        t_r = time.perf_counter()
        with section("render"):
            out, masks = self._render(frame, obj_ids, states)
        render_ms = (time.perf_counter() - t_r) * 1000

        tau = self.policy.visibility_tau if self.policy.uses_visibility else self.config.visibility_tau
        with section("visibility"):
            vis = {oid: self._visibility(out, masks.get(oid), depth, tau) for oid in obj_ids}
        valid = depth > 0
        has_depth = bool(valid.any())  # a sensor dropout is not a loss: no visibility trigger
        if self.policy.uses_visibility and has_depth:
            lost = {oid: why for oid in obj_ids if oid not in work.reasons and states[oid].pose is not None
                    and (why := self._budgeted(oid, states, self.policy.lost(vis[oid][0])))}
            for oid, why in lost.items():
                self._apply_reinit(frame, oid, states[oid], why, work.reasons, work.events, work.held)
            if lost:
                t_r = time.perf_counter()
                out, masks = self._render(frame, obj_ids, states)
                render_ms += (time.perf_counter() - t_r) * 1000
                vis = {oid: self._visibility(out, masks.get(oid), depth, tau) for oid in obj_ids}
        work.masks, work.vis, work.valid, work.has_depth = masks, vis, valid, has_depth
        work.render_ms = render_ms

    def _stage_segments(self, work: _FrameWork) -> None:
        """Each posed object's segment: its observed points under its rendered mask, sampled
        to ``points_per_segment`` (and the dense P_{t-1} where the updater asks for it), and
        its ``UpdateRequest``; an object without a pose, mask or enough points gets none."""
        frame, states, depth, events = work.frame, work.states, work.depth, work.events
        t_p = time.perf_counter()
        if not work.has_depth:  # a sensor dropout: every object holds its pose
            for oid in work.obj_ids:
                events.setdefault(oid, "no_depth")
        for oid in work.obj_ids:
            st = states[oid]
            crop = work.masks.get(oid)
            if st.pose is None or crop is None:
                work.n_points[oid] = 0
                events.setdefault(oid, "empty_segment")
                continue
            with section("segment"):  # depth_to_points' numbers (pixels without depth skipped), compiled
                from trackagent.pixels import masked_points  # local: numba (~0.5 s) not at the CLI's start

                pts = masked_points(depth[crop.box], frame.K, crop.mask, origin=crop.origin)
            work.n_points[oid] = len(pts)
            if len(pts) < self.config.min_segment_points:
                events.setdefault(oid, "empty_segment")
                st.prev_segment = st.prev_dense = None
                continue
            with section("sampling"):
                seg = sample_points(pts, self.config.points_per_segment, self._rng)
            work.segments[oid] = seg
            if self._dense_points:
                with section("dense_prev"):
                    pn = depth_points_normals(depth, frame.K, crop.full(depth.shape, crop.mask & work.valid[crop.box]))
                    work.dense[oid] = sample_points(pn, self._dense_points, self._dense_rng) if len(pn) else None
            work.requests.append(UpdateRequest(self.models[oid], seg, st.prev_segment, st.pose.copy(),
                                               oid in work.reasons, st.prev_dense))
            work.req_ids.append(oid)
        work.preprocess_ms = (time.perf_counter() - t_p) * 1000

    def _stage_update(self, work: _FrameWork) -> None:
        """The pose updater refines all the frame's requests in one batch."""
        t_u = time.perf_counter()
        with section("update"):
            results = self.updater.update(work.requests) if work.requests else []
        work.update_ms = (time.perf_counter() - t_u) * 1000
        work.results = results

    def _stage_poses(self, work: _FrameWork) -> None:
        """Adopt the updater's poses (a non-finite one is held), step sizes and segments, count
        the tracked frames, and submit the next frame's masks at the new poses
        (``prefetch_masks``), so they rasterise while this frame is scored."""
        states = work.states
        work.start_poses = {oid: (states[oid].pose.copy() if states[oid].pose is not None else None)
                            for oid in work.obj_ids}
        work.by_id = dict(zip(work.req_ids, work.results))
        work.prev_segments = {r_id: req.prev_segment for r_id, req in zip(work.req_ids, work.requests)}
        for oid in work.obj_ids:  # the frame's poses first, so the next masks' pass can start
            st = states[oid]
            res = work.by_id.get(oid)
            step_avg = None
            if res is not None:
                if res.step_size is not None:
                    st.steps.append(float(res.step_size))
                    avg = self._step_average(st)
                    step_avg = avg if avg is not None else float(np.mean(st.steps))
                if np.isfinite(res.cam_from_model).all():
                    st.pose = res.cam_from_model
                else:
                    work.events[oid] = "nan_pose"
                    log.warning("scene %d image %d object %d: updater returned a non-finite pose; held",
                                work.frame.scene_id, work.frame.im_id, oid)
                st.prev_segment = work.segments[oid]
                st.prev_dense = work.dense.get(oid)
            if st.pose is not None:
                st.since_init += 1
                st.tracked += 1
            work.step_avgs[oid] = step_avg
        if self.prefetch_masks:
            t_r = time.perf_counter()
            with section("render"):
                self._submit_next(work.frame, work.obj_ids, states)
            work.render_ms += (time.perf_counter() - t_r) * 1000

    def _stage_scoring(self, work: _FrameWork) -> list[ObjectFrameRecord]:
        """Each object's record, in ``obj_ids`` order, while the next masks rasterise
        (``_score_object``)."""
        gt = {a.obj_id: a.cam_from_model for a in reversed(work.frame.gt)}
        return [self._score_object(work, oid, gt) for oid in work.obj_ids]

    def _score_object(self, work: _FrameWork, oid: int, gt: dict) -> ObjectFrameRecord:
        """One object's record: its errors against the ground truth, and for an updated object
        its quality, the detector's signals and (with a detector) its probability of being lost."""
        st = work.states[oid]
        res = work.by_id.get(oid)
        step_avg = work.step_avgs[oid]
        pose = st.pose if st.pose is not None else np.full((4, 4), np.nan)
        start = work.start_poses[oid] if work.start_poses[oid] is not None else pose
        with section("errors"):  # ADD / ADI against the ground truth, where a frame has it
            add_mm, adi_mm = pose_errors_mm(self.models[oid], pose, gt.get(oid))
        signals, p_lost = {}, None
        if res is not None:
            n_points = work.n_points[oid]
            with section("quality"):
                quality = pose_quality(self.models[oid], pose, start, work.segments[oid], work.depth, work.frame.K,
                                       n_points, work.masks[oid].pixels, self._surfaces)
                recent = st.steps[-STEP_WINDOW:] if res.step_size is not None else []
                signals = detector_signals(work.vis[oid][0], res.step_size,
                                           float(np.mean(recent)) if recent else None, n_points, quality)
            if self.detector is not None:
                p_lost = self.detector.probability(signals)
                st.p_lost.append(p_lost)
        return ObjectFrameRecord(
            obj_id=oid, cam_from_model=pose.copy(), cam_from_model_init=start,
            cam_from_model_gt=gt.get(oid), visibility=work.vis[oid][0], n_points=work.n_points[oid],
            reinit=oid in work.reasons, reinit_reason=work.reasons.get(oid, work.held.get(oid, "")),
            event=work.events.get(oid, ""),
            segment=work.segments.get(oid), prev_segment=work.prev_segments.get(oid),
            segment_inliers=res.inliers if res is not None else None,
            iterations=res.iterations if res is not None else (),
            info=res.info if res is not None else {},
            step_size=res.step_size if res is not None else None, step_size_avg=step_avg,
            add_mm=add_mm, adi_mm=adi_mm, signals=signals, p_lost=p_lost)

    def _stage_id_images(self, work: _FrameWork) -> tuple[np.ndarray, np.ndarray]:
        """The frame's instance-id images: each object's rendered mask and its visible part."""
        with section("id_images"):
            rendered_ids = np.zeros(work.depth.shape, dtype=np.int16)
            visible_ids = np.zeros(work.depth.shape, dtype=np.int16)
            for oid, crop in work.masks.items():
                rendered_ids[crop.box][crop.mask] = oid
                if work.vis[oid][1] is not None:
                    visible_ids[crop.box][work.vis[oid][1]] = oid
        return rendered_ids, visible_ids

    def _apply_reinit(self, frame, oid, st: _ObjectState, reason: str, reasons, events, held) -> None:
        pose = self._init_pose(frame, oid)
        if pose is None:
            events[oid] = self.source.missing_event if st.initialised else "no_reinit_pose"
            held[oid] = reason
            return
        st.pose = pose
        st.prev_segment = st.prev_dense = None
        st.since_init = 0
        st.initialised = True
        st.steps = []
        st.p_lost = []
        if reason not in ("init", "external"):
            st.spent += 1
        reasons[oid] = reason


class TrackingSession:
    """One pass of a ``TrackingLoop`` over frames given one at a time (``TrackingLoop.start``)."""

    def __init__(self, tracker: TrackingLoop, obj_ids: Sequence[int], tracer: Tracer,
                 resume: dict[int, tuple[np.ndarray, int]] | None = None, start_index: int = 0):
        self.tracker = tracker
        self.obj_ids = list(obj_ids)
        self.tracer = tracer
        self.states = {oid: _ObjectState() for oid in self.obj_ids}
        for oid, (pose, since) in (resume or {}).items():
            if oid in self.states and np.isfinite(pose).all():
                st = self.states[oid]
                st.pose, st.since_init, st.initialised = np.array(pose, dtype=np.float64), int(since), True
                st.tracked = int(since)  # a budget's credit restarts from the saved frame count
        self.index = start_index
        self._started = False
        self.id_images = wants_id_images(tracer) or tracker.config.history_arrays
        """Build the frames' instance-id images: only when the tracer draws them (a viewer) or
        the returned history keeps arrays; otherwise the records carry None there."""

    def step(self, frame: Frame) -> FrameRecord:
        """Track one frame; returns its full record (arrays included) and streams it to the tracer."""
        t = self.tracker
        if not self._started:
            h, w = frame.depth.shape
            self.tracer.start_sequence(
                SequenceInfo(frame.scene_id, t.updater.name, tuple(self.obj_ids), w, h, t.resolved_config(),
                             t.policy),
                {oid: t.models[oid] for oid in self.obj_ids})
            self._started = True
        rec = interruptible(t._track_frame)(frame, self.index, self.obj_ids, self.states, self.id_images)
        self.tracer.log_frame(frame, rec)
        self.index += 1
        return rec

    def close(self) -> None:
        """End the sequence (the tracer's ``end_sequence``); safe to call twice."""
        if self._started:
            self.tracer.end_sequence()
            self._started = False
