"""Summaries of records rows: the ``summary.json`` dict (AUC per tracker and object), its
Markdown table (Table 1 of the paper), BOP results rows and time per frame."""

from __future__ import annotations

import logging
from typing import Protocol, Sequence

import numpy as np

from trackagent.data.bop import ResultRow
from trackagent.data.objects import ycbv_table
from trackagent.score.metrics import (
    ADDS_SYMMETRIC_IDS,
    EVAL_POINTS,
    auc,
    vocap_auc,
)
from trackagent.score.records import RecordRow
from trackagent.score.stats import (
    CONFIDENCE,
    METRICS,
    NO_DIFFERENCE,
    RESAMPLES,
    auc_interval,
    metric_errors,
    paired_difference,
    seed_spread,
)

log = logging.getLogger("trackagent")


class RunProtocol(Protocol):
    """What a summary records of the protocol (``RunConfig`` has these fields)."""

    frames: str
    reinit: str
    init: str


def result_rows(rows: Sequence[RecordRow]) -> list[ResultRow]:
    """The BOP results rows of records rows: the finite estimates, each with its frame's time
    in seconds."""
    return [ResultRow(r.scene_id, r.im_id, r.obj_id, 1.0, r.pose, r.total_ms / 1000.0)
            for r in rows if np.isfinite(r.pose).all()]


def _frame_times(rows: Sequence[RecordRow]) -> tuple[list[float], list[float]]:
    """(each sequence's first frame's total ms, every later frame's): every object of a frame
    shares its time; a sequence is a (scene, seed)."""
    per_frame = {(r.scene_id, r.seed, r.index): r.total_ms for r in rows}
    first = {}
    for (scene, seed, index) in per_frame:
        first[(scene, seed)] = min(index, first.get((scene, seed), index))
    firsts = [ms for (sc, se, i), ms in per_frame.items() if i == first[(sc, se)]]
    later = [ms for (sc, se, i), ms in per_frame.items() if i != first[(sc, se)]]
    return firsts, later


def ms_per_frame(rows: Sequence[RecordRow]) -> float:
    """Mean total time per tracked frame after each sequence's first (which carries the
    start-up: surface grids, the first render; ``first_frame_ms``); all frames when no sequence
    has a second."""
    firsts, later = _frame_times(rows)
    times = later or firsts
    return float(np.mean(times)) if times else float("nan")


def first_frame_ms(rows: Sequence[RecordRow]) -> float:
    """Mean total time of each sequence's first frame (start-up included)."""
    firsts, _ = _frame_times(rows)
    return float(np.mean(firsts)) if firsts else float("nan")


def summarise(rows_by_tracker: dict[str, list[RecordRow]], ms_by_tracker: dict[str, float],
              dataset: str, run_cfg: RunProtocol) -> dict:
    """The ``summary.json`` dict (AUC in percent), with the uncertainty of every AUC: per
    tracker, object and scene the pooled AUC over every seed and its 95 % interval (a bootstrap
    over object tracks), the mean and sd over seeds, and every pair of trackers' paired
    differences with a verdict (``trackagent.score.stats``). Shape documented in the README."""

    names = {k: v["name"] for k, v in ycbv_table().items()}
    out = {"dataset": dataset,
           "protocol": {"frames": run_cfg.frames, "reinit": run_cfg.reinit, "init": run_cfg.init},
           "metrics": METRICS_NOTE,
           "uncertainty": UNCERTAINTY_NOTE,
           "trackers": {}}
    for name, rows in rows_by_tracker.items():
        scored = [r for r in rows if not np.isnan(r.add_mm)]
        objs = {}
        for oid in sorted({r.obj_id for r in scored}):
            mine = [r for r in scored if r.obj_id == oid]
            objs[str(oid)] = {"name": names.get(oid, f"obj_{oid:06d}"), **_aucs(mine),
                              "samples": len(mine), "ci": _intervals(mine),
                              "reinits": _reinits(r for r in rows if r.obj_id == oid)}
        scenes = {}
        for sid in sorted({r.scene_id for r in scored}):
            mine = [r for r in scored if r.scene_id == sid]
            scenes[str(sid)] = {**_aucs(mine), "samples": len(mine), "ci": _intervals(mine)}
        seeds = sorted({r.seed for r in rows})
        per_seed_reinits = [_reinits(r for r in rows if r.seed == k) for k in seeds]
        out["trackers"][name] = {
            "all": {**_aucs(scored), "samples": len(scored),
                    "tracks": len({(r.scene_id, r.obj_id) for r in scored}),
                    "ci": _intervals(scored),
                    "over_seeds": {m: seed_spread(scored, m) for m in METRICS}},
            "seeds": seeds,
            "objects": objs,
            "scenes": scenes,
            "reinits": _reinits(rows),
            "reinits_over_seeds": _spread(per_seed_reinits),
            "ms_per_frame": ms_by_tracker[name], "first_frame_ms": first_frame_ms(rows)}
    out["comparisons"] = comparisons(rows_by_tracker)
    return out


