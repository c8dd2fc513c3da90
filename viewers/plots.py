"""Static plots (matplotlib, Agg): the reinit trade-off of a sweep and per-object run curves.

Adapters over library results only (``SweepRow``, ``RecordRow``); no pyplot state is touched,
so this is safe to call from the CLI, tests and worker processes alike.
"""

from __future__ import annotations

import math
from itertools import groupby
from pathlib import Path
from typing import Sequence

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from trackagent.eval.sweep import SweepRow
from trackagent.files import atomic_path
from trackagent.score.records import RecordRow

__all__ = ["plot_sweep", "plot_run", "run_plot_name", "plot_training", "plot_learning", "learning_figure",
           "plot_bench", "bench_figure"]

_VIS_COLOR = "tab:blue"
_REF_COLORS = ("tab:red", "tab:orange", "tab:purple", "tab:brown", "tab:pink", "tab:olive")
_REINIT_COLORS = {"every": "tab:orange", "visibility": "tab:red", "auto": "tab:purple"}
_EVENT_COLORS = {"empty_segment": "tab:gray", "no_reinit_pose": "tab:olive", "nan_pose": "tab:pink"}
_ERR_CLIP_MM = 1000.0
"""Errors above this (and lost poses, inf) are drawn at the clip line, marked with x."""
_AUC_LIMIT_MM = 100.0


def _save(fig: Figure, path: str | Path, dpi: int = 110) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    FigureCanvasAgg(fig)
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=dpi)
    return path


def _finite(v) -> bool:
    return v is not None and math.isfinite(v)


def _num(v) -> float:
    return float("nan") if v is None else float(v)


def _band(rows: Sequence[dict], key: str) -> tuple[np.ndarray, np.ndarray]:
    """Per log row the 95 % interval of ``key`` (``key_low`` / ``key_high`` or ``key_ci``;
    NaN where the row has none)."""
    lo, hi = [], []
    for r in rows:
        ci = r.get(f"{key}_ci") or (r.get(f"{key}_low"), r.get(f"{key}_high"))
        lo.append(_num(ci[0]))
        hi.append(_num(ci[1]))
    return np.array(lo), np.array(hi)


def _varying_params(rows: Sequence[SweepRow]) -> list[str]:
    """Parameter names whose value differs between grid points (all of them if none does)."""
    names = list(dict.fromkeys(k for r in rows for k in r.params))
    varying = [k for k in names if len({r.params.get(k) for r in rows}) > 1]
    return varying or names


