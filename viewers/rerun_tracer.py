"""A ``Tracer`` that draws the tracker's records in Rerun (rerun-sdk 0.41).

Entity layout (3D in the camera frame under ``world/camera``, OpenCV RDF)::

    world/camera                          Transform3D world_from_cam (when the dataset has it)
    world/camera/image                    Pinhole; depth, rendered (propagated) masks, visible masks
    world/camera/objects/<id>/segment/inliers | rejected    observed points P_t
    world/camera/objects/<id>/prev_segment                  P_{t-1}
    world/camera/objects/<id>/estimate    Transform3D of the estimate (static model points below)
    world/camera/objects/<id>/gt          Transform3D of the GT (static model points below)
    world/camera/objects/<id>/iteration   estimate after each iteration (level "iteration")
    actions/<id>/<rotation|translation>/<x|y|z>  BarChart of the action distribution per axis
    plots/visibility/<id>, plots/visibility/threshold, plots/visibility/reinit/<id> (markers),
    plots/step_size/<id>, plots/p_lost/<id> (the loss detector's probability), plots/error/add_mm/<id>, plots/error/adi_mm/<id>
    events                                TextLog: reinits with trigger and values, events
    events/sequence                       static: tracker, objects, resolved config

Timelines: ``frame`` (index in the tracked sequence), ``im_id`` (dataset image id) and,
at level ``iteration``, ``iteration`` (a global counter: frame-major, one tick per step).
Only the records are used; nothing in ``trackagent`` knows this module exists.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import rerun as rr
import rerun.blueprint as rrb
from trackagent.viewers.serve import ServeConfig, WebServer

from trackagent.geometry import invert_transform
from trackagent.score.summary import table_markdown
from trackagent.track.tracing import FrameRecord, SequenceInfo

__all__ = ["RerunTracer", "open_viewer", "blueprint", "LEVELS"]

LEVELS = ("frame", "iteration")
AXES = ("x", "y", "z")

_PALETTE = np.array([[230, 25, 75], [60, 180, 75], [255, 225, 25], [0, 130, 200], [245, 130, 48],
                     [145, 30, 180], [70, 240, 240], [240, 50, 230], [210, 245, 60], [250, 190, 212]],
                    dtype=np.uint8)
_REJECTED = [120, 120, 120]


def _color(obj_id: int) -> np.ndarray:
    return _PALETTE[obj_id % len(_PALETTE)]


def open_viewer(rec: rr.RecordingStream, serve: ServeConfig | None = None) -> WebServer | None:
    """Spawn the native viewer when a display exists, else serve the web viewer (bound to
    ``serve.bind``, loopback by default) and connect ``rec`` to it.

    Returns the web server when serving, None when a native viewer was spawned. Ports
    default to $TRACKAGENT_WEB_PORT / $TRACKAGENT_GRPC_PORT or 9090 / 9876.
    """
    if os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"):
        try:
            rec.spawn()
            return None
        except Exception:  # no viewer binary: fall back to the web viewer
            pass
    server = WebServer(serve or ServeConfig.from_env())
    rec.connect_grpc(server.cfg.grpc_url)
    return server


def blueprint(obj_ids, level: str = "frame") -> rrb.Blueprint:
    """Default layout: 3D view | depth + masks, time series, events (+ action bars)."""
    series = rrb.Tabs(rrb.TimeSeriesView(origin="plots/visibility", name="visibility + reinits"),
                      rrb.TimeSeriesView(origin="plots/error", name="ADD / ADI error (mm)"),
                      rrb.TimeSeriesView(origin="plots/step_size", name="step size"),
                      rrb.TimeSeriesView(origin="plots/p_lost", name="loss probability"),
                      name="time series")
    right = [rrb.Spatial2DView(origin="world/camera/image", name="depth + masks"), series,
             rrb.Tabs(rrb.TextLogView(origin="events", name="events"),
                      rrb.TextDocumentView(origin="summary", name="run summary"))]
    if level == "iteration":
        tabs = [rrb.Grid(*[rrb.BarChartView(origin=f"actions/{oid}/{kind}/{ax}", name=f"{kind[:5]} {ax}")
                           for kind in ("rotation", "translation") for ax in AXES],
                         name=f"actions {oid}", grid_columns=3) for oid in obj_ids]
        right.insert(2, rrb.Tabs(*tabs, name="actions"))
    return rrb.Blueprint(rrb.Horizontal(rrb.Spatial3DView(origin="world", name="3D"),
                                        rrb.Vertical(*right), column_shares=[3, 2]),
                         collapse_panels=True)


class RerunTracer:
    """Logs every record of the tracker to a Rerun recording stream.

    ``level="frame"`` logs per frame; ``"iteration"`` also logs every alignment iteration
    (estimate, action distributions, step size).
    """

    wants_id_images = True
    """The loop builds the frames' instance-id images for it (drawn as segmentation images)."""

    def __init__(self, name: str = "trackagent", save: str | Path | None = None, viz: bool = False,
                 level: str = "frame", recording: rr.RecordingStream | None = None,
                 serve: ServeConfig | None = None):
        if level not in LEVELS:
            raise ValueError(f"viz level must be one of {LEVELS}, got {level!r}")
        self.level = level
        self.rec = recording or rr.RecordingStream("trackagent", recording_id=name)
        self.url = None
        self.server: WebServer | None = None
        self.save_path = save
        if viz:
            self.server = open_viewer(self.rec, serve)
            self.url = self.server.cfg.url if self.server else None
        if save is not None:
            if viz:
                self.rec.set_sinks(rr.GrpcSink(self.server.cfg.grpc_url) if self.server else rr.GrpcSink(),
                                   rr.FileSink(str(save)))
            else:
                self.rec.save(str(save))
        self._models: dict = {}
        self._vis_threshold: float | None = None
        self._step_threshold: float | None = None
        self._iteration = 0
        self._static_camera = False

    # -- sequence ---------------------------------------------------------------------

    def start_sequence(self, info: SequenceInfo, models: dict) -> None:
        rec = self.rec
        self._models = models
        self.rec.send_blueprint(blueprint(info.obj_ids, self.level))
        policy = info.policy
        self._vis_threshold = policy.visibility_threshold if policy is not None else None
        self._step_threshold = policy.step_threshold if policy is not None else None
        self._p_threshold = policy.detector_threshold if policy is not None else None
        rec.log("world", rr.ViewCoordinates.RDF, static=True)
        rec.log("world/camera/image/rendered", rr.AnnotationContext(
            [(oid, f"{oid}: {getattr(m, 'name', oid)}", tuple(int(c) for c in _color(oid)))
             for oid, m in models.items()]), static=True)
        rec.log("world/camera/image/visible", rr.AnnotationContext(
            [(oid, f"{oid} visible", (255, 255, 255)) for oid in models]), static=True)
        # static data would shadow the temporal entries of the same entity: use a child
        rec.log("events/sequence", rr.TextLog(f"scene {info.scene_id}: tracker {info.tracker}, objects "
                                              f"{list(info.obj_ids)}, config {info.config}"), static=True)
        for oid, m in models.items():
            base = f"world/camera/objects/{oid}"
            rec.log(f"{base}/estimate/model", rr.Points3D(m.points, colors=_color(oid), radii=0.001),
                    static=True)
            rec.log(f"{base}/gt/model", rr.Points3D(m.points, colors=[200, 200, 200], radii=0.0007),
                    static=True)
            rec.log(f"plots/visibility/reinit/{oid}", rr.SeriesPoints(colors=[255, 0, 0], markers="cross",
                                                           marker_sizes=6.0, names=f"reinit {oid}"),
                    static=True)
            if self.level == "iteration":
                rec.log(f"{base}/iteration/model", rr.Points3D(m.points, colors=[255, 255, 255],
                                                               radii=0.0006), static=True)
        if self._vis_threshold is not None:
            rec.log("plots/visibility/threshold", rr.SeriesLines(colors=[255, 0, 0], widths=1.0,
                                                                 names="reinit threshold"), static=True)
        if self._step_threshold is not None:
            rec.log("plots/step_size/threshold", rr.SeriesLines(colors=[255, 0, 0], widths=1.0,
                                                                names="step threshold"), static=True)
        if self._p_threshold is not None:
            rec.log("plots/p_lost/threshold", rr.SeriesLines(colors=[255, 0, 0], widths=1.0,
                                                             names="reinit threshold"), static=True)

    def end_sequence(self) -> None:
        self.rec.flush()

    def log_summary(self, summary: dict) -> None:
        """The run's result table — AUCs with their 95 % intervals, the spread over seeds,
        paired differences (``table_markdown``) — as a Markdown document at ``summary``."""
        self.rec.log("summary", rr.TextDocument(table_markdown(summary), media_type=rr.MediaType.MARKDOWN),
                     static=True)
        self.rec.flush()

    # -- frames -----------------------------------------------------------------------

    def _log_camera(self, frame) -> None:
        rec = self.rec
        cam = frame.camera
        if cam.cam_from_world is not None:
            w = invert_transform(cam.cam_from_world)
            rec.log("world/camera", rr.Transform3D(translation=w[:3, 3], mat3x3=w[:3, :3]))
        h, w_ = frame.depth.shape
        if not self._static_camera:
            rec.log("world/camera/image", rr.Pinhole(image_from_camera=cam.K, width=w_, height=h,
                                                     image_plane_distance=0.3), static=True)
            self._static_camera = True
        rec.log("world/camera/image/depth", rr.DepthImage(frame.depth, meter=1.0))
        color = getattr(frame, "color", None)
        if color is not None:  # shown beside the depth, never used to track
            rec.log("world/camera/image/color", rr.Image(color))

    def log_frame(self, frame, record: FrameRecord) -> None:
        rec = self.rec
        rr.set_time("frame", sequence=record.index, recording=rec)
        rr.set_time("im_id", sequence=record.im_id, recording=rec)
        self._log_camera(frame)
        if record.rendered_ids is not None:
            rec.log("world/camera/image/rendered", rr.SegmentationImage(record.rendered_ids, opacity=0.4))
        if record.visible_ids is not None:
            rec.log("world/camera/image/visible", rr.SegmentationImage(record.visible_ids, opacity=0.25))
        if self._vis_threshold is not None:
            rec.log("plots/visibility/threshold", rr.Scalars([self._vis_threshold]))
        if self._step_threshold is not None:
            rec.log("plots/step_size/threshold", rr.Scalars([self._step_threshold]))
        if self._p_threshold is not None:
            rec.log("plots/p_lost/threshold", rr.Scalars([self._p_threshold]))
        for o in record.objects:
            self._log_object(record, o)

    def _log_object(self, record: FrameRecord, o) -> None:
        rec = self.rec
        oid = o.obj_id
        base = f"world/camera/objects/{oid}"
        if o.segment is not None:
            inl = o.segment_inliers if o.segment_inliers is not None else np.ones(len(o.segment), bool)
            rec.log(f"{base}/segment/inliers", rr.Points3D(o.segment[inl], colors=_color(oid) // 2 + 100,
                                                           radii=0.0015))
            rec.log(f"{base}/segment/rejected", rr.Points3D(o.segment[~inl], colors=_REJECTED, radii=0.0015))
        else:
            rec.log(f"{base}/segment", rr.Clear(recursive=True))
        if o.prev_segment is not None:
            rec.log(f"{base}/prev_segment", rr.Points3D(o.prev_segment, colors=[90, 90, 200], radii=0.001))
        else:
            rec.log(f"{base}/prev_segment", rr.Clear(recursive=False))
        finite = np.isfinite(o.cam_from_model).all()
        if finite:
            T = o.cam_from_model
            rec.log(f"{base}/estimate", rr.Transform3D(translation=T[:3, 3], mat3x3=T[:3, :3]))
        if o.cam_from_model_gt is not None:
            g = o.cam_from_model_gt
            rec.log(f"{base}/gt", rr.Transform3D(translation=g[:3, 3], mat3x3=g[:3, :3]))
            if finite:  # the errors the loop computed: the same numbers as records.csv and summary.json
                rec.log(f"plots/error/add_mm/{oid}", rr.Scalars([o.add_mm]))
                rec.log(f"plots/error/adi_mm/{oid}", rr.Scalars([o.adi_mm]))
        if np.isfinite(o.visibility):
            rec.log(f"plots/visibility/{oid}", rr.Scalars([o.visibility]))
        step = o.step_size_avg
        if step is not None:
            rec.log(f"plots/step_size/{oid}", rr.Scalars([float(step)]))
        if o.p_lost is not None:
            rec.log(f"plots/p_lost/{oid}", rr.Scalars([float(o.p_lost)]))
        if o.reinit:
            rec.log(f"plots/visibility/reinit/{oid}", rr.Scalars([o.visibility if np.isfinite(o.visibility) else 0.0]))
            level = "INFO" if o.reinit_reason == "init" else "WARN"
            rec.log("events", rr.TextLog(
                f"frame {record.index} (im {record.im_id}) object {oid}: reinit ({o.reinit_reason}); "
                f"visibility after {o.visibility:.2f}", level=level))
        if o.event:
            rec.log("events", rr.TextLog(f"frame {record.index} (im {record.im_id}) object {oid}: "
                                         f"{o.event} ({o.n_points} observed points)", level="WARN"))
        if self.level == "iteration" and o.iterations:
            self._log_iterations(record, o)

    def _log_iterations(self, record: FrameRecord, o) -> None:
        rec = self.rec
        oid = o.obj_id
        base = f"world/camera/objects/{oid}/iteration"
        for it in o.iterations:
            rr.set_time("iteration", sequence=self._iteration, recording=rec)
            self._iteration += 1
            T = it.cam_from_model
            if np.isfinite(T).all():
                rec.log(base, rr.Transform3D(translation=T[:3, 3], mat3x3=T[:3, :3]))
            for kind in ("rotation", "translation"):
                probs = it.info.get(f"{kind}_probs")
                if probs is not None:
                    for ax, p in zip(AXES, np.asarray(probs)):
                        rec.log(f"actions/{oid}/{kind}/{ax}", rr.BarChart(
                            p, abscissa=it.info.get(f"{kind}_steps")))
            if it.step_size is not None:
                rec.log(f"plots/iteration_step/{oid}", rr.Scalars([float(it.step_size)]))
            if "action" in it.info:
                rec.log("events", rr.TextLog(f"frame {record.index} object {oid} step {it.iteration}: "
                                             f"action {it.info['action']}", level="DEBUG"))
        rec.reset_time()
        rr.set_time("frame", sequence=record.index, recording=rec)
        rr.set_time("im_id", sequence=record.im_id, recording=rec)

    # -- CLI helpers ----------------------------------------------------------------

    def finish(self, console, serve: bool | None = None, seconds: float | None = None) -> None:
        """Tell the user where to look. With a web viewer: keep serving until Ctrl+C when
        ``serve`` (default: stdin is a terminal), for at most ``seconds`` when given."""
        if self.save_path is not None:
            console.print(f"recording saved to {self.save_path} (view it with `trackagent view {self.save_path}`)",
                          soft_wrap=True, highlight=False, markup=False)
        try:
            if self.url:
                import sys

                keep = serve if serve is not None else sys.stdin.isatty()
                if keep:
                    limit = f" for {seconds:g} s" if seconds else ""
                    console.print(f"serving the web viewer at {self.url}{limit}; press Ctrl+C to stop")
                    self.server.wait(seconds or None)
                else:
                    console.print("web viewer stopped (no terminal on stdin): pass --serve to keep it up, "
                                  "or --save FILE.rrd to view later")
        finally:
            self.close()

    def close(self) -> None:
        """Flush and disconnect the recording, stop the web viewer (if any)."""
        self.rec.flush()
        self.rec.disconnect()
        if self.server is not None:
            self.server.stop()
            self.server = None
