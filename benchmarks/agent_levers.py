"""The agent's speed levers (issue 17), each measured against the others in one process.

The bench's synthetic scenes (1 and 5 objects) are tracked once to collect the pose updater's
requests of every frame; then every variant of the shipped agent updates the same requests,
the variants interleaved round by round (so the machine's load hits them alike), and the
median ms per ``update`` call (all objects of a frame, 10 iterations) is reported with the
largest pose difference to the ``before`` variant. ``--sequence`` also tracks each scene
through all frames with every variant and reports the largest pose difference of the tracks.

    python benchmarks/agent_levers.py --objects 1,5 --frames 8 --rounds 5 --load idle,loaded --sequence \
        --json docs/levers.json
    python benchmarks/agent_levers.py --profile docs/profile.json --load idle,loaded   # + docs/profile.png
    python benchmarks/agent_levers.py --variants +fast_euler,+compiled --sequence --json docs/levers_compile.json
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import time

import numpy as np
import torch

from trackagent.agent import actions, geo
from trackagent.agent.updater import AgentUpdater, default_checkpoint
from trackagent.data.objects import ycbv_object
from trackagent.eval.bench import bench_scene, device_name
from trackagent.eval.profile import ProfileConfig, busy_process, run_profile
from trackagent.track.icp import IcpUpdater
from trackagent.track.loop import TrackingLoop
from trackagent.track.reinit import GtSource, ReinitPolicy

VARIANTS = {
    # name: (solver, flat float32 grids, euler_to_matrix in ~10 ops)
    "before": ("reference", False, False),
    "+flat_grid": ("reference", True, False),
    "+lean_per_encoder": ("per_encoder", True, False),
    "+joint_solve": ("joint", True, False),
    "+fast_euler": ("joint", True, True),
    "+compiled": ("compiled", True, True),  # the joint solve under torch.compile (TRACKAGENT_SOLVER=compiled)
}

FAST_EULER = actions.euler_to_matrix


def euler_to_matrix_before(angles: torch.Tensor) -> torch.Tensor:
    """The expanded formula of ``euler_to_matrix`` before issue 17 (~35 torch ops)."""
    a, b, c = angles.unbind(-1)
    ca, sa, cb, sb, cc, sc = a.cos(), a.sin(), b.cos(), b.sin(), c.cos(), c.sin()
    row0 = torch.stack([cc * cb, cc * sb * sa - sc * ca, cc * sb * ca + sc * sa], -1)
    row1 = torch.stack([sc * cb, sc * sb * sa + cc * ca, sc * sb * ca - cc * sa], -1)
    row2 = torch.stack([-sb, cb * sa, cb * ca], -1)
    return torch.stack([row0, row1, row2], -2)


def configure(updater: AgentUpdater, name: str) -> AgentUpdater:
    solver, flat, fast_euler = VARIANTS[name]
    actions.euler_to_matrix = geo.euler_to_matrix = FAST_EULER if fast_euler else euler_to_matrix_before
    updater.net.solver = solver
    if updater.bank.flat_grids != flat:
        updater.bank.flat_grids = flat
        updater.bank._stack = None  # rebuilt with or without the flat table, here (not timed)
        if updater.bank._grids:
            updater.bank.grid_of_slots(torch.zeros(1, dtype=torch.long))
    return updater


class Variant:
    """The shared agent updater configured as one variant at every call (for ``run_profile``)."""

    def __init__(self, inner: AgentUpdater, variant: str):
        self.inner, self.variant = inner, variant
        self.name, self.points_per_segment, self.net = inner.name, inner.points_per_segment, inner.net

    def reset(self):
        self.inner.reset()

    def config_dict(self) -> dict:
        return {**self.inner.config_dict(), "variant": self.variant}

    def update(self, requests):
        return configure(self.inner, self.variant).update(requests)


class Recorder:
    """A pose updater that records the requests it is given and delegates them."""

    def __init__(self, inner):
        self.inner, self.requests = inner, []
        self.name, self.points_per_segment = inner.name, inner.points_per_segment

    def reset(self):
        self.inner.reset()

    def config_dict(self) -> dict:
        return self.inner.config_dict()

    def update(self, requests):
        self.requests.append(list(requests))
        return self.inner.update(requests)


def poses(results) -> np.ndarray:
    return np.stack([r.cam_from_model for r in results])


def pose_diff(a: np.ndarray, b: np.ndarray) -> dict:
    """Largest rotation (rad, matrix entries) and translation (m) difference."""
    return {"rot": float(np.abs(a[..., :3, :3] - b[..., :3, :3]).max()),
            "trans_m": float(np.abs(a[..., :3, 3] - b[..., :3, 3]).max())}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--objects", default="1,5")
    ap.add_argument("--frames", type=int, default=8)
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--variants", default=",".join(VARIANTS))
    ap.add_argument("--sequence", action="store_true")
    ap.add_argument("--load", default="idle", help="idle and/or loaded (one busy-loop process beside it)")
    ap.add_argument("--json", default=None)
    ap.add_argument("--profile", default=None, metavar="FILE.json",
                    help="instead: run_profile of the first and last variant and icp (1 and 5 objects, --load) "
                         "into FILE.json and FILE.png")
    ap.add_argument("--profile-frames", type=int, default=10)
    args = ap.parse_args()
    torch.set_num_threads(1)
    names = args.variants.split(",")
    updater = AgentUpdater.from_checkpoint(default_checkpoint("hybrid"), name="trackagent")
    if args.profile:
        return profile(args, updater, names)
    out = {"device": device_name("cpu"), "threads": 1, "variants": {n: VARIANTS[n] for n in names}, "loads": {}}
    for load in args.load.split(","):
        busy = busy_process() if load == "loaded" else None
        try:
            if busy:
                time.sleep(1.0)
            out["loads"][load] = {"objects": measure(args, updater, names, load)}
        finally:
            if busy:
                busy.terminate()
                busy.wait(10)
    if args.json:
        with open(args.json, "w") as f:
            json.dump(out, f, indent=2)


def profile(args, updater, names) -> None:
    from trackagent.files import write_json
    from trackagent.viewers.plots import plot_profile

    before, after = names[0], names[-1]
    ups = {f"trackagent[{before}]": Variant(updater, before), f"trackagent[{after}]": Variant(updater, after),
           "icp": IcpUpdater()}
    cfg = ProfileConfig(trackers=tuple(ups), objects=tuple(int(x) for x in args.objects.split(",")),
                        loads=tuple(args.load.split(",")), frames=args.profile_frames, warmup=3)
    res = run_profile(cfg, ups.__getitem__)
    write_json(args.profile, res)
    plot_profile(res, args.profile.replace(".json", ".png"))
    for r in res["runs"]:
        top = ", ".join(f"{k} {v:.1f}" for k, v in list(r["stages_mean_ms"].items())[:8])
        ops = r.get("torch_ops", {}).get("ops")
        print(f"{r['tracker']:24s} x{r['objects']} {r['load']:6s} load {r['loadavg_before'][0]:5.2f}: "
              f"{r['ms_per_frame_mean']:6.1f} ms/frame (median {r['ms_per_frame']:.1f}); {top}"
              + (f"; {ops} torch ops" if ops else ""))


def measure(args, updater, names, load) -> dict:
    out = {}
    for n in (int(x) for x in args.objects.split(",")):
        obj_ids, frames = bench_scene(n, args.frames + 1, 0)
        models = {o: ycbv_object(o) for o in obj_ids}
        rec = Recorder(configure(updater, names[0]))
        TrackingLoop(models, rec, ReinitPolicy(), GtSource()).track(frames, obj_ids)
        reqs = rec.requests[1:]  # frame 0 is the init (no previous segment)
        times = {v: [] for v in names}
        first_ms = {}
        ref = {}
        diffs = {v: {"rot": 0.0, "trans_m": 0.0} for v in names}
        loadavg = [os.getloadavg()[0]]
        for rnd in range(args.rounds + 1):
            for v in names:
                configure(updater, v)
                for k, q in enumerate(reqs):
                    updater.reset()
                    t0 = time.perf_counter()
                    res = updater.update(q)
                    dt = (time.perf_counter() - t0) * 1000
                    if rnd:  # round 0 warms every variant up (and compiles +compiled's shapes)
                        times[v].append(dt)
                    else:
                        first_ms.setdefault(v, dt)
                    p = poses(res)
                    if v == names[0]:
                        ref.setdefault(k, p)
                    d = pose_diff(p, ref[k])
                    diffs[v] = {key: max(diffs[v][key], d[key]) for key in d}
            loadavg.append(os.getloadavg()[0])
        row = {v: {"update_ms_median": statistics.median(times[v]), "update_ms_min": min(times[v]),
                   "calls": len(times[v]), "first_call_ms": first_ms[v],
                   "max_pose_diff_one_frame": diffs[v]} for v in names}
        if args.sequence:
            tracks = {}
            for v in names:
                recs = TrackingLoop(models, configure(updater, v), ReinitPolicy(), GtSource()).track(frames, obj_ids)
                tracks[v] = np.stack([[o.cam_from_model for o in r.objects] for r in recs])
                row[v]["max_pose_diff_sequence"] = pose_diff(tracks[v], tracks[names[0]])
        out[str(n)] = {"loadavg_1min": [round(x, 2) for x in loadavg], "variants": row}
        print(f"{n} object(s), {load}, load avg {min(loadavg):.2f}-{max(loadavg):.2f}:")
        for v in names:
            r = row[v]
            print(f"  {v:22s} update {r['update_ms_median']:7.1f} ms (min {r['update_ms_min']:.1f}, "
                  f"first call {r['first_call_ms']:.0f})  "
                  f"pose diff one frame {r['max_pose_diff_one_frame']}"
                  + (f" sequence {r['max_pose_diff_sequence']}" if "max_pose_diff_sequence" in r else ""))
    return out


if __name__ == "__main__":
    main()
