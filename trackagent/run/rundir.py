"""Run directories that survive: output paths checked before work, a ``status`` in
``config.json`` (running / complete / interrupted / failed, written atomically), records
streamed to disk as frames are tracked, and no silent mixing with an earlier run's files.
"""

from __future__ import annotations

import contextlib
import csv
import json
import os
import shutil
from pathlib import Path
from typing import Callable, Iterable

from trackagent.files import write_json
from trackagent.score.records import COLUMNS, OPTIONAL_COLUMNS, RecordRow, record_cells
from trackagent.track.tracing import FrameRecord, SequenceInfo, rows_from_records

__all__ = ["OutputError", "RunInterrupted", "check_output_file", "check_output_dir", "prepare_run_dir",
           "check_run_dir", "clear_run_dir", "read_config", "write_config", "set_status", "recording_status", "RecordsStream", "RUN_FILES", "STATUSES"]

STATUSES = ("running", "complete", "interrupted", "failed")
RUN_FILES = ("config.json", "summary.json", "records.csv", "results.csv", "table.md", "records_*.csv",
             "results_*.csv", "parts", "plots", "jobs")
"""What ``track`` / ``eval`` write into a run directory (``--overwrite`` removes exactly these)."""


class OutputError(RuntimeError):
    """An output path cannot be used (a directory where a file goes, an earlier run, ...)."""


class RunInterrupted(Exception):
    """Ctrl-C during a run: ``where`` it stopped, ``out`` the directory with the partial results."""

    def __init__(self, where: str, out: str | Path):
        super().__init__(f"interrupted at {where}; partial results in {out}")
        self.where, self.out = where, Path(out)


def _check_parent(path: Path, option: str) -> None:
    parent = path.parent
    while not parent.exists():  # the first existing ancestor must be a writable directory
        parent = parent.parent
    if not parent.is_dir():
        raise OutputError(f"{option} {path}: {parent} is a file, not a directory; choose another path")
    if not os.access(parent, os.W_OK | os.X_OK):
        raise OutputError(f"{option} {path}: {parent} is not writable; choose another path")


def check_output_file(path: str | Path, option: str, suffix: str | None = None) -> Path:
    """Check that a file can be written at ``path`` (before any work); OutputError explains."""
    path = Path(path)
    if path.is_dir():
        raise OutputError(f"{option} {path} is a directory; give a file name"
                          + (f" ending in {suffix}, e.g. {path / ('out' + suffix)}" if suffix else ""))
    if suffix and path.suffix.lower() != suffix:
        raise OutputError(f"{option} {path}: the file name must end in {suffix}, e.g. {path.with_suffix(suffix)}")
    _check_parent(path, option)
    return path


def check_output_dir(path: str | Path, option: str = "--out") -> Path:
    """Check that ``path`` can be (or is) a writable directory; OutputError explains."""
    path = Path(path)
    if path.exists() and not path.is_dir():
        raise OutputError(f"{option} {path} is a file; give a directory (it is created if missing)")
    if path.is_dir():
        if not os.access(path, os.W_OK | os.X_OK):
            raise OutputError(f"{option} {path} is not writable; choose another directory")
    else:
        _check_parent(path, option)
    return path


def _own_files(out: Path) -> list[Path]:
    found: list[Path] = []
    for pattern in RUN_FILES:
        found += sorted(out.glob(pattern))
    return found


def read_config(out: str | Path) -> dict | None:
    """``out/config.json`` as a dict (None when absent or unreadable)."""
    p = Path(out) / "config.json"
    try:
        return json.loads(p.read_text())
    except (OSError, ValueError):
        return None


def check_run_dir(out: str | Path, overwrite: bool = False, resume: bool = False,
                  option: str = "--out", resumable: bool = True) -> dict | None:
    """Check ``out`` before any work. An earlier run there is refused unless ``overwrite``
    (``clear_run_dir`` then removes its files, so no stale tracker's CSV outlives it) or
    ``resume`` (kept; its config is returned). Files that are not a run's are ignored;
    ``resumable=False``: the command cannot resume (its message offers no ``--resume``)."""
    out = check_output_dir(out, option)
    if overwrite and resume:
        raise OutputError("--overwrite and --resume exclude each other; pick one")
    if resume:
        conf = read_config(out)
        if conf is None:
            raise OutputError(f"--resume: {out} holds no run to resume (no readable config.json); drop --resume")
        return conf
    if out.is_dir() and _own_files(out) and not overwrite:
        conf = read_config(out) or {}
        raise OutputError(f"{out} already holds a run (status {conf.get('status', 'unknown')}); pass "
                          "--overwrite to replace it, " + ("--resume to continue it, " if resumable else "")
                          + "or another --out")
    return None


def clear_run_dir(out: str | Path) -> Path:
    """Remove an earlier run's files from ``out`` (only ``RUN_FILES``); create ``out``."""
    out = Path(out)
    if out.is_dir():
        for p in _own_files(out):
            shutil.rmtree(p) if p.is_dir() else p.unlink()
    out.mkdir(parents=True, exist_ok=True)
    return out


def prepare_run_dir(out: str | Path, overwrite: bool = False, resume: bool = False,
                    option: str = "--out") -> dict | None:
    """``check_run_dir``, then ``clear_run_dir`` unless resuming (library users, one call)."""
    conf = check_run_dir(out, overwrite, resume, option)
    if not resume:
        clear_run_dir(out)
    return conf


def write_config(out: str | Path, config: dict, status: str) -> None:
    """Write ``out/config.json`` atomically with ``status``."""
    if status not in STATUSES:
        raise ValueError(f"status must be one of {STATUSES}")
    write_json(Path(out) / "config.json", {**config, "status": status})


def set_status(out: str | Path, status: str, **extra) -> None:
    """Update the ``status`` (and extra keys) of ``out/config.json``, atomically."""
    conf = read_config(out) or {}
    write_config(out, {**conf, **extra}, status)


@contextlib.contextmanager
def recording_status(out: str | Path, where: Callable[[], str]):
    """Around a run's work: Ctrl-C sets ``status`` interrupted (with ``where()`` it stopped) and
    raises ``RunInterrupted``; any other error sets ``failed`` and propagates."""
    try:
        yield
    except KeyboardInterrupt:
        at = where()
        set_status(out, "interrupted", interrupted_at=at)
        raise RunInterrupted(at, out) from None
    except BaseException as exc:
        set_status(out, "failed", error=str(exc))
        raise


class RecordsStream:
    """A tracer that appends every frame's rows to a records CSV and flushes, so an
    interrupted run keeps every frame it finished. ``append`` continues an existing file."""

    def __init__(self, path: str | Path, append: bool = False):
        self.path = Path(path)
        self.append = append and self.path.is_file()
        self._f = None
        self._w = None
        self._models: dict = {}
        self.frames = 0

    def start_sequence(self, info: SequenceInfo, models: dict) -> None:
        self._models = models
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._f = open(self.path, "a" if self.append else "w", newline="")
        self._w = csv.writer(self._f)
        if not self.append:
            self._w.writerow(COLUMNS + OPTIONAL_COLUMNS)
            self._f.flush()

    def log_frame(self, frame, record: FrameRecord) -> None:
        self.write_rows(rows_from_records([record]))
        self.frames += 1

    def write_rows(self, rows: Iterable[RecordRow]) -> None:
        for r in rows:
            self._w.writerow(record_cells(r))
        self._f.flush()

    def end_sequence(self) -> None:
        self.close()

    def close(self) -> None:
        if self._f is not None:
            self._f.close()
            self._f = None
