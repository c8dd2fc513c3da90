"""The records table of a run (``records.csv``; an eval's ``records_<tracker>.csv``): one
row per (frame, object), with the errors the tracking loop computed.

Poses as 12 space-separated numbers (R row-major, then t in metres). Every float is written
exactly (shortest round-trip text), so summaries computed from the table equal those
computed from the records in memory or from the eval job store. ``trackagent inspect``
reads these back.
"""

from __future__ import annotations

import collections
import csv
import io
import json
import logging
import math
from dataclasses import dataclass, field
from itertools import groupby
from pathlib import Path
from typing import Iterable, Sequence

import numpy as np

from trackagent.files import atomic_path
from trackagent.score.quality import SIGNALS

log = logging.getLogger(__name__)

__all__ = ["RecordRow", "write_records", "read_records",
           "RunError", "TrackerNotInRun", "find_records", "record_cells", "tracker_of"]

COLUMNS = ["scene_id", "im_id", "index", "obj_id", "reinit", "reinit_reason", "event",
           "visibility", "n_points", "add_mm", "adi_mm", "render_ms", "preprocess_ms",
           "update_ms", "total_ms", "pose", "gt"]
OPTIONAL_COLUMNS = ["step_size", "p_lost", *(f"sig_{k}" for k in SIGNALS), "seed"]
"""Written always, read when present (tables of earlier versions lack them)."""


class RunError(RuntimeError):
    """A run directory is missing or unreadable."""


@dataclass(frozen=True)
class RecordRow:
    """One (frame, object) row of a run's records table."""

    scene_id: int
    im_id: int
    index: int
    obj_id: int
    reinit: bool
    reinit_reason: str
    event: str
    visibility: float
    n_points: int
    add_mm: float
    """NaN when there is no GT."""
    adi_mm: float
    render_ms: float
    preprocess_ms: float
    update_ms: float
    total_ms: float
    pose: np.ndarray
    """(4, 4) estimate, metres."""
    gt: np.ndarray | None
    step_size: float = math.nan
    """The agent's final step size averaged over the reinit policy's window (NaN: no agent)."""
    signals: dict = field(default_factory=dict)
    """The loss detector's inputs (``trackagent.score.quality.SIGNALS``; empty: not recorded)."""
    p_lost: float = math.nan
    """The loss detector's probability that the object is lost (NaN: no detector)."""
    seed: int = 0
    """The tracker seed (``TrackerConfig.seed``: init perturbation, sampled points) of the row."""


def _pose_str(T: np.ndarray | None) -> str:
    if T is None:
        return ""
    return " ".join(_num(v) for v in np.concatenate([T[:3, :3].reshape(-1), T[:3, 3]]))


def _num(v) -> str:
    """A float as the shortest text that reads back to the same float (``nan``, ``inf`` too):
    the table is exact, so a summary from ``records.csv`` equals one from the job store."""
    return repr(float(v))


def _pose_parse(text: str) -> np.ndarray | None:
    if not text:
        return None
    v = np.array([float(x) for x in text.split()])
    T = np.eye(4)
    T[:3, :3] = v[:9].reshape(3, 3)
    T[:3, 3] = v[9:12]
    return T


def record_cells(r: RecordRow) -> list:
    """One records-table row as CSV cells (columns ``COLUMNS + OPTIONAL_COLUMNS``)."""
    return [r.scene_id, r.im_id, r.index, r.obj_id, int(r.reinit), r.reinit_reason,
            r.event, _num(r.visibility), r.n_points, _num(r.add_mm),
            _num(r.adi_mm), _num(r.render_ms), _num(r.preprocess_ms),
            _num(r.update_ms), _num(r.total_ms), _pose_str(r.pose), _pose_str(r.gt),
            _num(r.step_size), _num(r.p_lost), *(_num(r.signals.get(k, math.nan)) for k in SIGNALS), r.seed]


