"""Cost of Rerun instrumentation: ms/frame of the tracking loop without a tracer, with the
RerunTracer at level "frame" and at level "iteration" (recording to an .rrd file).

    python benchmarks/viz_overhead.py --dataset data/ycbv-synth --scene 48 --frames 60 --json viz_overhead.json
"""

from __future__ import annotations

import argparse
import json
import platform
import tempfile
import time
from pathlib import Path

import torch

from trackagent.run.sequence import RunConfig, plan_sequence, run_plan
from trackagent.run.registry import make_updater
from trackagent.data.catalog import open_dataset
from trackagent.viewers.rerun_tracer import RerunTracer


def timed(ds, scene, cfg, tracer, trace_iterations):
    plan = plan_sequence(ds, scene, cfg, updater=make_updater(cfg.tracker, trace_iterations=trace_iterations))
    t0 = time.perf_counter()
    run = run_plan(plan, tracer)
    if tracer is not None:
        tracer.rec.flush()
        tracer.rec.disconnect()
    return 1000 * (time.perf_counter() - t0) / len(run.records)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--dataset", default="ycbv-synth")
    ap.add_argument("--scene", type=int, default=48)
    ap.add_argument("--frames", type=int, default=60)
    ap.add_argument("--json", type=Path, default=Path("viz_overhead.json"))
    a = ap.parse_args()
    ds = open_dataset(a.dataset)
    cfg = RunConfig(frames="all", max_frames=a.frames, reinit="every:30")
    timed(ds, a.scene, RunConfig(frames="all", max_frames=3), None, False)  # warm-up
    out = {"machine": platform.processor() or platform.machine(), "threads": torch.get_num_threads(),
           "frames": a.frames, "dataset": a.dataset, "scene": a.scene}
    with tempfile.TemporaryDirectory() as tmp:
        out["none_ms_per_frame"] = timed(ds, a.scene, cfg, None, False)
        out["frame_ms_per_frame"] = timed(ds, a.scene, cfg, RerunTracer("b1", save=Path(tmp) / "f.rrd"), False)
        out["iteration_ms_per_frame"] = timed(
            ds, a.scene, cfg, RerunTracer("b2", save=Path(tmp) / "i.rrd", level="iteration"), True)
    out["frame_slowdown"] = out["frame_ms_per_frame"] / out["none_ms_per_frame"]
    out["iteration_slowdown"] = out["iteration_ms_per_frame"] / out["none_ms_per_frame"]
    a.json.write_text(json.dumps(out, indent=2))
    print(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
