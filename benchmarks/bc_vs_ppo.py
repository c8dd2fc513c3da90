"""BC only against BC + PPO at equal compute, several seeds, each scored on real depth.

Each run is the shipped agent's recipe (``TrainConfig`` defaults: the geo hybrid network,
64,000 agent steps = 2 epochs x 10 batches x 32 trajectories, YCB-V camera paths) with PPO on
or off; the final checkpoint then tracks ``real_dev`` (all frames, no reinit, from GT
perturbed by 5 deg / 20 mm: the issue-16 protocol). Resumable: ``train`` resumes from each
run's ``last.pt`` (one checkpoint per epoch) and a finished evaluation is kept, so rerunning
the command continues where it stopped. Every checkpoint tracks with the tracker seeds
``--tracker-seeds`` (default 0-9). Writes ``OUT/bc_vs_ppo.json``: per run, mean +- sd per
variant over training seeds, and BC only − BC + PPO paired on the same tracks and tracker
seeds (``trackagent.score.stats``) per training seed and pooled over them (a track's rows of
every training and tracker seed resampled together: the interval is over tracks).

    python benchmarks/bc_vs_ppo.py --out runs/bc_vs_ppo --seeds 0,1,2 --tracker-seeds 0-9 \\
        --camera-paths ../shared/data/ycbv/train_camera_paths --real-dev ../shared/data/ycbv/real_dev
"""

from __future__ import annotations

import argparse
import json
from dataclasses import replace
from pathlib import Path

import numpy as np

from trackagent.data.ids import parse_ids
from trackagent.eval.evaluate import EvalConfig, evaluate
from trackagent.run.sequence import RunConfig
from trackagent.runtime import set_threads
from trackagent.score.records import read_records
from trackagent.score.stats import paired_difference
from trackagent.track.loop import TrackerConfig
from trackagent.train import TrainConfig, train


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--out", type=Path, default=Path("runs/bc_vs_ppo"))
    ap.add_argument("--seeds", default="0,1,2")
    ap.add_argument("--camera-paths", default="../shared/data/ycbv/train_camera_paths")
    ap.add_argument("--real-dev", default="../shared/data/ycbv/real_dev")
    ap.add_argument("--epochs", type=int, default=2)
    ap.add_argument("--batches-per-epoch", type=int, default=10)
    ap.add_argument("--tracker-seeds", default="0-9", help="tracker seeds of every real_dev evaluation")
    args = ap.parse_args()
    tracker_seeds = tuple(parse_ids(args.tracker_seeds))
    set_threads(1)
    base = TrainConfig(camera_paths=args.camera_paths, epochs=args.epochs, batches_per_epoch=args.batches_per_epoch)
    runs, rows = [], {}
    for seed in (int(s) for s in args.seeds.split(",")):
        for ppo in (True, False):
            name = f"{'bcppo' if ppo else 'bc'}_s{seed}"
            out = args.out / name
            final = train(replace(base, seed=seed, ppo=ppo), out, cache_dir=args.out / f"cache_s{seed}")
            ev = out / f"real_dev_seeds{args.tracker_seeds}"
            if (ev / "summary.json").is_file():
                summary = json.loads((ev / "summary.json").read_text())
            else:
                run = RunConfig(reinit="none", frames="all", tracker_config=TrackerConfig(init_noise_deg=5, init_noise_mm=20))
                summary = evaluate(EvalConfig(dataset=args.real_dev, scenes=(0, 1, 2), trackers=("trackagent",), run=run,
                                              checkpoints=(("trackagent", str(final)),), seeds=tracker_seeds), ev)
            rows[(ppo, seed)] = read_records(ev / "records_trackagent.csv")
            a = summary["trackers"]["trackagent"]["all"]
            last = json.loads((out / "log.jsonl").read_text().splitlines()[-1])
            runs.append({"run": name, "seed": seed, "ppo": ppo, "steps": last["steps"],
                         "real_add_auc": a["add_auc"], "real_adi_auc": a["adi_auc"],
                         "val_add_auc": last["val_add_auc"], "probe_rot_sign_acc": last.get("probe_rot_sign_acc")})
            print(json.dumps(runs[-1]), flush=True)
    table = {}
    for ppo in (True, False):
        mine = [r for r in runs if r["ppo"] == ppo]
        table["bc+ppo" if ppo else "bc"] = {k: [float(np.mean([r[k] for r in mine])), float(np.std([r[k] for r in mine]))]
                                           for k in ("real_add_auc", "real_adi_auc", "val_add_auc")} | {"n": len(mine)}
    seeds = sorted({s for _, s in rows})
    paired = {f"train seed {s}": paired_difference(rows[(False, s)], rows[(True, s)], "add_auc", "bc", "bc+ppo").as_dict()
              for s in seeds}
    paired["pooled"] = paired_difference([r for s in seeds for r in rows[(False, s)]],
                                         [r for s in seeds for r in rows[(True, s)]], "add_auc", "bc", "bc+ppo").as_dict()
    (args.out / "bc_vs_ppo.json").write_text(json.dumps({"runs": runs, "mean_sd": table, "tracker_seeds": list(tracker_seeds),
                                                         "bc_minus_bcppo_add": paired}, indent=2) + "\n")
    print(json.dumps(table, indent=2))
    print(json.dumps(paired, indent=2))


if __name__ == "__main__":
    main()
