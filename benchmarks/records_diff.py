"""How far two runs' tracks are apart, sample by sample: the share of (scene, frame, object)
samples whose pose is bit for bit the same, whose ADD moved by less than 0.01 mm and by more
than 10 mm, and the largest ADI and detector-signal differences, between two
``records_<tracker>.csv`` files of the same protocol (an ``eval`` run against a control, e.g.
``benchmarks/perturb_eval.py`` 's, or one engine against another).

    python benchmarks/records_diff.py runs/a/records_icp.csv runs/b/records_icp-open3d.csv [--json out.json]
"""

from __future__ import annotations

import argparse
import csv

import numpy as np

from trackagent.files import write_json


def _rows(path: str) -> dict[tuple[str, str, str, str], dict]:
    """Rows by (tracker seed, scene, frame, object); a table without a seed column is seed 0."""
    with open(path, newline="") as fh:
        table = list(csv.DictReader(fh))
    rows = {(r.get("seed") or "0", r["scene_id"], r["im_id"], r["obj_id"]): r for r in table}
    n = len(table)
    if n != len(rows):
        raise SystemExit(f"{path}: {n} rows but {len(rows)} distinct (seed, scene, frame, object) samples")
    return rows


def _largest_gap(a: dict, b: dict, keys, columns) -> float:
    gaps = [abs(float(a[k][c]) - float(b[k][c])) for k in keys for c in columns
            if np.isfinite(float(a[k][c] or "nan")) and np.isfinite(float(b[k][c] or "nan"))]
    return float(max(gaps)) if gaps else 0.0


def compare(a_path: str, b_path: str) -> dict:
    """Shares of the samples both files hold (NaN ADD, e.g. no GT, left out of the ADD shares)."""
    a, b = _rows(a_path), _rows(b_path)
    both = [k for k in a if k in b]
    keys = [k for k in both if np.isfinite(float(a[k]["add_mm"])) and np.isfinite(float(b[k]["add_mm"]))]
    moved = np.abs(np.array([float(a[k]["add_mm"]) - float(b[k]["add_mm"]) for k in keys]))
    poses = [np.array(a[k]["pose"].split(), dtype=float) for k in both], [np.array(b[k]["pose"].split(), dtype=float) for k in both]
    signals = [c for c in (next(iter(a.values())) if a else {}) if c.startswith("sig_")]
    return {"a": a_path, "b": b_path, "samples": len(keys),
            "identical_poses": float(np.mean([np.array_equal(x, y, equal_nan=True) for x, y in zip(*poses)]))
            if both else float("nan"),
            "below_0.01mm": float((moved < 0.01).mean()) if keys else float("nan"),
            "above_10mm": float((moved > 10).mean()) if keys else float("nan"),
            "median_mm": float(np.median(moved)) if keys else float("nan"),
            "max_adi_gap_mm": _largest_gap(a, b, keys, ["adi_mm"]),
            "max_signal_gap": _largest_gap(a, b, both, signals)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("a")
    ap.add_argument("b")
    ap.add_argument("--json", default=None)
    args = ap.parse_args()
    out = compare(args.a, args.b)
    print(f"{out['samples']} samples: poses identical in {100 * out['identical_poses']:.1f} %, "
          f"ADD moved < 0.01 mm in {100 * out['below_0.01mm']:.1f} %, "
          f"> 10 mm in {100 * out['above_10mm']:.1f} % (median {out['median_mm']:.3g} mm); "
          f"largest ADI gap {out['max_adi_gap_mm']:.3g} mm, signal gap {out['max_signal_gap']:.3g}")
    if args.json:
        write_json(args.json, out)


if __name__ == "__main__":
    main()