def plot_sweep(rows: Sequence[SweepRow], path: str | Path, title: str | None = None,
               metric: str = "add") -> Path:
    """The paper's Fig. 3 analog: AUC (%) over the number of reinits.

    Grid points (``kind == "visibility"``) are annotated points joined in reinit order, each
    with its 95 % interval as an error bar and the intervals joined as a band; each fixed
    interval (``kind == "every"``) is a dashed horizontal line at its AUC with its interval
    as a shaded band, labelled ``every N: k reinits``, with a marker at (reinits, AUC). Two
    settings whose bands overlap are not shown apart (the paired test of ``sweep.md`` says
    more). ``metric``: ``add`` or ``adi``. Writes a PNG; returns its path.
    """
    if metric not in ("add", "adi"):
        raise ValueError(f"bad metric {metric!r}: use add or adi")
    key = f"{metric}_auc"
    fig = Figure(figsize=(7.5, 5.0), layout="constrained")
    ax = fig.add_subplot()
    grid = sorted((r for r in rows if r.kind != "every" and _finite(getattr(r, key))),
                  key=lambda r: (r.reinits, getattr(r, key)))
    refs = sorted((r for r in rows if r.kind == "every" and _finite(getattr(r, key))),
                  key=lambda r: r.params.get("interval", 0))
    if grid:
        xs = [r.reinits for r in grid]
        ys = [getattr(r, key) for r in grid]
        ax.plot(xs, ys, "-o", color=_VIS_COLOR, label="automatic (visibility)", zorder=3)
        lo, hi = (np.array([getattr(r, f"{metric}_ci")[i] for r in grid], dtype=float) for i in (0, 1))
        if np.isfinite(lo).any():
            ax.fill_between(xs, lo, hi, color=_VIS_COLOR, alpha=0.15, linewidth=0, label="95 % interval")
            ax.errorbar(xs, ys, yerr=[np.subtract(ys, lo), np.subtract(hi, ys)], fmt="none",
                        ecolor=_VIS_COLOR, elinewidth=0.8, capsize=2, zorder=2)
        names = _varying_params(grid)
        for r, x, y in zip(grid, xs, ys):
            text = ", ".join(f"{k}={r.params[k]:g}" for k in names if k in r.params)
            ax.annotate(text, (x, y), textcoords="offset points", xytext=(5, 5), fontsize=7,
                        color=_VIS_COLOR)
    for i, r in enumerate(refs):
        c = _REF_COLORS[i % len(_REF_COLORS)]
        y = getattr(r, key)
        n = r.params.get("interval", r.policy.partition(":")[2])
        ax.axhline(y, color=c, linestyle="--", linewidth=1.2, label=f"every {n}: {r.reinits} reinits")
        lo, hi = getattr(r, f"{metric}_ci")
        if _finite(lo) and _finite(hi):
            ax.axhspan(lo, hi, color=c, alpha=0.06, linewidth=0)
            ax.errorbar([r.reinits], [y], yerr=[[y - lo], [hi - y]], fmt="none", ecolor=c, elinewidth=1.0,
                        capsize=3, zorder=4)
        ax.plot([r.reinits], [y], marker="s", color=c, linestyle="none", zorder=4)
    if not grid and not refs:
        ax.text(0.5, 0.5, "no finite results", transform=ax.transAxes, ha="center", va="center")
    n_seeds = max((len(r.seeds) for r in rows), default=1)
    ax.set_xlabel("number of reinits" + (f" (summed over {n_seeds} tracker seeds)" if n_seeds > 1 else ""))
    ax.set_ylabel(f"{metric.upper()} AUC (%)")
    ax.set_title(title or f"Reinit trade-off ({metric.upper()} AUC vs reinits)")
    ax.grid(True, alpha=0.3)
    ax.set_xlim(left=min(0, ax.get_xlim()[0]))
    if grid or refs:
        ax.legend(fontsize=8, loc="best")
    return _save(fig, path)


def run_plot_name(obj_id: int, scene_id: int) -> str:
    """File name of one object's run plot: ``obj<ID:02d>_scene<SS:02d>.png``."""
    return f"obj{obj_id:02d}_scene{scene_id:02d}.png"


def _reinit_kind(reason: str) -> str:
    return reason.split(":")[0].split(" ")[0] if reason else ""


def _err_series(rows: Sequence[RecordRow], attr: str):
    """(x, y clipped to _ERR_CLIP_MM, x of clipped/lost samples); NaN (no GT) stays a gap."""
    x = np.array([r.index for r in rows], dtype=float)
    y = np.array([getattr(r, attr) for r in rows], dtype=float)
    over = ~np.isnan(y) & (y > _ERR_CLIP_MM)
    y = np.where(over, _ERR_CLIP_MM, y)
    y = np.where(y <= 0, np.nan, np.maximum(y, 1e-3))  # log axis
    return x, y, x[over]


def _event_windows(rows: Sequence[RecordRow]):
    """(event, first index, last index) of maximal runs of consecutive rows with one event."""
    for ev, grp in groupby(rows, key=lambda r: r.event):
        grp = list(grp)
        if ev:
            yield ev, grp[0].index, grp[-1].index


def _step_values(rows: Sequence[RecordRow]) -> np.ndarray | None:
    """Per-row agent step size (window average) when the rows carry one; None otherwise
    (ICP runs), and the panel is left out."""
    vals = np.array([np.nan if getattr(r, "step_size", None) is None else r.step_size for r in rows], dtype=float)
    return None if np.isnan(vals).all() else vals


