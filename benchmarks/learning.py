"""The learning benchmark (issue 8): how well checkpoints or training runs see rotation and
translation, and whether an aligned start stays aligned (see ``trackagent.train.probe``).

    # figures of finished checkpoints, on the fixed held-out probe set
    python benchmarks/learning.py --checkpoint geo=runs/train_geo/final.pt --checkpoint old=data/checkpoints/trackagent_hybrid.pt
    # curves of training runs (every epoch's figures from their log.jsonl) against steps and time
    python benchmarks/learning.py --run geo=runs/train_geo --run pointnet=runs/train_pointnet --plot docs/learning.png

    # the reference without learning: the geo state's Gauss-Newton solve, quantised to the actions
    python benchmarks/learning.py --gn-policy

    # the synthetic probe set as the shipped checkpoints knew it (the sensor model before issue 16)
    python benchmarks/learning.py --checkpoint data/checkpoints/trackagent_hybrid.pt --noise v1

    # synthetic and real figures side by side (the sim-to-real gap: real - synthetic, per figure)
    python benchmarks/learning.py --checkpoint data/checkpoints/trackagent_hybrid.pt --gn-policy \
        --real ../shared/data/ycbv/real_dev

Writes one JSON (``--json``) with the machine, the probe settings and every figure.
"""

from __future__ import annotations

import argparse
import json
import platform
import time
from pathlib import Path

import torch

from trackagent.agent.actions import N_CLASSES, largest_step_classes
from trackagent.agent.checkpoint import load_agent
from trackagent.agent.gn import GnConfig, gn_motion
from trackagent.agent.network import AgentConfig, AgentNet, PolicyOutput
from trackagent.data.synth import NOISE_PRESETS, SynthConfig
from trackagent.train.probe import ProbeConfig, build_probe_set, build_real_probe_set, run_probe
from trackagent.viewers.plots import plot_learning


class GNPolicy(AgentNet):
    """No learning: the solve of ``--tracker gn`` (``trackagent.agent.gn``) as the probe's
    network: each step is the largest action not exceeding the state's robust point-to-plane
    solve against O_t (all segment points, no segmentation), as a (near) one-hot policy."""

    def forward(self, source, targets):
        x = gn_motion(source, targets[-1], self.config.gn_iterations)
        onehot = lambda c: torch.log_softmax(20.0 * torch.nn.functional.one_hot(c, N_CLASSES).float(), -1)  # noqa: E731
        return PolicyOutput(onehot(largest_step_classes(x[:, :3])), onehot(largest_step_classes(x[:, 3:])),
                            torch.zeros(len(source)), torch.ones(source.shape[:2]))


def gn_policy(gn: GnConfig = GnConfig()) -> GNPolicy:
    """The probe's stand-in for ``--tracker gn`` with the same points, grid and iterations."""
    return GNPolicy(AgentConfig(encoder="geo", fusion="ref", source_points=gn.source_points,
                                target_points=gn.target_points, iterations=gn.iterations, gn_state=True,
                                gn_iterations=gn.gn_iterations, model_grid=gn.model_grid))


GAP_FIGURES = ("rot_sign_acc", "trans_sign_acc", "rot_sign_acc_path", "trans_sign_acc_path",
               "start_add_mm", "after_rot_deg", "after_trans_mm", "after_add_mm", "exact_after_add_mm",
               "inlier_share", "start_seg_precision", "start_seg_recall", "start_robust_precision",
               "start_robust_recall", "after_seg_precision", "after_seg_recall", "after_robust_precision",
               "after_robust_recall")
"""The figures printed side by side with ``--real``."""


def gap_table(name: str, synthetic: dict, real: dict) -> str:
    """A markdown table of ``GAP_FIGURES``: synthetic, real, and the gap (real - synthetic)."""
    lines = [f"| {name} | synthetic | real | real - synthetic |", "|---|---|---|---|"]
    for k in GAP_FIGURES:
        a, b = synthetic[k], real[k]
        lines.append(f"| {k} | {a:.3f} | {b:.3f} | {b - a:+.3f} |")
    return "\n".join(lines)


