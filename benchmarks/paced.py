"""The tracking loop fed at a sensor's rate: each frame of the bench's synthetic scene handed to
``TrackingSession.step`` on a 30 Hz clock (as a live depth camera would), the step's wall time
and render stage with the next frame's masks submitted at the end of a frame (the default) and
without (``TrackingLoop.prefetch_masks = False``), alternating.

    python benchmarks/paced.py --objects 5 --tracker trackagent [--hz 30] [--frames 30] [--repeats 2]
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import torch

from trackagent.data.objects import ycbv_object
from trackagent.eval.bench import bench_scene
from trackagent.run.registry import make_updater
from trackagent.track.loop import TrackerConfig, TrackingLoop
from trackagent.track.reinit import GtSource, ReinitPolicy


def paced_run(updater, obj_ids, frames, prefetch: bool, hz: float, warmup: int = 3) -> tuple[float, float]:
    """Median step ms and median render-stage ms of one paced pass over ``frames``."""
    loop = TrackingLoop({o: ycbv_object(o) for o in obj_ids}, updater, ReinitPolicy(), GtSource(),
                        config=TrackerConfig())
    loop.prefetch_masks = prefetch
    session = loop.start(obj_ids)
    steps, renders = [], []
    due = time.perf_counter()
    try:
        for k, frame in enumerate(frames):
            due += 1.0 / hz
            while time.perf_counter() < due:  # the sensor's next frame is not there yet
                time.sleep(0.0005)
            t = time.perf_counter()
            rec = session.step(frame)
            if k >= warmup:
                steps.append((time.perf_counter() - t) * 1000)
                renders.append(rec.timings_ms["render"])
    finally:
        session.close()
    return float(np.median(steps)), float(np.median(renders))


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--objects", type=int, default=5)
    ap.add_argument("--tracker", default="trackagent")
    ap.add_argument("--hz", type=float, default=30.0)
    ap.add_argument("--frames", type=int, default=30)
    ap.add_argument("--repeats", type=int, default=2)
    args = ap.parse_args(argv)
    torch.set_num_threads(1)
    obj_ids, frames = bench_scene(args.objects, args.frames, 0)
    updater = make_updater(args.tracker)
    for _ in range(args.repeats):
        for prefetch in (False, True):
            step, render = paced_run(updater, obj_ids, frames, prefetch, args.hz)
            print(f"{args.tracker} x{args.objects} at {args.hz:g} Hz, prefetch {'on ' if prefetch else 'off'}: "
                  f"step {step:.1f} ms, render stage {render:.2f} ms (medians)")


if __name__ == "__main__":
    main()
