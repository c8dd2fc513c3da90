"""Tracking loop on a tiny rendered scene: a box in front of a wall, moving."""

import numpy as np
from conftest import frames_of

from trackagent.geometry import make_transform
from trackagent.score.metrics import add_error
from trackagent.track.icp import IcpUpdater
from trackagent.track.loop import TrackerConfig, TrackingLoop
from trackagent.track.reinit import parse_reinit_policy
from trackagent.track.updater import PoseUpdater, UpdateResult


def errors(records, model):
    return [add_error(model.points, r.objects[0].cam_from_model, r.objects[0].cam_from_model_gt) for r in records]


def test_icp_converges_from_perturbed_start_and_follows(moving_box):
    model, poses, depths = moving_box
    cfg = TrackerConfig(points_per_segment=400, init_noise_deg=8.0, init_noise_mm=10.0, seed=1)
    tr = TrackingLoop({1: model}, IcpUpdater(), parse_reinit_policy("none"), config=cfg)
    recs = tr.track(frames_of(poses, depths), [1])
    start = add_error(model.points, recs[0].objects[0].cam_from_model_init, poses[0])
    err = errors(recs, model)
    assert start > 0.008
    assert err[0] < 0.003
    assert max(err) < 0.004  # mask propagation keeps the moving box
    assert recs[0].objects[0].reinit and recs[0].objects[0].reinit_reason == "init"
    assert not any(o.reinit for r in recs[1:] for o in r.objects)
    assert all(r.objects[0].n_points > 100 for r in recs)
    assert set(recs[0].timings_ms) == {"render", "preprocess", "update", "total"}
    assert recs[0].rendered_ids is None  # history is light by default


def test_every_n_policy_counts(moving_box):
    model, poses, depths = moving_box
    tr = TrackingLoop({1: model}, IcpUpdater(), parse_reinit_policy("every:5"))
    recs = tr.track(frames_of(poses, depths), [1])
    reasons = [r.objects[0].reinit_reason for r in recs]
    assert [i for i, x in enumerate(reasons) if x] == [0, 5, 10]
    assert reasons[5] == "every:5"


def test_empty_and_nan_depth_are_recorded_events(moving_box):
    model, poses, depths = moving_box

    def edit(i, d):
        if i in (3, 4):
            d[:] = 0.0  # no depth at all
        if i == 6:
            d[::2] = np.nan
        return d

    tr = TrackingLoop({1: model}, IcpUpdater(), parse_reinit_policy("none"))
    recs = tr.track(frames_of(poses, depths, edit), [1])
    assert [r.objects[0].event for r in recs[3:5]] == ["no_depth"] * 2  # a frame without any depth
    held = recs[3].objects[0].cam_from_model
    assert np.allclose(held, recs[2].objects[0].cam_from_model)
    assert all(np.isfinite(r.objects[0].cam_from_model).all() for r in recs)
    assert recs[6].objects[0].event == ""
    assert max(errors(recs, model)[5:]) < 0.003  # recovered once depth is back


def test_visibility_trigger_reinits_when_occluded(moving_box):
    model, poses, depths = moving_box

    def edit(i, d):
        if i == 5:
            d[:] = 0.3  # something right in front of the camera
        return d

    tr = TrackingLoop({1: model}, IcpUpdater(), parse_reinit_policy("visibility:10,0.5"))
    recs = tr.track(frames_of(poses, depths, edit), [1])
    o = recs[5].objects[0]
    assert o.reinit and o.reinit_reason.startswith("visibility")
    assert recs[4].objects[0].visibility > 0.8
    assert not recs[4].objects[0].reinit


