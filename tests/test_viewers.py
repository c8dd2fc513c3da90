"""The Rerun tracer: record tiny tracked sequences to .rrd and read them back."""

import numpy as np
import pytest
import rerun as rr
from conftest import frames_of, read_rrd
from trackagent.viewers.rerun_tracer import RerunTracer

from trackagent.track.icp import IcpConfig, IcpUpdater
from trackagent.track.loop import TrackingLoop
from trackagent.track.reinit import parse_reinit_policy
from trackagent.track.tracing import IterationRecord
from trackagent.track.updater import PoseUpdater, UpdateResult


def texts(data):
    return [t for v in data["/events"]["TextLog:text"] for t in (v if isinstance(v, list) else [v])]


def record(tmp_path, model, frames, updater, policy="every:4", level="frame", detector=None):
    path = tmp_path / "run.rrd"
    tracer = RerunTracer("test", save=path, level=level)
    TrackingLoop({1: model}, updater, parse_reinit_policy(policy), detector=detector).track(frames, [1], tracer)
    tracer.rec.disconnect()
    return read_rrd(path)


def test_frame_level_entities_and_values(moving_box, tmp_path):
    model, poses, depths = moving_box
    data = record(tmp_path, model, frames_of(poses[:6], depths[:6]), IcpUpdater())
    assert len(data["/world/camera/image/depth"]["frame"]) == 6
    rendered = data["/world/camera/image/rendered"]
    assert len(rendered["frame"]) == 6
    seg = data["/world/camera/objects/1/segment/inliers"]
    assert len(seg["frame"]) == 6
    pts = np.asarray(seg["Points3D:positions"][0])
    assert pts.shape[1] == 3 and 0.6 < np.median(pts[:, 2]) < 0.8
    assert "/world/camera/objects/1/segment/rejected" in data
    assert len(data["/world/camera/objects/1/prev_segment"]["frame"]) == 6
    assert len(data["/world/camera/objects/1/estimate/model"]["Points3D:positions"][0]) == len(model.points)
    assert "/world/camera/objects/1/gt" in data
    vis = data["/plots/visibility/1"]["Scalars:scalars"]
    assert len(vis) == 6 and all(0.9 < v[0] <= 1.0 for v in vis)
    add = [v[0] for v in data["/plots/error/add_mm/1"]["Scalars:scalars"]]
    assert len(add) == 6 and max(add) < 5.0
    assert len(data["/plots/visibility/reinit/1"]["Scalars:scalars"]) == 2  # init + every:4
    t = texts(data)
    assert sum("reinit (every:4)" in x for x in t) == 1 and sum("reinit (init)" in x for x in t) == 1
    assert "/events/sequence" in data
    assert "/world/camera/objects/1/iteration" not in data


def test_nothing_static_shadows_temporal_entities(moving_box, tmp_path):
    """Rerun hides temporal rows of a component that also has static data on the entity."""
    model, poses, depths = moving_box
    record(tmp_path, model, frames_of(poses[:3], depths[:3]), IcpUpdater())
    static, temporal = set(), set()
    for chunk in rr.chunk.RrdReader(tmp_path / "run.rrd").stream():
        cols = set(chunk.to_record_batch().schema.names) - {"log_time", "rerun.controls.RowId", "frame", "im_id"}
        (static if chunk.is_static else temporal).update((chunk.entity_path, c) for c in cols)
    assert not static & temporal, static & temporal


def test_visibility_threshold_series_and_reinit_text(moving_box, tmp_path):
    model, poses, depths = moving_box

    def frames():
        for i, f in enumerate(frames_of(poses[:6], depths[:6])):
            if i == 3:
                f.depth[:] = 0.3
            yield f

    data = record(tmp_path, model, frames(), IcpUpdater(), policy="visibility:10,0.5")
    thr = data["/plots/visibility/threshold"]["Scalars:scalars"]
    assert len(thr) == 6 and all(v[0] == 0.5 for v in thr)
    assert any("reinit (visibility 0.00<0.5)" in x for x in texts(data))