def comparisons(rows_by: dict[str, list[RecordRow]]) -> list[dict]:
    """Every pair (A, B) of ``rows_by``'s entries in order: A − B of each AUC with its paired
    95 % interval and verdict, over the (track, seed) samples both have. Pairs whose seeds
    differ are compared on the seeds they share (``seeds``)."""
    out = []
    keys = list(rows_by)
    for i, a in enumerate(keys):
        for b in keys[i + 1:]:
            shared = sorted({r.seed for r in rows_by[a]} & {r.seed for r in rows_by[b]})
            ra = [r for r in rows_by[a] if r.seed in shared]
            rb = [r for r in rows_by[b] if r.seed in shared]
            diffs = {m: paired_difference(ra, rb, m, a, b) for m in METRICS}
            any_d = diffs[METRICS[0]]
            out.append({"a": a, "b": b, "seeds": shared, "tracks": any_d.tracks, "samples": any_d.samples,
                        **{m: d.as_dict() for m, d in diffs.items()}})
    return out


def _intervals(rows) -> dict:
    """Each AUC's 95 % interval: ``{metric: {value, low, high, units, unit, samples}}``."""
    return {m: auc_interval(rows, m).as_dict() for m in METRICS}


def _spread(values) -> dict:
    v = np.asarray(list(values), dtype=np.float64)
    return {"mean": float(v.mean()) if v.size else None, "sd": float(v.std(ddof=1)) if v.size > 1 else None}


UNCERTAINTY_NOTE = {
    "interval": f"{round(CONFIDENCE * 100)} % BCa bootstrap (scipy.stats.bootstrap, {RESAMPLES} resamples, "
                f"generator seed 0) of the pooled AUC",
    "unit": "object track: a (scene, object) pair, every seed's samples kept together "
            "(a group of one track resamples its seed runs: 'unit': 'seed runs')",
    "paired": "A - B resamples the same tracks for both sides; 'A above B' when the interval lies above 0",
    "over_seeds": "mean and sample sd over tracker seeds of each seed's pooled AUC"}
"""How the intervals of ``summary.json`` are made (``trackagent.score.stats``)."""


METRICS_NOTE = {"auc": "exact area under accuracy vs threshold on (0, 0.1 m], %",
                "vocap": "the YCB-Video toolbox's VOCap on the same errors, %",
                "add_s": f"ADI for objects {sorted(ADDS_SYMMETRIC_IDS)}, ADD otherwise",
                "points": EVAL_POINTS}
"""How the ``summary.json`` numbers are defined (``docs/metrics.md``)."""


def _aucs(rows) -> dict:
    """ADD / ADI / ADD(-S) AUCs of rows with GT: exact area, and the toolbox's VOCap beside."""
    errors = {m: metric_errors(rows, m) for m in METRICS}
    return {**{m: auc(errors[m]) for m in METRICS},
            **{m.replace("_auc", "_vocap"): vocap_auc(errors[m]) for m in METRICS}}