def test_a_pose_in_front_of_the_surface_is_visible_and_proj_front_flags_it(moving_box):
    """The documented limit of the visibility trigger (usage.md, ``--reinit``): a pose 15 cm nearer
    the camera than the box renders in front of the observed surface, so it scores as visible
    and ``visibility`` does not fire; the ``proj_front`` signal (the health line's "judged
    lost") is the one that sees it."""
    model, poses, depths = moving_box
    near = [T.copy() for T in poses[:4]]
    for T in near:
        T[2, 3] -= 0.15

    class Hold(PoseUpdater):
        name = "hold"

        def update(self, requests):
            return [UpdateResult(r.cam_from_model) for r in requests]

    tr = TrackingLoop({1: model}, Hold(), parse_reinit_policy("visibility:10,0.5"))
    recs = tr.track(frames_of(near, depths[:4]), [1])  # "GT" (the init) is the near pose
    assert all(r.objects[0].visibility > 0.95 for r in recs)
    assert [r.objects[0].reinit_reason for r in recs] == ["init", "", "", ""]
    assert all(r.objects[0].signals["proj_front"] > 0.9 for r in recs[1:])


def test_budget_defers_triggers(moving_box):
    """A trigger that fires on every frame (no pixel lies within 0.001 mm of the depth) reinits on every
    frame without a budget, and with ``+budget:4`` once per 4 tracked frames: frames 4 and 8 of
    12, i.e. exactly when every:4 would, and never more often."""
    model, poses, depths = moving_box
    frames = list(frames_of(poses, depths))

    def reinits(policy):
        recs = TrackingLoop({1: model}, IcpUpdater(), parse_reinit_policy(policy)).track(frames, [1])
        return [i for i, r in enumerate(recs) if r.objects[0].reinit], recs

    always, _ = reinits("visibility:0.001,1")
    assert always == list(range(len(frames)))
    budgeted, recs = reinits("visibility:0.001,1+budget:4")
    assert budgeted == [0, 4, 8]
    assert recs[4].objects[0].reinit_reason.startswith("visibility")
    calm, _ = reinits("visibility:10,0.01+budget:4")  # a trigger that never fires spends nothing
    assert calm == [0]


def test_object_out_of_view_is_held(moving_box):
    model, poses, depths = moving_box
    far = [make_transform(np.eye(3), [5.0, 0, 0.7])] * 3  # GT init outside the image

    class Boom(PoseUpdater):
        name = "boom"

        def update(self, requests):
            raise AssertionError("no request expected for an invisible object")

    tr = TrackingLoop({1: model}, Boom(), parse_reinit_policy("none"))
    recs = tr.track(frames_of(far, depths[:3]), [1])
    assert [r.objects[0].event for r in recs] == ["empty_segment"] * 3
    assert np.isnan(recs[0].objects[0].visibility)


def test_nan_update_is_rejected(moving_box):
    model, poses, depths = moving_box

    class NanUpdater(PoseUpdater):
        name = "nan"

        def update(self, requests):
            return [UpdateResult(np.full((4, 4), np.nan)) for _ in requests]

    tr = TrackingLoop({1: model}, NanUpdater(), parse_reinit_policy("none"))
    recs = tr.track(frames_of(poses[:3], depths[:3]), [1])
    assert all(r.objects[0].event == "nan_pose" for r in recs)
    assert np.allclose(recs[2].objects[0].cam_from_model, poses[0])


class _Collect:
    """A records-only tracer: keeps every record it is sent."""

    def __init__(self, wants: bool | None):
        if wants is not None:
            self.wants_id_images = wants
        self.records = []

    def start_sequence(self, info, models):
        pass

    def log_frame(self, frame, record):
        self.records.append(record)

    def end_sequence(self):
        pass


