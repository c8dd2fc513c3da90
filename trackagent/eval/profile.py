"""The runtime profile (``trackagent bench --profile``): where every millisecond of one frame
goes, per tracker, object count and machine load.

The bench's synthetic scenes (``trackagent.eval.bench``) are tracked from the ground truth
with the stage marks of ``trackagent.timing`` active: the loop's (render, visibility, segment,
sampling, id images, update, the ADD / ADI errors against the ground truth) and the updaters' own (the agent: inputs, target normals, plane
terms, grid lookups, nearest neighbours, the per-point MLP, segmentation and policy heads,
the Gauss-Newton solves and motions, the actions; ICP: its registration calls, compiled or Open3D's). Each
mark records its *self* time, so a frame's stages add up to its wall time; what no mark
covers is ``loop_other``. "loaded" runs the same frames while one other CPU-bound process (a
Python busy loop started here) competes for the cores.

For a torch updater (an agent, ``gn``), one more frame runs under ``torch.profiler``: the
number of torch operations per frame and the time spent inside them; the rest of the
updater's time is Python and dispatch overhead (an updater without torch ops, ICP, reports
none).
"""

from __future__ import annotations

import os
import subprocess
import sys
import time
from collections import defaultdict
from dataclasses import asdict, dataclass
from typing import Callable

import numpy as np
import torch
from torch.profiler import ProfilerActivity, profile

from trackagent.data.objects import ycbv_object
from trackagent.eval.bench import bench_scene, device_name
from trackagent.timing import Sections, record
from trackagent.track.loop import TrackerConfig, TrackingLoop
from trackagent.track.reinit import GtSource, ReinitPolicy

__all__ = ["ProfileConfig", "run_profile", "busy_process", "LOADS"]

LOADS = ("idle", "loaded")


@dataclass(frozen=True)
class ProfileConfig:
    """What ``run_profile`` measures."""

    trackers: tuple[str, ...] = ("trackagent", "icp")
    """Tracker names (``trackagent.run.registry``)."""
    objects: tuple[int, ...] = (1, 5)
    """Numbers of objects tracked together."""
    loads: tuple[str, ...] = LOADS
    """idle | loaded (one other CPU-bound process running)."""
    frames: int = 10
    """Frames timed per (tracker, objects, load), after the warm-up."""
    warmup: int = 3
    """Frames tracked before timing starts."""
    threads: int = 1
    """Torch CPU threads."""
    seed: int = 0
    """Scene seed."""
    mask_scale: int = 1
    """``TrackerConfig.mask_scale``: masks rendered at 1/N resolution."""
    torch_ops: bool = True
    """Also profile one frame of each torch updater (agents, ``gn``) with ``torch.profiler``
    (op count, time in ops)."""

    def __post_init__(self):
        bad = [x for x in self.loads if x not in LOADS]
        if bad:
            raise ValueError(f"unknown load {bad[0]!r}: use {' or '.join(LOADS)}")


def busy_process() -> subprocess.Popen:
    """One CPU-bound process (a Python busy loop) to load the machine; terminate it after."""
    return subprocess.Popen([sys.executable, "-c", "while True: pass"], stdin=subprocess.DEVNULL,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)


def _leaf(path: str) -> str:
    return path.rsplit("/", 1)[-1]


def _torch_ops(session, frame) -> dict:
    """One frame under torch.profiler: top-level torch ops of the frame, their count and total
    time, against the update's wall time in the same frame."""
    with record(Sections()) as rec, profile(activities=[ProfilerActivity.CPU]) as prof:
        session.step(frame)
    events = [e for e in prof.events() if e.cpu_parent is None and e.name.startswith("aten::")]
    by_name: dict[str, list] = defaultdict(lambda: [0, 0.0])
    for e in events:
        by_name[e.name][0] += 1
        by_name[e.name][1] += e.cpu_time_total / 1000.0
    update_ms = sum(v for k, v in rec.ms.items() if k == "update" or k.startswith("update/"))
    ops_ms = sum(v[1] for v in by_name.values())
    top = sorted(by_name.items(), key=lambda kv: -kv[1][1])[:12]
    return {"ops": len(events), "ops_ms": ops_ms, "update_ms_profiled": update_ms,
            "overhead_ms_profiled": max(update_ms - ops_ms, 0.0),
            "top_ops": {k: {"calls": n, "ms": ms} for k, (n, ms) in top}}


