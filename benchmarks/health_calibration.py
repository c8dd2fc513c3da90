"""The health line's "judged lost" test against ground truth: for records tables with GT, the
share of tracked and of lost object-frames (ADI over ``--lost-fraction`` of the object's
diameter) that ``proj_front`` above each threshold calls lost, with precision and recall.
Reinit frames are left out (their pose is the reinit source's).

    python benchmarks/health_calibration.py --name synth_train runs/calib/records_{ref,trackagent,icp}.csv \\
        --json docs/health_calibration.json
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from trackagent.data.objects import ycbv_table
from trackagent.files import write_json
from trackagent.score.health import LOST_FRONT
from trackagent.score.records import read_records

THRESHOLDS = (0.1, LOST_FRONT, 0.2, 0.3)


def calibration(paths, lost_fraction: float = 0.1, thresholds=THRESHOLDS) -> dict:
    diam = {o: float(e["diameter_mm"]) for o, e in ycbv_table().items()}
    rows = [r for p in paths for r in read_records(p) if r.signals and not r.reinit and np.isfinite(r.adi_mm)]
    front = np.array([r.signals.get("proj_front", np.nan) for r in rows])
    ok = np.isfinite(front)
    lost = np.array([r.adi_mm > lost_fraction * diam[r.obj_id] for r in rows]) & ok
    tracked = ok & ~lost
    out = {"records": [str(p) for p in paths], "object_frames": int(ok.sum()), "lost": int(lost.sum()),
           "lost_fraction": lost_fraction, "thresholds": []}
    for tau in thresholds:
        fire = ok & (front > tau)
        tp = int((fire & lost).sum())
        out["thresholds"].append({"proj_front_above": tau, "judged_lost": int(fire.sum()),
                                  "precision": tp / max(int(fire.sum()), 1), "recall": tp / max(int(lost.sum()), 1),
                                  "tracked_judged_lost": float((fire & tracked).sum() / max(int(tracked.sum()), 1))})
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("records", nargs="+", type=Path)
    ap.add_argument("--name", required=True, help="The key of this set in the JSON (e.g. synth_train).")
    ap.add_argument("--lost-fraction", type=float, default=0.1)
    ap.add_argument("--json", type=Path, help="Add the result under --name to this JSON file.")
    args = ap.parse_args()
    res = calibration(args.records, args.lost_fraction)
    for t in res["thresholds"]:
        print(f"{args.name}: proj_front > {t['proj_front_above']:g}: {t['judged_lost']} judged lost, precision "
              f"{t['precision']:.2f}, recall {t['recall']:.2f}, tracked judged lost {100 * t['tracked_judged_lost']:.1f} % "
              f"({res['lost']} lost of {res['object_frames']})")
    if args.json:
        doc = json.loads(args.json.read_text()) if args.json.is_file() else {}
        doc[args.name] = res
        write_json(args.json, doc)


if __name__ == "__main__":
    main()
