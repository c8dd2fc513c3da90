"""How well a reinit trigger finds lost objects (issue 16, "loss detection"): precision and
recall of lost (frame, object) samples for the ``auto`` policy's two signals — the updater's
final step size averaged over the last WINDOW frames since the last (re)init, and the
visibility score — read from the records table of an eval or track run that used any reinit
policy (the signals are recomputed from the recorded step sizes and visibilities), and for
the learned loss detector (``--detector FILE``: its probability recomputed from the records'
``sig_*`` columns, fired above ``--p-min``; runs without those columns are skipped for it).

A sample is *lost* when its ADD after the frame exceeds ``--lost-mm`` (default 50 mm). A signal
*fires* on a sample when it would have triggered a reinit before the next frame. Reinit frames
themselves (a fresh pose) are left out.

    python benchmarks/loss_detection.py runs/eval/records_trackagent.csv --json runs/loss_detection.json

Writes JSON: per signal (step, visibility, either) precision, recall and the lost fraction,
and a threshold sweep of the step signal (its precision / recall curve).
"""

from __future__ import annotations

import argparse
import json
import platform
from collections import defaultdict
from pathlib import Path

import numpy as np

from trackagent.score.records import read_records
from trackagent.track.detector import LossDetector
from trackagent.track.reinit import DEFAULT_AUTO, parse_reinit_policy


def samples(rows, window: int) -> dict[str, np.ndarray]:
    """Per (frame, object) sample after the first frame of each track: lost ADD, the averaged
    step size (NaN until ``window`` steps since the last reinit) and the visibility."""
    by_track = defaultdict(list)
    for r in rows:
        by_track[(r.scene_id, r.obj_id)].append(r)
    add, step, vis, sig = [], [], [], []
    for track in by_track.values():
        track.sort(key=lambda r: r.index)
        steps: list[float] = []
        for r in track:
            if r.reinit:
                steps = []
            if r.step_size is not None and np.isfinite(r.step_size):
                steps.append(float(r.step_size))
            if r.reinit or r.event:
                continue
            add.append(r.add_mm)
            step.append(float(np.mean(steps[-window:])) if len(steps) >= window else np.nan)
            vis.append(r.visibility)
            sig.append(r.signals)
    return {"add_mm": np.asarray(add, float), "step": np.asarray(step, float), "visibility": np.asarray(vis, float),
            "signals": sig}


def precision_recall(fired: np.ndarray, lost: np.ndarray) -> dict:
    tp = int((fired & lost).sum())
    return {"fired": int(fired.sum()), "lost": int(lost.sum()), "true_positives": tp,
            "precision": tp / max(int(fired.sum()), 1), "recall": tp / max(int(lost.sum()), 1)}


def detection_report(rows, policy: str = DEFAULT_AUTO, lost_mm: float = 50.0, detector=None,
                     p_min: float = 0.5) -> dict:
    p = parse_reinit_policy(policy)
    s = samples(rows, p.step_window or 1)
    lost = s["add_mm"] > lost_mm
    fired_step = np.nan_to_num(s["step"], nan=-np.inf) > p.step_threshold
    vis = np.nan_to_num(s["visibility"], nan=0.0)  # rendered to no pixel: the trigger fires
    fired_vis = vis < p.visibility_threshold
    sweep = []
    finite = s["step"][np.isfinite(s["step"])]
    for q in np.linspace(0.05, 0.95, 19):
        t = float(np.quantile(finite, q)) if len(finite) else float("nan")
        sweep.append({"step_max": t, **precision_recall(np.nan_to_num(s["step"], nan=-np.inf) > t, lost)})
    out = {"policy": str(p), "lost_mm": lost_mm, "samples": int(len(lost)), "lost_fraction": float(lost.mean()),
           "step": precision_recall(fired_step, lost), "visibility": precision_recall(fired_vis, lost),
           "either": precision_recall(fired_step | fired_vis, lost), "step_sweep": sweep}
    if detector is not None and s["signals"] and all(s["signals"]):
        p_lost = np.array([detector.probability(x) for x in s["signals"]])
        out["learned"] = {"p_min": p_min, **precision_recall(p_lost > p_min, lost)}
        out["learned_sweep"] = [{"p_min": float(t), **precision_recall(p_lost > t, lost)}
                                for t in np.linspace(0.1, 0.9, 9)]
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("records", type=Path, nargs="+", help="records CSV(s) of eval/track runs")
    ap.add_argument("--policy", default=DEFAULT_AUTO, help="the auto policy whose signals are scored")
    ap.add_argument("--lost-mm", type=float, default=50.0)
    ap.add_argument("--detector", type=Path, help="a loss detector file to score as well (trackagent train-detector)")
    ap.add_argument("--p-min", type=float, default=0.5, help="the detector's firing threshold")
    ap.add_argument("--json", type=Path, default=Path("runs/loss_detection.json"))
    a = ap.parse_args()
    detector = LossDetector.load(a.detector) if a.detector else None
    out = {"machine": platform.processor() or platform.machine(), "runs": {}}
    for path in a.records:
        rep = detection_report(read_records(path), a.policy, a.lost_mm, detector, a.p_min)
        out["runs"][str(path)] = rep
        print(path, json.dumps({k: rep[k] for k in ("samples", "lost_fraction", "step", "visibility", "either", "learned")
                                if k in rep}))
    a.json.parent.mkdir(parents=True, exist_ok=True)
    a.json.write_text(json.dumps(out, indent=1) + "\n")
    print(f"wrote {a.json}")


if __name__ == "__main__":
    main()
