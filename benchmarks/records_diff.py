"""How far two runs' tracks are apart, sample by sample: the share of (scene, frame, object)
samples whose ADD moved by less than 0.01 mm and by more than 10 mm between two
``records_<tracker>.csv`` files of the same protocol (an ``eval`` run against a control, e.g.
``benchmarks/perturb_eval.py`` 's, or one engine against another).

    python benchmarks/records_diff.py runs/a/records_icp.csv runs/b/records_icp-open3d.csv [--json out.json]
"""

from __future__ import annotations

import argparse
import csv
import json

import numpy as np


def _add_by_sample(path: str) -> dict[tuple[str, str, str], float]:
    with open(path, newline="") as fh:
        return {(r["scene_id"], r["im_id"], r["obj_id"]): float(r["add_mm"]) for r in csv.DictReader(fh)}


def compare(a_path: str, b_path: str) -> dict:
    """Shares of the samples both files hold (NaN ADD, e.g. no GT, left out)."""
    a, b = _add_by_sample(a_path), _add_by_sample(b_path)
    keys = [k for k in a if k in b and np.isfinite(a[k]) and np.isfinite(b[k])]
    moved = np.abs(np.array([a[k] - b[k] for k in keys]))
    return {"a": a_path, "b": b_path, "samples": len(keys),
            "below_0.01mm": float((moved < 0.01).mean()) if keys else float("nan"),
            "above_10mm": float((moved > 10).mean()) if keys else float("nan"),
            "median_mm": float(np.median(moved)) if keys else float("nan")}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("a")
    ap.add_argument("b")
    ap.add_argument("--json", default=None)
    args = ap.parse_args()
    out = compare(args.a, args.b)
    print(f"{out['samples']} samples: ADD moved < 0.01 mm in {100 * out['below_0.01mm']:.1f} %, "
          f"> 10 mm in {100 * out['above_10mm']:.1f} % (median {out['median_mm']:.3g} mm)")
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(out, fh, indent=1)


if __name__ == "__main__":
    main()