def write_records(path: str | Path, rows: Iterable[RecordRow]) -> None:
    """Write the records table as CSV (atomically: temp file + rename)."""
    with atomic_path(path) as tmp, open(tmp, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(COLUMNS + OPTIONAL_COLUMNS)
        for r in rows:
            w.writerow(record_cells(r))


class TrackerNotInRun(RunError):
    """``--tracker`` names a tracker whose records a run does not hold (a usage error)."""


def tracker_of(records: Path) -> str | None:
    """The tracker of a records table: ``records_<tracker>.csv`` of an eval, or the
    ``tracker`` of the ``config.json`` beside a run's ``records.csv`` (None when unknown)."""
    if records.stem.startswith("records_"):
        return records.stem[len("records_"):]
    try:
        name = json.loads((records.parent / "config.json").read_text()).get("tracker")
    except (OSError, ValueError, AttributeError):
        return None
    return name if isinstance(name, str) else None


def find_records(run_dir: str | Path, tracker: str | None = None) -> Path:
    """The records table of a run (``records.csv``) or an eval directory (its
    ``records_<tracker>.csv``; ``tracker`` picks one when there are several); RunError
    explains what is there otherwise (TrackerNotInRun when ``tracker`` is not there)."""
    run_dir = Path(run_dir)
    if run_dir.is_file() or (run_dir / "records.csv").is_file():
        path = run_dir if run_dir.is_file() else run_dir / "records.csv"
        have = tracker_of(path) if tracker is not None else None
        if have is not None and have != tracker:
            others = sorted(p.stem[len("records_"):] for p in path.parent.glob("records_*.csv"))
            raise TrackerNotInRun(f"{path} holds the records of {have}, not {tracker!r}"
                                  + (f"; {path.parent} has records of {', '.join(others)}" if others else ""))
        return path
    found = sorted(run_dir.glob("records_*.csv")) if run_dir.is_dir() else []
    names = [p.stem[len("records_"):] for p in found]
    if tracker is not None:
        if tracker in names:
            return found[names.index(tracker)]
        if names:
            raise TrackerNotInRun(f"{run_dir} has no records of tracker {tracker!r}: it has {', '.join(names)}")
    if len(found) == 1:
        return found[0]
    if found:
        raise RunError(f"{run_dir} holds records of several trackers ({', '.join(names)}): "
                       "pass --tracker NAME")
    raise RunError(f"no records table in {run_dir}: pass a run directory written by "
                   "`trackagent track --out RUN_DIR` or `trackagent eval --out DIR`")


def read_records(path: str | Path) -> list[RecordRow]:
    """Read a records table written by ``write_records``; RunError names the file on failure."""
    path = Path(path)
    if path.is_dir():
        path = path / "records.csv"
    if not path.is_file():
        raise RunError(f"no records table at {path}: pass a run directory written by "
                       "`trackagent track --out RUN_DIR`")
    rows = []
    with open(path, newline="") as f:
        text = f.read().lstrip("\ufeff")  # a byte-order mark (a spreadsheet's re-save) is not a column name
    if text and not text.endswith("\n"):  # a last line cut short (a full disk, a kill mid-write): dropped
        log.warning("%s: its last line is incomplete (the write was cut short); it is ignored", path)
        text = text[:text.rfind("\n") + 1]
    reader = csv.DictReader(io.StringIO(text, newline=""))
    if reader.fieldnames is None or set(COLUMNS) - set(reader.fieldnames):
        raise RunError(f"{path} is not a trackagent records table (columns differ)")
    for d in reader:
        try:
            rows.append(RecordRow(
                int(d["scene_id"]), int(d["im_id"]), int(d["index"]), int(d["obj_id"]),
                d["reinit"] == "1", d["reinit_reason"], d["event"], float(d["visibility"]),
                int(d["n_points"]), float(d["add_mm"]), float(d["adi_mm"]),
                float(d["render_ms"]), float(d["preprocess_ms"]), float(d["update_ms"]),
                float(d["total_ms"]), _pose_parse(d["pose"]), _pose_parse(d["gt"]),
                float(d.get("step_size") or "nan"),
                {k: float(d[f"sig_{k}"]) for k in SIGNALS if d.get(f"sig_{k}")},
                float(d.get("p_lost") or "nan"), int(d.get("seed") or 0)))
        except (ValueError, TypeError, KeyError) as exc:
            raise RunError(f"{path}:{reader.line_num}: malformed row ({exc})") from exc
        r = rows[-1]
        if r.add_mm < 0 or r.adi_mm < 0:
            raise RunError(f"{path}:{reader.line_num}: a negative error (add_mm {r.add_mm:g}, adi_mm {r.adi_mm:g}): "
                           "errors are distances; the table was edited or is not trackagent's")
    counts = collections.Counter((r.seed, r.scene_id, r.index, r.obj_id) for r in rows)
    if len(counts) != len(rows):
        dup = next(k for k, n in counts.items() if n > 1)
        raise RunError(f"{path}: the (seed, scene, frame, object) sample {dup} appears more than once: a table "
                       "holds each sample once (were two tables concatenated?)")
    return rows


def since_last_reinit(rows: Sequence[RecordRow], upto: int) -> int:
    """Frames an object has been tracked since its last (re)init, counted up to ``upto``."""
    n = 0
    for r in rows:
        if r.index > upto:
            break
        n = 1 if r.reinit else n + 1
    return n


def record_windows(rows: Sequence[RecordRow], pred):
    """Maximal runs of consecutive rows (by index) for which ``pred`` holds."""
    for flag, grp in groupby(rows, key=pred):
        grp = list(grp)
        if flag:
            yield grp
