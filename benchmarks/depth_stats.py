"""The depth-sensor model against real depth (issue 16): the statistics of the table in
``shared/data/ycbv/README.md`` on real frames (a BOP folder with GT poses: real_dev) and on the
project's rendered training depth (``trackagent.data.synth``: training-like scenes through
the sensor model), both measured the same way: every GT object rendered at its GT pose
(objects only, with the project's renderer) gives the rendered depth and the silhouettes;
the observed depth is compared with it (``trackagent.data.synth.sensor_stats``).

    python benchmarks/depth_stats.py --real ../shared/data/ycbv/real_dev --json runs/depth_stats.json \\
        --md runs/depth_stats.md
    python benchmarks/depth_stats.py --real ../shared/data/ycbv/real_dev --noise v1   # the old sensor model

Objects are binned by their median rendered depth (README: 0.49-0.65 m and 0.70-0.90 m; real_dev
has objects at 0.52-0.60 m (video 0000) and 0.92-1.09 m (0001, 0002), none at 0.70-0.90 m);
"whole image" counts every frame with an object in the bin. Objects occluded by something not
rendered (``MIN_COVER``) are skipped.
The synthetic scenes are training scenes (ids 1001..: random layouts, clutter, the sensor model
of ``--noise``) at camera distances that populate every bin (``--synth-distance``).
"""

from __future__ import annotations

import argparse
import json
import platform
import time
from dataclasses import asdict
from pathlib import Path

import numpy as np

from trackagent.data.bop import BopDataset
from trackagent.data.objects import ycbv_object
from trackagent.data.synth import NOISE_PRESETS, SynthConfig, synth_scene_frames
from trackagent.data.synth.sensor_stats import STAT_KEYS, SensorStats
from trackagent.render import Renderer

BINS = {"0.49-0.65 m": (0.49, 0.65), "0.70-0.90 m": (0.70, 0.90), "0.90-1.20 m": (0.90, 1.20), "all": (0.0, np.inf)}
"""Distance bins of an object's median rendered depth, metres."""

README_REAL = {
    "0.49-0.65 m": (0.35, 1.2, 0.010, 0.064, 0.34, 0.033, 0.100),
    "0.70-0.90 m": (0.23, 1.8, 0.014, 0.067, 0.52, 0.135, 0.141),
}
"""The README's real-YCB-V table (two frames), in ``STAT_KEYS`` order."""

LABELS = {"residual_median_mm": "residual (obs - rendered), median, mm",
          "residual_robust_sigma_mm": "residual, robust sigma (1.4826 MAD), mm",
          "outlier_fraction": "object pixels with |residual| > 20 mm",
          "missing_interior": "missing depth: interior",
          "missing_band": "missing depth: 3-px band inside the silhouette",
          "band_outlier_fraction": "band pixels with |residual| > 20 mm",
          "missing_image": "missing depth: whole image"}


class GtRenderer:
    """Renders the GT objects of a frame (objects only) into depth + instance images."""

    def __init__(self):
        self.r: Renderer | None = None

    def __call__(self, K: np.ndarray, gt, shape: tuple[int, int]):
        H, W = shape
        if self.r is None:
            self.r = Renderer(W, H)
        elif (self.r.width, self.r.height) != (W, H):
            self.r.resize(W, H)
        for a in gt:
            if ("obj", a.obj_id) not in self.r:
                m = ycbv_object(a.obj_id)
                self.r.add_mesh(("obj", a.obj_id), m.vertices, m.faces)
        out = self.r.render(K, [(("obj", a.obj_id), a.cam_from_model) for a in gt])
        return out.depth, out.instance


MIN_COVER = 0.98
"""An object counts only where its visible mask covers this share of its objects-only
silhouette: otherwise something not rendered (synthetic clutter) occludes it. (On real_dev
the masks are the rendered silhouettes: 0.98-1.00.)"""


def measure(frames, render: GtRenderer) -> dict[str, SensorStats]:
    """Pooled statistics per bin of ``frames`` (``SceneFrame``: depth, K, ``gt``, visible masks)."""
    stats = {b: SensorStats() for b in BINS}
    for f in frames:
        obs = np.asarray(f.depth, np.float32)
        rendered, inst = render(f.camera.K, f.gt, obs.shape)
        in_bins = set()
        for k in range(len(f.gt)):
            sil = inst == k
            if sil.sum() < 50 or (sil & f.masks_visib[k]).sum() < MIN_COVER * sil.sum():
                continue
            z = float(np.median(rendered[sil]))
            for b, (lo, hi) in BINS.items():
                if lo <= z < hi:
                    stats[b].add_object(obs, rendered, sil)
                    in_bins.add(b)
        for b in in_bins:
            stats[b].add_image(obs)
    return stats