def plot_run(rows: Sequence[RecordRow], out_dir: str | Path, vis_threshold: float | None = None,
             step_threshold: float | None = None) -> list[Path]:
    """One PNG per (scene, object) of a run's records: ADD / ADI error (mm, log axis, clipped
    at 1 m; lost poses marked x), the visibility score (``vis_threshold``, a fraction, as a
    dashed line), the agent's step size when the rows carry one (``step_threshold`` dashed),
    reinits as vertical lines coloured by trigger, recorded events shaded.

    Files are ``out_dir/obj<ID>_scene<SS>.png``, returned sorted by (scene, object).
    """
    out = Path(out_dir)
    groups: dict[tuple[int, int], list[RecordRow]] = {}
    for r in rows:
        groups.setdefault((r.scene_id, r.obj_id), []).append(r)
    paths = []
    for (scene, oid), mine in sorted(groups.items()):
        mine.sort(key=lambda r: r.index)
        paths.append(_plot_object(mine, scene, oid, out / run_plot_name(oid, scene), vis_threshold,
                                  step_threshold))
    return paths


def _plot_object(rows: list[RecordRow], scene: int, oid: int, path: Path,
                 vis_threshold: float | None, step_threshold: float | None) -> Path:
    steps = _step_values(rows)
    n_panels = 3 if steps is not None else 2
    fig = Figure(figsize=(9.0, 2.3 * n_panels + 0.6), layout="constrained")
    axes = fig.subplots(n_panels, 1, sharex=True)
    ax_err, ax_vis = axes[0], axes[1]
    x = np.array([r.index for r in rows], dtype=float)

    for attr, label, color in (("add_mm", "ADD", "tab:blue"), ("adi_mm", "ADI", "tab:green")):
        ex, ey, clipped = _err_series(rows, attr)
        ax_err.plot(ex, ey, "-", color=color, label=label, linewidth=1.2, marker="." if len(ex) < 60 else None)
        if len(clipped):
            ax_err.plot(clipped, np.full(len(clipped), _ERR_CLIP_MM), "x", color=color)
    ax_err.set_yscale("log")
    errs = np.array([v for r in rows for v in (r.add_mm, r.adi_mm)], dtype=float)
    errs = errs[np.isfinite(errs) & (errs > 0)]
    bottom = max(1e-3, 0.5 * float(errs.min())) if len(errs) else 0.1
    ax_err.set_ylim(min(bottom, 0.5 * _AUC_LIMIT_MM), _ERR_CLIP_MM * 1.5)
    ax_err.axhline(_AUC_LIMIT_MM, color="k", linestyle=":", linewidth=0.8, label="AUC limit 100 mm")
    ax_err.set_ylabel("error (mm)")

    vis = np.array([r.visibility for r in rows], dtype=float)
    ax_vis.plot(x, vis, "-", color="tab:cyan", label="visibility", linewidth=1.2,
                marker="." if len(x) < 60 else None)
    if vis_threshold is not None:
        ax_vis.axhline(vis_threshold, color="tab:red", linestyle="--", linewidth=1.0,
                       label=f"threshold {vis_threshold:g}")
    ax_vis.set_ylim(-0.03, 1.03)
    ax_vis.set_ylabel("visible fraction")

    if steps is not None:
        ax_step = axes[2]
        ax_step.plot(x, steps, "-", color="tab:purple", label="step size", linewidth=1.2)
        if step_threshold is not None:
            ax_step.axhline(step_threshold, color="tab:red", linestyle="--", linewidth=1.0,
                            label=f"threshold {step_threshold:g}")
        ax_step.set_ylabel("final step size")

    seen: set[str] = set()
    for r in rows:
        if not r.reinit or r.reinit_reason in ("", "init"):
            continue
        kind = _reinit_kind(r.reinit_reason)
        color = _REINIT_COLORS.get(kind, "tab:brown")
        for ax in axes:
            ax.axvline(r.index, color=color, linewidth=1.0, alpha=0.8,
                       label=f"reinit ({kind})" if ax is ax_err and kind not in seen else None)
        seen.add(kind)
    seen_ev: set[str] = set()
    for ev, a, b in _event_windows(rows):
        color = _EVENT_COLORS.get(ev, "tab:gray")
        for ax in axes:
            ax.axvspan(a - 0.5, b + 0.5, color=color, alpha=0.2, linewidth=0,
                       label=ev if ax is ax_vis and ev not in seen_ev else None)
        seen_ev.add(ev)

    for ax in axes:
        ax.grid(True, alpha=0.3)
        handles, _ = ax.get_legend_handles_labels()
        if handles:
            ax.legend(fontsize=7, loc="upper right")
    axes[-1].set_xlabel("tracked frame index")
    n_re = sum(r.reinit and r.reinit_reason not in ("", "init") for r in rows)
    fig.suptitle(f"scene {scene}, object {oid}: {len(rows)} frames, {n_re} reinit{'' if n_re == 1 else 's'}",
                 fontsize=10)
    return _save(fig, path)