def _reinits(rows) -> int:
    """Re-initialisations after the first one (rows with or without GT)."""
    return sum(r.reinit and r.reinit_reason != "init" for r in rows)


def table_markdown(summary: dict) -> str:
    """A Table-1-style Markdown table: per object ADD / ADI / ADD(-S) AUC (exact area) per
    tracker, the All Frames row, the same row as the YCB-Video toolbox's VOCap, reinits and
    ms/frame."""
    trackers = list(summary["trackers"])
    p = summary["protocol"]
    head = "| object | " + " | ".join(f"{t} ADD | {t} ADI | {t} ADD(-S)" for t in trackers) + " |"
    sep = "|---|" + "---:|---:|---:|" * len(trackers)
    lines = [f"Dataset `{summary['dataset']}`; frames: {p['frames']}; reinit: {p['reinit']}; "
             f"init: {p['init']}. AUC of ADD / ADI / ADD(-S) on (0, 0.1 m], %: exact area "
             f"(the VOCap row: the YCB-Video toolbox's AUC); {EVAL_POINTS} model points; ADD(-S) "
             f"uses ADI for objects {', '.join(map(str, sorted(ADDS_SYMMETRIC_IDS)))}.", "", head, sep]
    oids = sorted({int(o) for t in trackers for o in summary["trackers"][t]["objects"]})
    for oid in oids:
        cells = []
        name = ""
        for t in trackers:
            o = summary["trackers"][t]["objects"].get(str(oid))
            name = o["name"] if o else name
            cells += [f"{o[k]:.1f}" for k in ("add_auc", "adi_auc", "adds_auc")] if o else ["-"] * 3
        lines.append(f"| {oid:02d} {name} | " + " | ".join(cells) + " |")
    for label, keys in (("**All Frames**", ("add_auc", "adi_auc", "adds_auc")),
                        ("All Frames, VOCap", ("add_vocap", "adi_vocap", "adds_vocap"))):
        bold = "**" if label.startswith("**") else ""
        cells = [f"{bold}{summary['trackers'][t]['all'][k]:.1f}{bold}" for t in trackers for k in keys]
        lines.append(f"| {label} | " + " | ".join(cells) + " |")
    tr = summary["trackers"]
    if all("ci" in tr[t]["all"] for t in trackers):
        lines.append(f"| All Frames, {round(CONFIDENCE * 100)} % interval | " + " | ".join(
            _bracket(tr[t]["all"]["ci"][k]) for t in trackers for k in METRICS) + " |")
        if any(len(tr[t].get("seeds", ())) > 1 for t in trackers):
            lines.append("| mean ± sd over seeds | " + " | ".join(
                _pm(tr[t]["all"]["over_seeds"][k]) for t in trackers for k in METRICS) + " |")
    lines.append("| reinits | " + " | ".join(f"{_reinit_cell(tr[t])} |  | " for t in trackers) + " |")
    lines.append("| ms/frame | " + " | ".join(
        f"{summary['trackers'][t]['ms_per_frame']:.1f} |  | " for t in trackers) + " |")
    if all("first_frame_ms" in tr[t] for t in trackers):
        lines.append("| first frame ms (start-up) | " + " | ".join(
            f"{tr[t]['first_frame_ms']:.0f} |  | " for t in trackers) + " |")
    samples = ", ".join(f"{t}: {summary['trackers'][t]['all']['samples']}" for t in trackers)
    lines += ["", f"Samples (frame, object): {samples}."]
    if all("ci" in tr[t]["all"] for t in trackers):
        seeds = {t: tr[t].get("seeds", [0]) for t in trackers}
        lines += ["", "Seeds: " + ", ".join(f"{t}: {_ids(seeds[t])}" for t in trackers)
                  + f"; object tracks: " + ", ".join(f"{t}: {tr[t]['all']['tracks']}" for t in trackers)
                  + f". Intervals: {round(CONFIDENCE * 100)} % BCa bootstrap over object tracks "
                  "(every seed's samples of a track together)."]
    lines += _comparisons_markdown(summary.get("comparisons", []))
    return "\n".join(lines) + "\n"


