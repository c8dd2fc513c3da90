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
    add_s_errors,
    auc,
    vocap_auc,
)
from trackagent.score.records import RecordRow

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


def ms_per_frame(rows: Sequence[RecordRow]) -> float:
    """Mean total time per tracked frame (every object of a frame shares its time)."""
    per_frame = {(r.scene_id, r.index): r.total_ms for r in rows}
    return float(np.mean(list(per_frame.values()))) if per_frame else float("nan")


def summarise(rows_by_tracker: dict[str, list[RecordRow]], ms_by_tracker: dict[str, float],
              dataset: str, run_cfg: RunProtocol) -> dict:
    """The ``summary.json`` dict (AUC in percent). Shape documented in the README."""

    names = {k: v["name"] for k, v in ycbv_table().items()}
    out = {"dataset": dataset,
           "protocol": {"frames": run_cfg.frames, "reinit": run_cfg.reinit, "init": run_cfg.init},
           "metrics": METRICS_NOTE,
           "trackers": {}}
    for name, rows in rows_by_tracker.items():
        scored = [r for r in rows if not np.isnan(r.add_mm)]
        objs = {}
        for oid in sorted({r.obj_id for r in scored}):
            mine = [r for r in scored if r.obj_id == oid]
            objs[str(oid)] = {"name": names.get(oid, f"obj_{oid:06d}"), **_aucs(mine),
                              "samples": len(mine),
                              "reinits": _reinits(r for r in rows if r.obj_id == oid)}
        out["trackers"][name] = {
            "all": {**_aucs(scored), "samples": len(scored)},
            "objects": objs,
            "reinits": _reinits(rows),
            "ms_per_frame": ms_by_tracker[name]}
    return out


METRICS_NOTE = {"auc": "exact area under accuracy vs threshold on (0, 0.1 m], %",
                "vocap": "the YCB-Video toolbox's VOCap on the same errors, %",
                "add_s": f"ADI for objects {sorted(ADDS_SYMMETRIC_IDS)}, ADD otherwise",
                "points": EVAL_POINTS}
"""How the ``summary.json`` numbers are defined (``docs/metrics.md``)."""


def _aucs(rows) -> dict:
    """ADD / ADI / ADD(-S) AUCs of rows with GT: exact area, and the toolbox's VOCap beside."""
    add = [r.add_mm / 1000 for r in rows]
    adi = [r.adi_mm / 1000 for r in rows]
    add_s = add_s_errors([r.obj_id for r in rows], add, adi)
    return {"add_auc": auc(add), "adi_auc": auc(adi), "adds_auc": auc(add_s),
            "add_vocap": vocap_auc(add), "adi_vocap": vocap_auc(adi), "adds_vocap": vocap_auc(add_s)}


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
    lines.append("| reinits | " + " | ".join(
        f"{summary['trackers'][t]['reinits']} |  | " for t in trackers) + " |")
    lines.append("| ms/frame | " + " | ".join(
        f"{summary['trackers'][t]['ms_per_frame']:.1f} |  | " for t in trackers) + " |")
    samples = ", ".join(f"{t}: {summary['trackers'][t]['all']['samples']}" for t in trackers)
    lines += ["", f"Samples (frame, object): {samples}."]
    return "\n".join(lines) + "\n"