def test_loss_probability_series_and_threshold(moving_box, tmp_path):
    from trackagent.track.detector import LossDetector

    model, poses, depths = moving_box
    det = LossDetector(("fit_5mm",), (0.5,), (0.1,), (-1.0,), 0.0, 30.0)  # well tracked: low probability
    data = record(tmp_path, model, frames_of(poses[:5], depths[:5]), IcpUpdater(), policy="learned:0.7",
                  detector=det)
    p = [v[0] for v in data["/plots/p_lost/1"]["Scalars:scalars"]]
    assert len(p) == 5 and all(0 < x < 0.7 for x in p)
    assert all(v[0] == 0.7 for v in data["/plots/p_lost/threshold"]["Scalars:scalars"])


class FakeAgent(PoseUpdater):
    """An updater that reports per-iteration action distributions like the agent will."""

    name = "fake"

    def update(self, requests):
        out = []
        for r in requests:
            its = []
            for k in range(3):
                p = np.zeros((3, 11))
                p[:, k] = 1.0
                its.append(IterationRecord(k, r.cam_from_model, {
                    "rotation_probs": p, "translation_probs": p[::-1],
                    "action": [k, 0, 0, 0, 0, 0]}, step_size=0.01 * k))
            out.append(UpdateResult(r.cam_from_model, tuple(its), step_size=0.5))
        return out


def test_iteration_level_logs_actions_and_steps(moving_box, tmp_path):
    model, poses, depths = moving_box
    data = record(tmp_path, model, frames_of(poses[:2], depths[:2]), FakeAgent(), level="iteration")
    it = data["/world/camera/objects/1/iteration"]
    assert it["iteration"] == list(range(6))
    bars = data["/actions/1/rotation/x"]["BarChart:values"]
    assert len(bars) == 6 and np.argmax(bars[1][0]["buffer"]) == 1
    assert len(data["/plots/iteration_step/1"]["Scalars:scalars"]) == 6
    assert [v[0] for v in data["/plots/step_size/1"]["Scalars:scalars"]] == [0.5, 0.5]


def test_icp_iteration_trace(moving_box, tmp_path):
    model, poses, depths = moving_box
    upd = IcpUpdater(IcpConfig(trace_iterations=True, iterations=4))
    data = record(tmp_path, model, frames_of(poses[:2], depths[:2]), upd, level="iteration")
    assert len(data["/world/camera/objects/1/iteration"]["iteration"]) >= 4


def test_bad_level():
    with pytest.raises(ValueError, match="frame"):
        RerunTracer("x", level="pixel")


def test_rerun_tracer_gets_the_id_images(moving_box, tmp_path):
    """The loop builds the instance-id images only for a tracer that asks: the Rerun tracer does."""
    model, poses, depths = moving_box
    tracer = RerunTracer("ids", save=tmp_path / "ids.rrd")
    assert tracer.wants_id_images
    seen = []
    log_frame = tracer.log_frame
    tracer.log_frame = lambda frame, rec: (seen.append(rec), log_frame(frame, rec))
    TrackingLoop({1: model}, IcpUpdater(), parse_reinit_policy("none")).track(frames_of(poses[:3], depths[:3]),
                                                                                [1], tracer)
    tracer.rec.disconnect()
    assert len(seen) == 3
    assert all(r.rendered_ids is not None and (r.rendered_ids == 1).any() for r in seen)
    assert all(r.visible_ids is not None for r in seen)
    data = read_rrd(tmp_path / "ids.rrd")
    assert len(data["/world/camera/image/rendered"]["frame"]) == 3
    assert len(data["/world/camera/image/visible"]["frame"]) == 3


def test_run_summary_document_holds_the_intervals(moving_box, tmp_path):
    from trackagent.run.sequence import RunConfig
    from trackagent.score.summary import summarise
    from trackagent.track.tracing import rows_from_records

    model, poses, depths = moving_box
    path = tmp_path / "run.rrd"
    tracer = RerunTracer("test", save=path)
    records = TrackingLoop({1: model}, IcpUpdater(), parse_reinit_policy("none")).track(
        frames_of(poses[:4], depths[:4]), [1], tracer)
    summary = summarise({"icp": rows_from_records(records)}, {"icp": 1.0}, "boxes", RunConfig(reinit="none"))
    tracer.log_summary(summary)
    tracer.rec.disconnect()
    (doc,) = read_rrd(path)["/summary"]["TextDocument:text"]
    doc = doc[0] if isinstance(doc, list) else doc
    assert "All Frames, 95 % interval" in doc and f"{summary['trackers']['icp']['all']['add_auc']:.1f}" in doc
