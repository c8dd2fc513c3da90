"""The README's runtime table and figure from alternating profile runs of two checkouts.

This machine's speed drifts by up to 2x within minutes, so a release is timed against the
previous one in alternation, in one session: run the README's profile command in each
checkout in turn, N times (the same trackers, object counts and loads), then

    python benchmarks/runtime_ab.py --new new1.json new2.json ... --old old1.json old2.json ... \
        --old-name "commit a979f70" --out docs

writes ``docs/runtime_ab.json`` (every run of both), ``docs/runtime.json`` (per tracker, objects
and load, this release's median run, with the medians of all its runs under ``runs_of_N``),
``docs/runtime.png`` (the stage plot of that median run) and ``docs/runtime_vs_objects.png``
(ms per frame against objects, idle and loaded: the paper's Fig. 4 analog), and prints the
table: the median over the runs, and the median of the run-by-run ratios new / old (each new
run against the old run before it).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from trackagent.files import write_json


def _key(run: dict) -> tuple:
    return run["tracker"], run["objects"], run["load"]


def _by_key(results: list[dict]) -> dict[tuple, list[dict]]:
    out: dict[tuple, list[dict]] = {}
    for res in results:
        for run in res["runs"]:
            out.setdefault(_key(run), []).append(run)
    return out


def median_result(results: list[dict]) -> dict:
    """One profile result of the runs' median run per (tracker, objects, load); the medians of
    every run's ms per frame and stages under ``runs_of_N``."""
    n = len(results)
    runs = []
    for key, group in _by_key(results).items():
        ms = [r["ms_per_frame"] for r in group]
        median_run = dict(group[int(np.argsort(ms)[len(ms) // 2])])
        stages = sorted({s for r in group for s in r["stages_mean_ms"]})
        median_run[f"runs_of_{n}"] = {
            "ms_per_frame": ms, "ms_per_frame_median": float(np.median(ms)),
            "stages_mean_ms_median": {s: float(np.median([r["stages_mean_ms"].get(s, 0.0) for r in group]))
                                      for s in stages}}
        runs.append(median_run)
    return {**{k: v for k, v in results[0].items() if k != "runs"}, "runs": runs}


def ratios(new: list[dict], old: list[dict]) -> dict[tuple, float]:
    """Median over i of new run i / old run i (ms per frame), per (tracker, objects, load)."""
    a, b = _by_key(new), _by_key(old)
    return {k: float(np.median([x["ms_per_frame"] / y["ms_per_frame"] for x, y in zip(a[k], b[k])]))
            for k in a if k in b}


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--new", nargs="+", type=Path, required=True, help="this release's profile JSONs")
    ap.add_argument("--old", nargs="+", type=Path, required=True, help="the previous release's, in the same order")
    ap.add_argument("--old-name", default="the previous release", help="how the notes name the old checkout")
    ap.add_argument("--machine", default="", help="the machine, for the notes (default: the JSONs' device)")
    ap.add_argument("--out", type=Path, default=Path("docs"), help="folder of runtime*.json / *.png")
    args = ap.parse_args(argv)
    new = [json.loads(p.read_text()) for p in args.new]
    old = [json.loads(p.read_text()) for p in args.old]
    if len(new) != len(old):
        raise SystemExit(f"runtime_ab: {len(new)} new runs against {len(old)} old ones (alternate them)")
    machine = args.machine or new[0]["device"]
    note = (f"{len(new)} runs of the README's profile command for {args.old_name} and for this release, "
            f"alternating old / new in one session; {machine}, {new[0]['threads']} thread(s).")
    args.out.mkdir(parents=True, exist_ok=True)
    write_json(args.out / "runtime_ab.json", {"note": note, "previous_release": old, "this_release": new})
    med = median_result(new)
    med["note"] = note + f" Per configuration this release's median run; runs_of_{len(new)}: all its runs."
    write_json(args.out / "runtime.json", med)
    from trackagent.viewers.plots import plot_profile, plot_runtime  # local: matplotlib

    plot_profile(med, args.out / "runtime.png")
    plot_runtime(med, args.out / "runtime_vs_objects.png")
    old_med = {k: float(np.median([r["ms_per_frame"] for r in g])) for k, g in _by_key(old).items()}
    rat = ratios(new, old)
    print(f"{'tracker':12s} {'objects':>7s} {'load':7s} {'new ms':>8s} {'old ms':>8s} {'new/old':>8s}")
    for run in sorted(med["runs"], key=_key):
        k = _key(run)
        print(f"{k[0]:12s} {k[1]:7d} {k[2]:7s} {run[f'runs_of_{len(new)}']['ms_per_frame_median']:8.1f} "
              f"{old_med.get(k, float('nan')):8.1f} {rat.get(k, float('nan')):8.2f}")
    print(f"wrote {args.out}/runtime_ab.json, runtime.json, runtime.png, runtime_vs_objects.png")


if __name__ == "__main__":
    main()
