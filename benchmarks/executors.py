"""The same reinit sweep on each executor (wall time, ratio to serial, identical outputs), and
the per-job overhead of an executor (no-op jobs).

    python benchmarks/executors.py --dataset ycbv-replica --scenes 48-53 --max-frames 30 \\
        --executors serial,processes:2,ray --json runs/bench_executors.json
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import shutil
import tempfile
import time
from dataclasses import replace
from pathlib import Path

from trackagent.eval.evaluate import EvalConfig
from trackagent.run.sequence import RunConfig
from trackagent.data.catalog import parse_ids
from trackagent.eval.executors import parse_executor, run_jobs
from trackagent.eval.sweep import SweepConfig, parse_sweep, run_sweep, sweep_outputs


def noop(i: int) -> int:
    return i


def overhead(label: str, n: int) -> dict:
    """Seconds to start the executor and run n no-op jobs; per-job seconds beyond start-up."""
    spec = parse_executor(label)
    t0 = time.perf_counter()
    run_jobs(spec, noop, [("warm", (0,))], lambda i, r: None)
    t_one = time.perf_counter() - t0
    t0 = time.perf_counter()
    run_jobs(spec, noop, [(f"j{i}", (i,)) for i in range(n)], lambda i, r: None)
    t_n = time.perf_counter() - t0
    return {"one_job_s": round(t_one, 3), f"{n}_jobs_s": round(t_n, 3),
            "per_job_ms": round(1000 * (t_n - t_one) / (n - 1), 2)}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--dataset", default="ycbv-replica")
    ap.add_argument("--scenes", default="48-53")
    ap.add_argument("--tracker", default="icp")
    ap.add_argument("--max-frames", type=int, default=None)
    ap.add_argument("--sweep", default="vis_min=0.3:0.9:4")
    ap.add_argument("--references", default="30")
    ap.add_argument("--executors", default="serial,processes:2,ray")
    ap.add_argument("--noop-jobs", type=int, default=200)
    ap.add_argument("--json", type=Path, default=Path("runs/bench_executors.json"))
    args = ap.parse_args()

    base = EvalConfig(dataset=args.dataset, scenes=tuple(parse_ids(args.scenes)), trackers=(args.tracker,),
                      run=RunConfig(frames="keyframes", max_frames=args.max_frames))
    cfg = SweepConfig(base=base, sweeps=(parse_sweep(args.sweep),),
                      references=tuple(int(x) for x in args.references.split(",")))
    tmp = Path(tempfile.mkdtemp(prefix="bench_exec_"))
    result = {"machine": platform.processor() or platform.machine(), "cores": os.cpu_count(),
              "command": vars(args) | {"json": str(args.json)}, "sweep": {}, "noop_overhead": {}}
    reference = None
    for label in args.executors.split(","):
        out = tmp / label.replace(":", "_")
        t0 = time.perf_counter()
        rows = run_sweep(replace(cfg, executor=parse_executor(label)), out)
        wall = time.perf_counter() - t0
        outputs = sweep_outputs(out)
        reference = reference or outputs
        result["sweep"][label] = {"wall_s": round(wall, 1), "jobs": len(rows) * len(base.scenes),
                                  "same_outputs_as_first": outputs == reference}
        print(label, result["sweep"][label], flush=True)
    first = next(iter(result["sweep"].values()))["wall_s"]
    for v in result["sweep"].values():
        v["ratio_to_first"] = round(v["wall_s"] / first, 3)
    for label in args.executors.split(","):
        result["noop_overhead"][label] = overhead(label, args.noop_jobs)
        print(label, "no-op", result["noop_overhead"][label], flush=True)
    args.json.parent.mkdir(parents=True, exist_ok=True)
    args.json.write_text(json.dumps(result, indent=2) + "\n")
    shutil.rmtree(tmp, ignore_errors=True)
    print(json.dumps(result, indent=2))


if __name__ == "__main__":
    main()
