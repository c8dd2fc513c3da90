"""The runtime benchmark (``trackagent bench``): per-frame time of the tracking loop against
the number of objects tracked together — the paper's runtime figure.

A synthetic scene with N objects (``trackagent.data.synth``, rendered in memory) is tracked with
the agent from the ground truth, without reinits; after a warm-up, the medians of the loop's
own stage timings are reported: preprocessing (segment extraction and sampling), rendering
(mask propagation) and the network (the pose updater: all iterations of all objects).
"""

from __future__ import annotations

import os
import platform
from dataclasses import dataclass

import numpy as np
import torch

from trackagent.data.frame import Frame
from trackagent.data.objects import ycbv_object
from trackagent.data.synth import SynthConfig, synth_scene_frames
from trackagent.track.loop import TrackerConfig, TrackingLoop
from trackagent.track.reinit import GtSource, ReinitPolicy
from trackagent.track.tracing import FrameCounter

__all__ = ["BenchConfig", "run_bench", "bench_scene", "device_name"]


@dataclass(frozen=True)
class BenchConfig:
    """What ``run_bench`` measures."""

    objects: tuple[int, ...] = (1, 2, 4, 8, 12)
    """Numbers of objects tracked together."""
    frames: int = 40
    """Frames timed per object count (after the warm-up)."""
    warmup: int = 5
    """Frames tracked before timing starts."""
    threads: int = 1
    """Torch CPU threads (``trackagent.runtime.DEFAULT_THREADS``)."""
    device: str = "cpu"
    """Torch device of the network."""
    seed: int = 0
    """Scene seed."""
    mask_scale: int = 1
    """``TrackerConfig.mask_scale``: masks rendered at 1/N resolution."""


def device_name(device: str) -> str:
    """A readable name of the machine the benchmark ran on."""
    if device.startswith("cuda") and torch.cuda.is_available():
        return f"cuda: {torch.cuda.get_device_name(0)}"
    cpu = platform.processor() or platform.machine()
    try:
        for line in open("/proc/cpuinfo"):
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return f"cpu: {cpu} ({os.cpu_count()} cores)"


def bench_scene(n: int, frames: int, seed: int) -> tuple[list[int], list[Frame]]:
    """The benchmark's synthetic scene of ``n`` YCB-V objects (scene id 3000 + n), rendered in
    memory: its object ids and ``frames`` frames with ground truth."""
    cfg = SynthConfig(split="train", frames=frames, seed=seed, train_objects=(n, n),
                      distance_m=(0.9, 1.3) if n > 4 else (0.6, 1.0))
    obj_ids, it = synth_scene_frames(cfg, 3000 + n)
    return obj_ids, [Frame(3000 + n, f.im_id, f.camera, f.depth, f.gt) for f in it]


def run_bench(cfg: BenchConfig, make_updater, progress=None) -> dict:
    """Time the tracking loop for each object count; returns the benchmark dict
    ``{"device", "threads", "iterations", "objects": {"N": {...medians in ms}}}``.
    ``make_updater()`` builds the pose updater (the agent), used for every object count;
    ``progress(done, total)``."""

    torch.set_num_threads(cfg.threads)
    updater = make_updater()
    out = {"device": device_name(cfg.device), "threads": cfg.threads, "mask_scale": cfg.mask_scale,
           "iterations": int(getattr(getattr(updater, "config", None), "iterations", 0)), "objects": {}}
    total = len(cfg.objects) * (cfg.frames + cfg.warmup)
    done = 0
    for n in cfg.objects:
        obj_ids, frames = bench_scene(n, cfg.frames + cfg.warmup, cfg.seed)
        tracker = TrackingLoop({o: ycbv_object(o) for o in obj_ids}, updater, ReinitPolicy(), GtSource(),
                               config=TrackerConfig(mask_scale=cfg.mask_scale))
        times = {"total": [], "preprocess": [], "render": [], "update": []}
        tracked = []
        base = done
        counter = FrameCounter(lambda k, base=base: progress and progress(base + k, total))
        records = tracker.track(frames, obj_ids, counter)
        done += len(frames)
        for rec in records[cfg.warmup:]:
            for key in times:
                times[key].append(rec.timings_ms[key])
            tracked.append(sum(1 for o in rec.objects if not o.event))
        out["objects"][str(n)] = {"ms_per_frame": float(np.median(times["total"])),
                                  "preprocess_ms": float(np.median(times["preprocess"])),
                                  "render_ms": float(np.median(times["render"])),
                                  "network_ms": float(np.median(times["update"])),
                                  "objects_updated": float(np.median(tracked))}
    return out