def plot_training(log_path: str | Path, out_png: str | Path) -> Path:
    """Training curves from a ``train`` log (JSONL, one line per epoch): losses, expert
    agreement, rewards, validation AUC, the learning benchmark and real-depth AUC against
    epochs; a figure with a 95 % interval in the log (``KEY_low`` / ``KEY_high``, or
    ``KEY_ci``) is drawn with it as a band: two epochs whose bands overlap are not told apart."""
    import json

    rows = [json.loads(ln) for ln in Path(log_path).read_text().splitlines() if ln.strip()]
    ep = [r["epoch"] for r in rows]
    fig = Figure(figsize=(22, 3.8))
    FigureCanvasAgg(fig)
    axes = fig.subplots(1, 5)
    panels = [("losses", ("bc_loss", "seg_loss", "ppo_value")),
              ("agreement / reward", ("expert_agreement", "reward_in_frame", "reward_cross_frame")),
              ("validation AUC (%)", ("val_add_auc", "val_adi_auc", "val_hold_add_auc")),
              ("learning benchmark: sign accuracy", ("probe_rot_sign_acc", "probe_trans_sign_acc")),
              ("real depth AUC (%)", ("real_add_auc", "real_adi_auc"))]
    for ax, (title, keys) in zip(axes, panels):
        for k in keys:
            ys = [_num(r.get(k)) for r in rows]
            (line,) = ax.plot(ep, ys, "o-", ms=3, label=k)
            lo, hi = _band(rows, k)
            if np.isfinite(lo).any():
                ax.fill_between(ep, lo, hi, color=line.get_color(), alpha=0.15, linewidth=0)
        ax.set_title(title)
        ax.set_xlabel("epoch")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
    fig.tight_layout()
    out_png = Path(out_png)
    fig.savefig(out_png, dpi=110)
    return out_png


LEARNING_PANELS = (("rotation-sign accuracy (≥ 1°)", "probe_rot_sign_acc"),
                   ("translation-sign accuracy (≥ 2 mm)", "probe_trans_sign_acc"),
                   ("median ADD after 10 steps (mm)", "probe_after_add_mm"),
                   ("median ADD from an exact start (mm)", "probe_exact_after_add_mm"))


def plot_learning(runs: dict[str, list[dict]], out_png: str | Path) -> Path:
    """Write ``learning_figure(runs)`` as a PNG; returns its path."""
    return _save(learning_figure(runs), out_png)