def test_id_images_only_for_a_tracer_that_wants_them_and_poses_identical(moving_box):
    """The instance-id images are built only when the tracer asks (a viewer) or the history
    keeps arrays; with or without them every record is the same, poses bitwise."""
    from trackagent.track.tracing import NullTracer, TracerList, wants_id_images

    model, poses, depths = moving_box
    cfg = TrackerConfig(points_per_segment=300, init_noise_deg=4.0, init_noise_mm=5.0, seed=3)
    runs = {}
    for wants in (None, False, True):
        tracer = _Collect(wants)
        TrackingLoop({1: model}, IcpUpdater(), parse_reinit_policy("visibility"), config=cfg).track(
            frames_of(poses, depths), [1], tracer)
        runs[wants] = tracer.records
    for wants in (None, False):
        assert all(r.rendered_ids is None and r.visible_ids is None for r in runs[wants])
    with_ids = runs[True]
    assert all(r.rendered_ids is not None and r.rendered_ids.shape == depths[0].shape for r in with_ids)
    assert all(r.visible_ids is not None for r in with_ids)
    assert (with_ids[0].rendered_ids == 1).any() and (with_ids[0].visible_ids == 1).any()
    for a, b in zip(runs[None], with_ids, strict=True):
        for oa, ob in zip(a.objects, b.objects, strict=True):
            assert np.array_equal(oa.cam_from_model, ob.cam_from_model)  # bitwise
            assert np.array_equal(oa.cam_from_model_init, ob.cam_from_model_init)
            assert (oa.visibility, oa.n_points, oa.reinit_reason, oa.event, oa.add_mm, oa.adi_mm) == \
                (ob.visibility, ob.n_points, ob.reinit_reason, ob.event, ob.add_mm, ob.adi_mm)
            assert np.array_equal(oa.segment, ob.segment)
    # the default tracer and the records-only ones do not ask; a list asks when one member does
    assert not wants_id_images(NullTracer()) and not wants_id_images(_Collect(None))
    assert wants_id_images(TracerList([NullTracer(), _Collect(True)]))
    assert not wants_id_images(TracerList([NullTracer(), _Collect(False)]))
    # history_arrays keeps them in the returned history whatever the tracer
    recs = TrackingLoop({1: model}, IcpUpdater(), parse_reinit_policy("none"),
                        config=TrackerConfig(history_arrays=True)).track(frames_of(poses[:2], depths[:2]), [1])
    assert recs[0].rendered_ids is not None and recs[0].visible_ids is not None


def test_reduced_resolution_masks_line_up_and_track(moving_box):
    """``mask_scale`` renders the masks at 1/N resolution (N need not divide the image size)
    and upsamples them: the silhouettes stay centred on the full-resolution ones (no
    half-pixel shift from the intrinsics) and ICP tracks as well as at full resolution."""
    import pytest

    model, poses, depths = moving_box

    class Hold(PoseUpdater):  # every frame is rendered at its GT pose (reinit every frame)
        name = "hold"

        def update(self, requests):
            return [UpdateResult(r.cam_from_model) for r in requests]

    def masks(s):
        recs = TrackingLoop({1: model}, Hold(), parse_reinit_policy("every:1"),
                            config=TrackerConfig(mask_scale=s, history_arrays=True)).track(frames_of(poses, depths), [1])
        return [r.rendered_ids == 1 for r in recs]

    full = masks(1)
    for s in (2, 3):
        shift = []
        for ma, mb in zip(full, masks(s), strict=True):
            assert mb.shape == depths[0].shape
            assert (ma & mb).sum() / (ma | mb).sum() > 0.85
            (ya, xa), (yb, xb) = np.nonzero(ma), np.nonzero(mb)
            shift.append((xb.mean() - xa.mean(), yb.mean() - ya.mean()))
        # a centre-less scaling (c / N) would shift them by (N - 1) / 2 px
        assert np.all(np.abs(np.mean(shift, axis=0)) < 0.2), (s, np.mean(shift, axis=0))
    cfg = dict(points_per_segment=400, init_noise_deg=8.0, init_noise_mm=10.0, seed=1)
    for s in (1, 2, 3):
        recs = TrackingLoop({1: model}, IcpUpdater(), parse_reinit_policy("none"),
                            config=TrackerConfig(**cfg, mask_scale=s)).track(frames_of(poses, depths), [1])
        assert max(errors(recs, model)) < 0.004
    with pytest.raises(ValueError, match="mask_scale"):
        TrackerConfig(mask_scale=0)