def _reinit_cell(t: dict) -> str:
    """The reinit count; with several seeds also its mean ± sd per seed."""
    spread = t.get("reinits_over_seeds")
    if len(t.get("seeds", ())) > 1 and t["reinits"] and spread and spread["sd"] is not None:
        return f"{t['reinits']} ({spread['mean']:.1f} ± {spread['sd']:.1f} per seed)"
    return str(t["reinits"])


def objects_markdown(summary: dict, tracker: str) -> str:
    """One tracker's objects and scenes, worst ADD AUC first, each AUC with its 95 % interval
    (over the object's tracks, or a single track's seed runs): where a run fails, and whether
    that is more than noise. Empty when the summary has no intervals (an older run)."""
    t = summary["trackers"][tracker]
    if "ci" not in t["all"]:
        return ""
    lines = [f"Per object and scene, `{tracker}`, worst ADD AUC first ({round(CONFIDENCE * 100)} % intervals):", "",
             "| object / scene | ADD | ADI | ADD(-S) | units | samples |", "|---|---|---|---|---:|---:|"]
    groups = [(f"{int(k):02d} {o['name']}", o) for k, o in t["objects"].items()]
    groups += [(f"scene {int(k)}", o) for k, o in t.get("scenes", {}).items()]
    for name, o in sorted(groups, key=lambda g: (g[1]["add_auc"], g[0])):
        ci = o["ci"]
        cells = [f"{o[k]:.1f} {_bracket(ci[k])}" for k in METRICS]
        lines.append(f"| {name} | " + " | ".join(cells) + f" | {ci['add_auc']['units']} {ci['add_auc']['unit']} | "
                     f"{o['samples']} |")
    return "\n".join(lines) + "\n"


def _comparisons_markdown(comps: list[dict]) -> list[str]:
    """The paired differences as a table: A − B of each AUC, its interval, the verdict."""
    if not comps:
        return []
    lines = ["", f"Paired differences, A − B in AUC points, {round(CONFIDENCE * 100)} % paired interval "
             "(the same tracks and seeds resampled for both):", "",
             "| A − B | ADD | ADI | ADD(-S) | tracks | seeds |", "|---|---|---|---|---:|---|"]
    for c in comps:
        cells = [("-" if c[m]["diff"] is None else f"{c[m]['diff']:+.1f} {_bracket(c[m], signed=True)} "
                  f"{_verdict_cell(c[m]['verdict'])}") for m in METRICS]
        lines.append(f"| {c['a']} − {c['b']} | " + " | ".join(cells) + f" | {c['tracks']} | {_ids(c['seeds'])} |")
    return lines


def _verdict_cell(text: str) -> str:
    return f"**{text}**" if text != NO_DIFFERENCE else f"({text})"


def _bracket(ci: dict, signed: bool = False) -> str:
    if ci["low"] is None or ci["high"] is None:
        return "[n/a: one unit]"
    f = "{:+.1f}" if signed else "{:.1f}"
    return "[" + f.format(ci["low"]) + ", " + f.format(ci["high"]) + "]"


def _pm(spread: dict) -> str:
    if spread["mean"] is None:
        return "-"
    return f"{spread['mean']:.1f} ± {spread['sd']:.1f}" if spread["sd"] is not None else f"{spread['mean']:.1f}"


def _ids(ids) -> str:
    """0-9 for a run of consecutive ids, else a comma list."""
    ids = sorted(ids)
    if len(ids) > 2 and ids == list(range(ids[0], ids[-1] + 1)):
        return f"{ids[0]}-{ids[-1]}"
    return ",".join(map(str, ids))