def learning_figure(runs: dict[str, list[dict]]) -> Figure:
    """The learning benchmark of training runs: each panel a probe figure against agent steps
    seen (top row, millions) and training wall time (bottom row, minutes); ``runs`` maps a
    label to its per-epoch log rows (``log.jsonl``); runs without the probe are left out."""
    fig = Figure(figsize=(16, 7))
    FigureCanvasAgg(fig)
    axes = fig.subplots(2, len(LEARNING_PANELS))
    for col, (title, key) in enumerate(LEARNING_PANELS):
        for label, rows in runs.items():
            rows = [r for r in rows if key in r]
            if not rows:
                continue
            ys = [r[key] for r in rows]
            lo, hi = _band(rows, key)
            for ax, xs in ((axes[0, col], [r.get("steps", 0) / 1e6 for r in rows]),
                           (axes[1, col], [r.get("seconds", 0) / 60 for r in rows])):
                (line,) = ax.plot(xs, ys, "o-", ms=3, label=label)
                if np.isfinite(lo).any():  # the sign accuracies' 95 % intervals
                    ax.fill_between(xs, lo, hi, color=line.get_color(), alpha=0.15, linewidth=0)
        axes[0, col].set_title(title, fontsize=9)
        axes[0, col].set_xlabel("agent steps seen (M)")
        axes[1, col].set_xlabel("training wall time (min)")
        for ax in axes[:, col]:
            ax.grid(alpha=0.3)
            if "sign" in key:
                ax.axhline(0.9, color="k", ls="--", lw=0.8)
            else:  # errors span 1-100 mm across encoders
                ax.set_yscale("log")
                if "exact" in key:
                    ax.axhline(2.0, color="k", ls="--", lw=0.8)
    axes[0, 0].legend(fontsize=7)
    fig.tight_layout()
    return fig


def plot_bench(result: dict, out_png: str | Path) -> Path:
    """Write ``bench_figure(result)`` as a PNG; returns its path."""
    return _save(bench_figure(result), out_png)


def bench_figure(result: dict) -> Figure:
    """Stacked per-stage medians (preprocess, render, network) against objects tracked, with
    the runtime targets (``RUNTIME_TARGETS_MS``: 25 ms for one object, 60 ms for five) and a
    30 Hz sensor's 33 ms as dashed lines."""
    ns = sorted(result["objects"], key=int)
    x = np.arange(len(ns))
    fig = Figure(figsize=(6.5, 4))
    FigureCanvasAgg(fig)
    ax = fig.subplots()
    bottom = np.zeros(len(ns))
    for key, colour in (("preprocess_ms", "tab:green"), ("render_ms", "tab:blue"), ("network_ms", "tab:orange")):
        vals = np.array([result["objects"][n][key] for n in ns])
        ax.bar(x, vals, bottom=bottom, color=colour, label=key.replace("_ms", ""))
        bottom += vals
    ax.plot(x, [result["objects"][n]["ms_per_frame"] for n in ns], "k.-", label="frame total")
    ax.axhline(1000 / 30, color="k", ls=":", lw=0.8, label="33 ms (30 Hz sensor)")
    for (n, ms), colour in zip(RUNTIME_TARGETS_MS.items(), ("tab:red", "tab:purple")):
        ax.axhline(ms, color=colour, ls="--", lw=1, label=f"{ms:.0f} ms ({n} object{'s' if n > 1 else ''} target)")
    ax.set_xticks(x, ns)
    ax.set_xlabel("objects tracked together")
    ax.set_ylabel("ms per frame (median)")
    ax.set_title(f"{result['device']}, {result['threads']} threads, {result['iterations']} iterations", fontsize=8)
    ax.legend(fontsize=7)
    ax.grid(axis="y", alpha=0.3)
    fig.tight_layout()
    return fig


PROFILE_GROUPS = (
    ("render", ("render",), "tab:blue"),
    ("masks, segments, sampling", ("depth_prep", "visibility", "segment", "sampling", "id_images"), "tab:green"),
    ("grid lookups", ("grid_lookup",), "tab:olive"),
    ("nearest neighbours", ("nearest",), "tab:cyan"),
    ("plane terms", ("plane_terms",), "tab:pink"),
    ("Gauss-Newton", ("solve", "gauss_newton"), "tab:red"),
    ("network layers", ("mlp", "seg_head", "policy_head"), "tab:orange"),
    ("open3d ICP", ("open3d_icp",), "tab:purple"),
)
"""Stage groups of ``plot_profile``: (label, stage names of ``run_profile``, colour); the
rest is drawn as "other (Python, actions, inputs)"."""


