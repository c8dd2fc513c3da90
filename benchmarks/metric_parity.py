"""How the AUC definition and the evaluation point count move the numbers of a finished run.

    python benchmarks/metric_parity.py runs/eval/records_icp.csv [more records.csv ...] \
        --points 2048,2620,8192 --json metric_parity.json

Re-computes every (frame, object) ADD / ADI / ADD(-S) from the poses stored in the records with
N model points (2048: the tracker's ``ObjectModel.points``; 2620: ``metrics.evaluation_points``,
the reported protocol; any other N: area-uniform samples with the same seed rule), then prints
per N the pooled exact-area AUC, the YCB-Video toolbox's VOCap, their difference, and the largest
per-object difference. YCB-V objects only (ids 1-21).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from trackagent.score.metrics import EVAL_POINTS, add_error, add_s_errors, adi_error, auc, evaluation_points, vocap_auc
from trackagent.data.objects import surface_points, ycbv_object
from trackagent.score.records import read_records


def model_points(obj_id: int, n: int) -> np.ndarray:
    m = ycbv_object(obj_id)
    if n == len(m.points):
        return m.points
    if n == EVAL_POINTS:
        return evaluation_points(m)
    return surface_points(m.vertices, m.faces, n, seed=10_000 + obj_id)


def errors(rows, n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(obj_ids, ADD m, ADI m) of the rows with GT; a lost pose is inf."""
    ids, add, adi = [], [], []
    for r in rows:
        ids.append(r.obj_id)
        if not np.isfinite(r.pose).all():
            add.append(np.inf), adi.append(np.inf)
            continue
        pts = model_points(r.obj_id, n)
        add.append(add_error(pts, r.pose, r.gt))
        adi.append(adi_error(pts, r.pose, r.gt))
    return np.array(ids), np.array(add), np.array(adi)


def compare(ids: np.ndarray, add: np.ndarray, adi: np.ndarray) -> dict:
    out = {}
    for name, e in (("add", add), ("adi", adi), ("add_s", add_s_errors(ids, add, adi))):
        per_obj = [vocap_auc(e[ids == o]) - auc(e[ids == o]) for o in np.unique(ids)]
        out[name] = {"exact": auc(e), "vocap": vocap_auc(e), "vocap_minus_exact": vocap_auc(e) - auc(e),
                     "max_object_vocap_minus_exact": float(max(per_obj))}
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("records", nargs="+", type=Path, help="records CSV file(s) or run directories")
    ap.add_argument("--points", default=f"2048,{EVAL_POINTS},8192", help="model point counts, comma-separated")
    ap.add_argument("--json", type=Path, help="write the figures here")
    args = ap.parse_args(argv)
    rows = [r for p in args.records for r in read_records(p) if r.gt is not None and 1 <= r.obj_id <= 21]
    report = {"records": [str(p) for p in args.records], "samples": len(rows), "by_points": {}}
    print(f"{len(rows)} samples (frame, object) with GT")
    print("| points | metric | exact area | VOCap | VOCap - exact | largest per-object VOCap - exact |")
    print("|---:|---|---:|---:|---:|---:|")
    for n in (int(x) for x in args.points.split(",")):
        res = compare(*errors(rows, n))
        report["by_points"][str(n)] = res
        for name, v in res.items():
            print(f"| {n} | {name.upper().replace('_S', '(-S)')} | {v['exact']:.3f} | {v['vocap']:.3f} | "
                  f"{v['vocap_minus_exact']:.4f} | {v['max_object_vocap_minus_exact']:.3f} |")
        sys.stdout.flush()
    if args.json:
        args.json.write_text(json.dumps(report, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