def test_cropped_per_object_work_equals_the_full_image(moving_box, egl_renderer_cls):
    """The loop restricts each object's mask, visibility and back-projection to its rendered
    pixel box: the records equal those computed on the whole image (a renderer without boxes),
    for a box inside the image, touching each border, fully outside it and reaching the near plane."""
    from conftest import H, W

    from trackagent.render import RenderOutput

    model, poses, depths = moving_box
    shifts = [(0, 0, 0), (-0.19, 0, 0), (0.2, 0, 0), (0, -0.14, 0), (0.02, 0.15, 0), (0.6, 0, 0),
              (0, 0, -0.66), (0.21, 0.15, 0)]
    moved = [p.copy() for p in poses[:len(shifts)]]
    for T, d in zip(moved, shifts):
        T[:3, 3] += d

    class Hold(PoseUpdater):  # tracks nothing: every frame starts at its (moved) GT pose
        name = "hold"
        dense_prev_points = 50  # the dense P_{t-1} path too

        def update(self, requests):
            return [UpdateResult(r.cam_from_model) for r in requests]

    class WholeImage:  # the renderer, but no boxes: the loop works on the whole image
        def __init__(self):
            self.r = egl_renderer_cls(W, H)
            self.r.add_mesh(1, model.vertices, model.faces)
            self.width, self.height = W, H

        def render(self, K, poses):
            out = self.r.render(K, poses)
            return RenderOutput(depth=out.depth, instance=out.instance)

    def track(renderer):
        cfg = TrackerConfig(points_per_segment=100, history_arrays=True, render_faces=None, seed=3)
        return TrackingLoop({1: model}, Hold(), parse_reinit_policy("every:1"), config=cfg,
                            renderer=renderer).track(frames_of(moved, depths), [1])

    cropped, whole = track(None), track(WholeImage())
    assert [r.objects[0].n_points for r in cropped][5] == 0 and max(r.objects[0].n_points for r in cropped) > 0
    for a, b in zip(cropped, whole, strict=True):
        oa, ob = a.objects[0], b.objects[0]
        assert (oa.n_points, oa.event, oa.signals.keys()) == (ob.n_points, ob.event, ob.signals.keys())
        np.testing.assert_equal([oa.visibility, *oa.signals.values()], [ob.visibility, *ob.signals.values()])
        np.testing.assert_array_equal(oa.cam_from_model, ob.cam_from_model)
        for x, y in ((oa.segment, ob.segment), (a.rendered_ids, b.rendered_ids), (a.visible_ids, b.visible_ids)):
            assert (x is None) == (y is None) and (x is None or np.array_equal(x, y))


def test_prefetched_masks_give_the_same_records(moving_box):
    """The next frame's masks submitted at the end of a frame (``prefetch_masks``) change no
    record, with reinits (a pose moved after the submit: rendered afresh) and visibility
    triggers (a second pass within the frame) in the run."""
    model, poses, depths = moving_box
    cfg = TrackerConfig(points_per_segment=300, init_noise_deg=4.0, init_noise_mm=5.0, seed=3)

    def occlude(i, d):
        if i in (5, 6):  # the box hidden behind a near plane: a visibility trigger
            d[:, : d.shape[1] * 3 // 4] = 0.3
        return d

    for policy in ("every:3", "visibility:1,0.5"):
        runs = []
        for prefetch in (False, True):
            loop = TrackingLoop({1: model}, IcpUpdater(), parse_reinit_policy(policy), config=cfg)
            loop.prefetch_masks = prefetch
            runs.append(loop.track(frames_of(poses, depths, occlude), [1]))
        reasons = {o.reinit_reason for r in runs[1] for o in r.objects}
        assert len(reasons - {""}) >= 2, reasons  # the run had reinits after the first
        for a, b in zip(*runs, strict=True):
            for oa, ob in zip(a.objects, b.objects, strict=True):
                assert np.array_equal(oa.cam_from_model, ob.cam_from_model)  # bitwise
                assert (oa.visibility, oa.n_points, oa.reinit_reason, oa.event) == \
                    (ob.visibility, ob.n_points, ob.reinit_reason, ob.event)
                assert np.array_equal(oa.segment, ob.segment)