def real_frames(root: Path):
    ds = BopDataset(root)
    for sid in ds.scene_ids():
        scene = ds.scene(sid)
        for im in scene.im_ids:
            yield scene.scene_frame(im)


def synth_frames(cfg: SynthConfig, scene_ids):
    for sid in scene_ids:
        yield from synth_scene_frames(cfg, sid)[1]


def _formatter(key: str):
    if not key.endswith("_mm"):
        return lambda v: f"{100 * v:.1f} %"
    return (lambda v: f"{v:+.2f}") if key == "residual_median_mm" else (lambda v: f"{v:.2f}")


def table(results: dict[str, dict[str, dict]]) -> str:
    """Markdown: one row per statistic, a column per (source, bin) and the README's real values."""
    cols = [(src, b) for src in results for b in BINS if results[src][b]["objects"]]
    head = ("| statistic | " + " | ".join(f"{src} {b}" for src, b in cols)
            + " | README real 0.49-0.65 | README real 0.70-0.90 |")
    lines = [head, "|---" * (len(cols) + 3) + "|"]
    for i, k in enumerate(STAT_KEYS):
        fmt = _formatter(k)
        cells = [fmt(results[src][b][k]) for src, b in cols]
        ref = [fmt(README_REAL[b][i]) for b in ("0.49-0.65 m", "0.70-0.90 m")]
        lines.append(f"| {LABELS[k]} | " + " | ".join(cells + ref) + " |")
    for k, label in (("residual_sigma_about_object_median_mm",
                      "(diagnostic) robust sigma about each object's median, mm"),
                     ("band_outliers_behind", "(diagnostic) band outliers behind the rendered surface")):
        pct = k == "band_outliers_behind"
        lines.append(f"| {label} | " + " | ".join(f"{100 * results[src][b][k]:.0f} %" if pct else
                                                  f"{results[src][b][k]:.2f}" for src, b in cols) + " | | |")
    lines.append("| objects / frames | " + " | ".join(
        f"{results[src][b]['objects']} / {results[src][b]['frames']}" for src, b in cols) + " | 7 / 2 (two frames) | |")
    return "\n".join(lines)


def _range(text: str) -> tuple[float, float]:
    lo, hi = (float(x) for x in text.split(","))
    return lo, hi


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--real", type=Path, default=None, help="a BOP folder with real depth and GT (real_dev)")
    ap.add_argument("--noise", default="default", choices=sorted(NOISE_PRESETS),
                    help="the sensor model of the synthetic scenes (a NOISE_PRESETS name)")
    ap.add_argument("--synth-scenes", type=int, default=6, help="synthetic training scenes per distance range")
    ap.add_argument("--synth-frames", type=int, default=4, help="frames per synthetic scene")
    ap.add_argument("--synth-distance", type=_range, action="append", default=None, metavar="MIN,MAX",
                    help="camera distance range of synthetic scenes, metres (repeatable; default: 0.45,0.7 "
                    "0.65,0.95 0.9,1.2 — real_dev's objects are at 0.52-1.09 m)")
    ap.add_argument("--json", type=Path, default=Path("runs/depth_stats.json"))
    ap.add_argument("--md", type=Path, default=None, help="also write the markdown table here")
    a = ap.parse_args()
    t0 = time.perf_counter()
    render = GtRenderer()
    results: dict[str, dict[str, dict]] = {}
    if a.real is not None:
        results["real"] = {b: s.figures() for b, s in measure(real_frames(a.real), render).items()}
    ranges = a.synth_distance or [(0.45, 0.7), (0.65, 0.95), (0.9, 1.2)]
    cfgs = [SynthConfig(split="train", frames=a.synth_frames, distance_m=d, noise_model=NOISE_PRESETS[a.noise])
            for d in ranges]
    ids = [[1000 + i * a.synth_scenes + k for k in range(1, a.synth_scenes + 1)] for i in range(len(cfgs))]
    frames = (f for cfg, sids in zip(cfgs, ids) for f in synth_frames(cfg, sids))
    results[f"synth ({a.noise})"] = {b: s.figures() for b, s in measure(frames, render).items()}
    md = table(results)
    print(md)
    out = {"machine": platform.processor() or platform.machine(), "seconds": round(time.perf_counter() - t0, 1),
           "real": str(a.real) if a.real else None, "noise": a.noise, "noise_model": asdict(NOISE_PRESETS[a.noise]),
           "synth_scenes": ids, "synth_frames": a.synth_frames, "synth_distance_m": ranges,
           "results": results}
    a.json.parent.mkdir(parents=True, exist_ok=True)
    a.json.write_text(json.dumps(out, indent=1) + "\n")
    print(f"wrote {a.json}")
    if a.md:
        a.md.write_text(md + "\n")
        print(f"wrote {a.md}")


if __name__ == "__main__":
    main()
