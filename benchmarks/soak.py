"""Soak benchmark: track every frame of one long replica video and watch resident memory.

For each tracker, the whole sequence is tracked into a run directory (``track_to_dir``, the
code path of ``trackagent track``) while the resident set size (RSS) of this process is
sampled every ``--every`` frames. With ``--interrupt-at K`` the run sends itself a real
SIGINT at frame K (the Ctrl-C path: records flushed, ``status: interrupted``), then resumes
in the same process (``track --resume``'s path) to the end; the report checks that every
frame of the sequence is in ``records.csv`` exactly once. ``--compare`` also tracks the
sequence uninterrupted and reports the difference of the AUCs.

    python benchmarks/soak.py --dataset ycbv-replica --scene 48 --frames all \\
        --trackers trackagent,icp --interrupt-at 1000 --json runs/soak.json --plot runs/soak.png
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import signal
import sys
import time
from pathlib import Path


def rss_mb() -> float:
    """Resident set size of this process now, MiB (Linux /proc)."""
    with open("/proc/self/statm") as f:
        pages = int(f.read().split()[1])
    return pages * os.sysconf("SC_PAGE_SIZE") / 2**20


class Soak:
    """A tracer: RSS every ``every`` frames; a real SIGINT to this process at ``interrupt_at``."""

    def __init__(self, every: int, interrupt_at: int | None = None, samples: list | None = None):
        self.every, self.interrupt_at = every, interrupt_at
        self.samples = samples if samples is not None else []
        self.t0 = time.perf_counter()

    def start_sequence(self, info, models) -> None:
        pass

    def log_frame(self, frame, record) -> None:
        i = record.index
        if i % self.every == 0:
            self.samples.append({"frame": i, "rss_mb": round(rss_mb(), 1),
                                 "elapsed_s": round(time.perf_counter() - self.t0, 1)})
        if self.interrupt_at is not None and i == self.interrupt_at:
            os.kill(os.getpid(), signal.SIGINT)  # delivered as KeyboardInterrupt right here

    def end_sequence(self) -> None:
        pass


def _plan(args, tracker: str):
    from trackagent.run.sequence import RunConfig, plan_sequence
    from trackagent.data.catalog import open_dataset

    cfg = RunConfig(tracker=tracker, frames=args.frames, reinit=args.reinit,
                    max_frames=None if args.max_frames in (None, 0) else args.max_frames)
    return plan_sequence(open_dataset(args.dataset), args.scene, cfg)


def soak_one(args, tracker: str, out: Path) -> dict:
    from trackagent.run.rundir import RunInterrupted, clear_run_dir, read_config
    from trackagent.score.records import read_records

    run_dir = clear_run_dir(out / f"{tracker}_soak")
    plan = _plan(args, tracker)
    n = len(plan.frame_ids)
    samples: list = []
    t0 = time.perf_counter()
    interrupted = None
    try:
        summary = _track(plan, run_dir, Soak(args.every, args.interrupt_at, samples))
    except RunInterrupted as exc:
        interrupted = {"message": str(exc), "status": read_config(run_dir)["status"],
                       "frames_on_disk": len({r.index for r in read_records(run_dir / "records.csv")})}
        print(f"{tracker}: {exc}; resuming", file=sys.stderr)
        summary = _track(_plan(args, tracker), run_dir, Soak(args.every, None, samples), resume=True)
    wall = time.perf_counter() - t0
    rows = read_records(run_dir / "records.csv")
    per_obj = {}
    for r in rows:
        per_obj.setdefault(r.obj_id, []).append(r.index)
    complete = all(sorted(v) == list(range(n)) for v in per_obj.values())
    im_ok = all([r.im_id for r in rows if r.obj_id == oid] == plan.frame_ids for oid in per_obj)
    t = summary["trackers"][tracker]
    out_d = {"tracker": tracker, "frames": n, "objects": sorted(per_obj), "wall_s": round(wall, 1),
             "ms_per_frame": t["ms_per_frame"], "add_auc": t["all"]["add_auc"], "adi_auc": t["all"]["adi_auc"],
             "reinits": t["reinits"], "rss": samples,
             "rss_growth_mb": round(samples[-1]["rss_mb"] - samples[1]["rss_mb"], 1) if len(samples) > 2 else None,
             "interrupted": interrupted, "every_frame_once": complete and im_ok,
             "status": read_config(run_dir)["status"]}
    if args.compare:
        ref_dir = clear_run_dir(out / f"{tracker}_uninterrupted")
        ref = _track(_plan(args, tracker), ref_dir, None)["trackers"][tracker]
        out_d["uninterrupted"] = {"add_auc": ref["all"]["add_auc"], "adi_auc": ref["all"]["adi_auc"],
                                  "reinits": ref["reinits"], "ms_per_frame": ref["ms_per_frame"]}
    return out_d


def _track(plan, run_dir, tracer, resume=False):
    from trackagent.run.sequence import track_to_dir
    from trackagent.runtime import provenance

    return track_to_dir(plan, run_dir, tracer, resume=resume, provenance=provenance())


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--dataset", default="ycbv-replica", help="Dataset name or BOP root.")
    ap.add_argument("--scene", type=int, default=48, help="Scene id (replica 48 has 2,949 frames).")
    ap.add_argument("--frames", default="all", help="all | keyframes.")
    ap.add_argument("--max-frames", type=int, default=None, help="Track at most N frames (default: all).")
    ap.add_argument("--trackers", default="trackagent,icp", help="Comma-separated trackers.")
    ap.add_argument("--reinit", default="every:30", help="Reinit policy.")
    ap.add_argument("--every", type=int, default=100, help="Sample RSS every N frames.")
    ap.add_argument("--interrupt-at", type=int, default=None, help="Send SIGINT at frame K, then resume.")
    ap.add_argument("--compare", action="store_true", help="Also track uninterrupted and compare the AUCs.")
    ap.add_argument("--threads", type=int, default=1, help="Torch CPU threads.")
    ap.add_argument("--out", default="runs/soak", help="Directory for the run directories.")
    ap.add_argument("--json", default="runs/soak.json", help="Write the report here.")
    ap.add_argument("--plot", default=None, help="Also plot RSS against frames (PNG).")
    args = ap.parse_args(argv)
    # a shell's background job starts with SIGINT ignored; the self-sent SIGINT must arrive
    signal.signal(signal.SIGINT, signal.default_int_handler)

    from trackagent.runtime import provenance, set_threads

    set_threads(args.threads)
    out = Path(args.out)
    report = {"command": sys.argv, "provenance": provenance(), "dataset": args.dataset, "scene": args.scene,
              "frames": args.frames, "reinit": args.reinit,
              "peak_rss_mb": None, "trackers": {}}
    for name in [t.strip() for t in args.trackers.split(",") if t.strip()]:
        r = soak_one(args, name, out)
        report["trackers"][name] = r
        print(f"{name}: {r['frames']} frames, {r['ms_per_frame']:.1f} ms/frame, RSS "
              f"{r['rss'][0]['rss_mb']:.0f} -> {r['rss'][-1]['rss_mb']:.0f} MiB, every frame once: "
              f"{r['every_frame_once']}, ADD/ADI {r['add_auc']:.1f}/{r['adi_auc']:.1f}", file=sys.stderr)
    report["peak_rss_mb"] = round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024, 1)
    Path(args.json).parent.mkdir(parents=True, exist_ok=True)
    Path(args.json).write_text(json.dumps(report, indent=1))
    if args.plot:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        fig, ax = plt.subplots(figsize=(7, 3.5))
        for name, r in report["trackers"].items():
            ax.plot([s["frame"] for s in r["rss"]], [s["rss_mb"] for s in r["rss"]], marker=".", label=name)
            if r["interrupted"]:
                ax.axvline(args.interrupt_at, ls=":", c="grey")
        ax.set_xlabel("frame")
        ax.set_ylabel("RSS (MiB)")
        ax.set_title(f"soak: scene {args.scene}, {args.frames} frames (dotted: SIGINT + resume)")
        ax.legend()
        fig.tight_layout()
        fig.savefig(args.plot, dpi=110)
    print(f"wrote {args.json}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