def _probe(net, ps, cfg: ProbeConfig, ckpt) -> dict:
    t0 = time.perf_counter()
    res = run_probe(net, ps, cfg)
    res["seconds"] = round(time.perf_counter() - t0, 1)
    res["agent_steps_trained"] = ckpt.stats.get("steps") if ckpt else 0
    return res


def _short(res: dict) -> str:
    return json.dumps({k: (round(v, 3) if isinstance(v, float) else v) for k, v in res.items() if k != "config"})


def _pair(text: str) -> tuple[str, Path]:
    name, sep, path = text.partition("=")
    return (name, Path(path)) if sep else (Path(text).stem, Path(text))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--checkpoint", action="append", default=[], type=_pair, metavar="NAME=PATH",
                    help="a checkpoint to probe now (repeatable)")
    ap.add_argument("--run", action="append", default=[], type=_pair, metavar="NAME=DIR",
                    help="a training run whose per-epoch probe figures (log.jsonl) are plotted (repeatable)")
    ap.add_argument("--gn-policy", action="store_true",
                    help="also probe the quantised Gauss-Newton policy of --tracker gn (no network; grid 96, "
                    "3 Gauss-Newton iterations per step)")
    ap.add_argument("--real", type=Path, default=None, metavar="BOP_ROOT",
                    help="also probe a real split cut from this BOP folder's depth and visible masks "
                    "(e.g. ../shared/data/ycbv/real_dev; measuring only, never training) and print both side by side")
    ap.add_argument("--noise", default="default", choices=sorted(NOISE_PRESETS),
                    help="the sensor model of the synthetic probe scenes (trackagent.data.synth.NOISE_PRESETS)")
    ap.add_argument("--samples", type=int, default=ProbeConfig.samples)
    ap.add_argument("--cache", type=Path, default=Path("runs/probe_cache"), help="probe-set cache")
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--json", type=Path, default=Path("runs/learning.json"))
    ap.add_argument("--plot", type=Path, default=None, help="PNG of the runs' curves")
    a = ap.parse_args()
    if not a.checkpoint and not a.run and not a.gn_policy:
        ap.error("give at least one --checkpoint, --run or --gn-policy")
    torch.set_num_threads(a.threads)
    cfg = ProbeConfig(samples=a.samples)
    synth = SynthConfig(split="train", frames=cfg.scene_frames, seed=cfg.seed, noise_model=NOISE_PRESETS[a.noise])
    out = {"machine": platform.processor() or platform.machine(), "threads": a.threads, "probe": cfg.to_dict(),
           "noise": a.noise, "checkpoints": {}, "runs": {}}
    nets = [(name, *load_agent(path)) for name, path in a.checkpoint]
    if a.gn_policy:
        nets.append(("gn-policy", gn_policy(), None))
    real_sets = {}
    for name, net, ckpt in nets:
        ps = build_probe_set(cfg, net.config.source_points, a.cache, synth=synth)
        res = _probe(net, ps, cfg, ckpt)
        res["config"] = net.config.to_dict()
        out["checkpoints"][name] = res
        print(name, _short(res))
        if a.real is not None:
            points = net.config.source_points
            if points not in real_sets:
                real_sets[points] = build_real_probe_set(cfg, points, a.real)
            real = _probe(net, real_sets[points], cfg, ckpt)
            res["real"] = real
            print(f"{name} (real: {a.real})", _short(real))
            print(gap_table(name, res, real))
    if a.real is not None:
        out["real_root"] = str(a.real)
    runs = {}
    for name, d in a.run:
        log = d / "log.jsonl"
        if not log.is_file():
            ap.error(f"--run {d}: no log.jsonl there (is it a `trackagent train` directory?)")
        runs[name] = [json.loads(ln) for ln in log.read_text().splitlines() if ln.strip()]
        out["runs"][name] = [{k: v for k, v in r.items() if k.startswith("probe_") or k in ("epoch", "steps", "seconds")}
                             for r in runs[name]]
    a.json.parent.mkdir(parents=True, exist_ok=True)
    a.json.write_text(json.dumps(out, indent=1) + "\n")
    print(f"wrote {a.json}")
    if a.plot and runs:
        print(f"wrote {plot_learning(runs, a.plot)}")


if __name__ == "__main__":
    main()