def plot_profile(result: dict, out_png: str | Path) -> Path:
    """One horizontal stacked bar per profiled run (tracker x objects x load) of
    ``trackagent.eval.profile.run_profile``: mean ms per frame in each stage group."""
    runs = result["runs"]
    fig = Figure(figsize=(8, 0.45 * len(runs) + 1.6))
    FigureCanvasAgg(fig)
    ax = fig.subplots()
    y = np.arange(len(runs))[::-1]
    left = np.zeros(len(runs))
    known = {s for _, stages, _ in PROFILE_GROUPS for s in stages}
    groups = [*PROFILE_GROUPS, ("other (Python, actions, inputs)", None, "tab:gray")]
    for label, stages, colour in groups:
        vals = np.array([sum(v for k, v in r["stages_mean_ms"].items()
                             if (k in stages if stages else k not in known)) for r in runs])
        if vals.any():
            ax.barh(y, vals, left=left, color=colour, label=label)
        left += vals
    ax.set_yticks(y, [f"{r['tracker']} x{r['objects']} {r['load']} (load {r['loadavg_before'][0]:.1f})"
                      for r in runs], fontsize=7)
    ax.set_xlabel("ms per frame (mean; self time per stage)")
    ax.set_title(f"{result['device']}, {result['threads']} thread(s)", fontsize=8)
    ax.legend(fontsize=6, loc="lower right")
    ax.grid(axis="x", alpha=0.3)
    fig.tight_layout()
    return _save(fig, out_png)


RUNTIME_TARGETS_MS = {1: 25.0, 5: 60.0}
"""Per-frame targets of issue 17 (objects tracked: ms): a 30 Hz depth sensor with margin."""


def runtime_figure(result: dict) -> Figure:
    """The paper's Fig. 4 analog from a ``run_profile`` result: ms per frame (median) against
    objects tracked, one line per tracker, solid idle and dashed with one other CPU-bound
    job (the ``loaded`` runs), the per-frame targets as crosses and the sensor's 33 ms."""
    runs = result["runs"]
    fig = Figure(figsize=(6.5, 4))
    FigureCanvasAgg(fig)
    ax = fig.subplots()
    colours = {}
    for tracker in dict.fromkeys(r["tracker"] for r in runs):
        colour = colours.setdefault(tracker, f"C{len(colours)}")
        for load, style in (("idle", "-"), ("loaded", "--")):
            pts = sorted((r["objects"], r["ms_per_frame"]) for r in runs if r["tracker"] == tracker and r["load"] == load)
            if pts:
                n, ms = zip(*pts)
                ax.plot(n, ms, style, marker="o", color=colour, label=f"{tracker} ({load})")
    ax.axhline(1000 / 30, color="k", ls=":", lw=0.8, label="33 ms (30 Hz sensor)")
    ax.plot(list(RUNTIME_TARGETS_MS), list(RUNTIME_TARGETS_MS.values()), "rx", ms=9, mew=2, ls="none",
            label="targets (25 ms x1, 60 ms x5)")
    ax.set_xlabel("objects tracked together")
    ax.set_ylabel("ms per frame (median)")
    ax.set_yscale("log")
    ax.set_title(f"{result['device']}, {result['threads']} thread(s)", fontsize=8)
    ax.legend(fontsize=7)
    ax.grid(alpha=0.3, which="both")
    fig.tight_layout()
    return fig


def plot_runtime(result: dict, out_png: str | Path) -> Path:
    """Write ``runtime_figure(result)`` as a PNG; returns its path."""
    return _save(runtime_figure(result), out_png)
