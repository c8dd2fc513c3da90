"""The agent's compiled frame (``agent.kernel.agent_frame``) of another checkout against this
one's, in one process: both modules loaded side by side and called in turn on the same inputs
(those the bench scenes' tracking captured), so the machine's drift (up to 2x within minutes
on the 2-core dev machine) hits both alike. Prints per object count the median ms per frame of
each and whether their outputs are bit for bit the same.

    python benchmarks/kernel_ab.py --previous ../old-checkout/trackagent/agent/kernel.py [--objects 1,2,5,8] [--json out.json]
"""

from __future__ import annotations

import argparse
import importlib.util
import time

import numpy as np
import torch

from trackagent.files import write_json


def _captured_inputs(n: int, frames: int) -> list[tuple]:
    """The ``agent_frame`` arguments of tracking a bench scene of ``n`` objects from GT."""
    from trackagent.agent import kernel
    from trackagent.data.objects import ycbv_object
    from trackagent.eval.bench import bench_scene
    from trackagent.run.registry import make_updater
    from trackagent.track.loop import TrackerConfig, TrackingLoop
    from trackagent.track.reinit import GtSource, ReinitPolicy

    calls, own = [], kernel.agent_frame

    class Capture:  # what the updater calls instead, while the scene is tracked
        signatures = True
        __name__ = "agent_frame"

        def __call__(self, *args):
            calls.append(args)
            return own(*args)

    kernel.agent_frame = Capture()
    try:
        obj_ids, scene = bench_scene(n, frames, 0)
        TrackingLoop({o: ycbv_object(o) for o in obj_ids}, make_updater("trackagent"), ReinitPolicy(), GtSource(),
                     config=TrackerConfig()).track(scene, obj_ids)
    finally:
        kernel.agent_frame = own
    return calls


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--previous", required=True, help="another checkout's trackagent/agent/kernel.py")
    ap.add_argument("--objects", default="1,2,5,8")
    ap.add_argument("--rounds", type=int, default=15)
    ap.add_argument("--json", default=None)
    args = ap.parse_args()
    torch.set_num_threads(1)
    from threadpoolctl import threadpool_limits

    threadpool_limits(1)
    from trackagent.agent import kernel

    spec = importlib.util.spec_from_file_location("previous_kernel", args.previous)
    previous = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(previous)
    out = {}
    for n in (int(x) for x in args.objects.split(",")):
        calls = _captured_inputs(n, 8)[-4:]
        same = all(np.array_equal(x, y) for x, y in zip(previous.agent_frame(*calls[-1]), kernel.agent_frame(*calls[-1])))
        times = {"previous": [], "this": []}
        for _ in range(args.rounds):
            for name, fn in (("previous", previous.agent_frame), ("this", kernel.agent_frame)):
                t0 = time.perf_counter()
                for c in calls:
                    fn(*c)
                times[name].append((time.perf_counter() - t0) / len(calls) * 1e3)
        row = {k: float(np.median(v)) for k, v in times.items()}
        out[n] = {**row, "ratio": row["this"] / row["previous"], "identical": same}
        print(f"{n} objects: previous {row['previous']:.2f} ms, this {row['this']:.2f} ms, "
              f"ratio {out[n]['ratio']:.2f}, outputs identical {same}")
    if args.json:
        write_json(args.json, out)


if __name__ == "__main__":
    main()