def _profile_one(updater, n: int, frames: list, obj_ids, warmup: int, torch_ops: bool, mask_scale: int) -> dict:
    tracker = TrackingLoop({o: ycbv_object(o) for o in obj_ids}, updater, ReinitPolicy(), GtSource(),
                           config=TrackerConfig(mask_scale=mask_scale))
    session = tracker.start(obj_ids)
    per_frame: list[dict[str, float]] = []
    totals: list[float] = []
    try:
        for k, frame in enumerate(frames):
            rec = Sections()
            with record(rec):
                fr = session.step(frame)
            if k < warmup:
                continue
            ms = rec.snapshot()
            ms["loop_other"] = max(fr.timings_ms["total"] - sum(ms.values()), 0.0)
            per_frame.append(ms)
            totals.append(fr.timings_ms["total"])
        ops = _torch_ops(session, frames[-1]) if torch_ops else None
        if ops is not None and ops["ops"] == 0:  # no torch in this updater (ICP)
            ops = None
    finally:
        session.close()
    paths = sorted({p for f in per_frame for p in f})
    table = {p: np.array([f.get(p, 0.0) for f in per_frame]) for p in paths}
    stages: dict[str, np.ndarray] = defaultdict(lambda: np.zeros(len(per_frame)))
    for p, v in table.items():
        stages[_leaf(p)] = stages[_leaf(p)] + v
    out = {"ms_per_frame": float(np.median(totals)), "ms_per_frame_mean": float(np.mean(totals)),
           "frames": len(totals),
           "stages_mean_ms": {k: float(v.mean()) for k, v in sorted(stages.items(), key=lambda kv: -kv[1].mean())},
           "stages_median_ms": {k: float(np.median(v)) for k, v in stages.items()},
           "sections_mean_ms": {p: float(v.mean()) for p, v in table.items()}}
    if ops is not None:
        out["torch_ops"] = ops
    return out


def run_profile(cfg: ProfileConfig, make_updater: Callable[[str], object],
                progress: Callable[[int, int], None] | None = None) -> dict:
    """Profile every (load, tracker, objects) of ``cfg``; ``make_updater(name)`` builds a pose
    updater. Returns ``{"device", "threads", "config", "runs": [{"tracker", "objects", "load",
    "loadavg_before", "loadavg_after", "ms_per_frame", "stages_mean_ms", ...}]}``; stage
    times are per frame, self times (they add up to ``ms_per_frame_mean``)."""
    torch.set_num_threads(cfg.threads)
    updaters = {name: make_updater(name) for name in cfg.trackers}
    scenes = {n: bench_scene(n, cfg.frames + cfg.warmup, cfg.seed) for n in cfg.objects}
    out = {"device": device_name("cpu"), "threads": cfg.threads, "config": asdict(cfg), "runs": []}
    total = len(cfg.loads) * len(cfg.trackers) * len(cfg.objects)
    for load in cfg.loads:
        busy = busy_process() if load == "loaded" else None
        try:
            if busy is not None:
                time.sleep(1.0)  # let it take its core
            for name, updater in updaters.items():
                for n in cfg.objects:
                    obj_ids, frames = scenes[n]
                    before = os.getloadavg()
                    res = _profile_one(updater, n, frames, obj_ids, cfg.warmup, cfg.torch_ops, cfg.mask_scale)
                    out["runs"].append({"tracker": name, "objects": n, "load": load,
                                        "loadavg_before": [round(x, 2) for x in before],
                                        "loadavg_after": [round(x, 2) for x in os.getloadavg()], **res})
                    if progress:
                        progress(len(out["runs"]), total)
        finally:
            if busy is not None:
                busy.terminate()
                busy.wait(timeout=10)
    return out
