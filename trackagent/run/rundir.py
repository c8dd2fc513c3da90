"""Run directories that survive: output paths checked before work, a ``status`` in
``config.json`` (running / complete / interrupted / failed, written atomically), records
streamed to disk as frames are tracked, and no silent mixing with an earlier run's files.
"""

from __future__ import annotations

import contextlib
import csv
import io
import json
import os
import shutil
from pathlib import Path
from typing import Callable, Iterable

from trackagent.files import write_json
from trackagent.score.records import COLUMNS, OPTIONAL_COLUMNS, RecordRow, record_cells
from trackagent.track.tracing import FrameRecord, SequenceInfo, rows_from_records

__all__ = ["OutputError", "RunInterrupted", "check_output_file", "check_not_run_file", "check_output_dir", "prepare_run_dir",
           "check_run_dir", "clear_run_dir", "read_config", "write_config", "set_status", "recording_status", "RecordsStream", "RunLock", "check_lock",
           "LOCK_FILE", "RUN_FILES", "MANIFEST", "STATUSES", "note_files", "foreign_files"]

STATUSES = ("running", "complete", "interrupted", "failed")
RUN_FILES = ("config.json", "summary.json", "records.csv", "results.csv", "table.md", "sweep.json", "sweep.md",
             "parts", "jobs")
"""What ``track`` / ``eval`` always write into a run directory. ``--overwrite`` removes these, an
eval's ``records_<tracker>.csv`` / ``results_<tracker>.csv`` of the trackers its config.json
names, and the files listed in ``MANIFEST`` (plots ``inspect`` wrote): never other files."""
SWEEP_FIGURE = "fig3_reinits_vs_auc.png"
"""The figure ``eval --sweep`` writes beside its ``sweep.json``."""
MANIFEST = ".trackagent_files"
"""In a run directory: the other files trackagent wrote there, one relative path per line (``note_files``)."""
LOCK_FILE = ".trackagent.lock"
"""In a run directory while a run writes into it: the owner's pid (``RunLock``)."""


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


def check_output_file(path: str | Path, option: str, suffix: str | None = None,
                      overwrite: bool | None = None) -> Path:
    """Check that a file can be written at ``path`` (before any work); OutputError explains.
    ``overwrite=False``: an existing file is refused (``--overwrite`` replaces it); None: not
    checked."""
    path = Path(path)
    if overwrite is False and path.is_file():
        raise OutputError(f"{option} {path} exists; pass --overwrite to replace it, or give another file name")
    if path.is_dir():
        raise OutputError(f"{option} {path} is a directory; give a file name"
                          + (f" ending in {suffix}, e.g. {path / ('out' + suffix)}" if suffix else ""))
    if suffix and path.suffix.lower() != suffix:
        raise OutputError(f"{option} {path}: the file name must end in {suffix}, e.g. {path.with_suffix(suffix)}")
    _check_parent(path, option)
    return path


def check_not_run_file(path: str | Path, out: str | Path, option: str) -> None:
    """OutputError when ``path`` is one of the files a run writes into ``out`` (``RUN_FILES``)."""
    p = Path(path).resolve()
    if p.parent == Path(out).resolve() and any(p.match(pattern) for pattern in RUN_FILES):
        raise OutputError(f"{option} {path} is the run's own {p.name} in --out {out}: give another file name")


def check_output_dir(path: str | Path, option: str = "--out") -> Path:
    """Check that ``path`` can be (or is) a writable directory; OutputError explains."""
    path = Path(path)
    if path.is_symlink() and not path.exists():
        raise OutputError(f"{option} {path} is a symbolic link to {os.readlink(path)}, which does not exist: "
                          "remove the link, or create the folder it points to")
    if path.exists() and not path.is_dir():
        raise OutputError(f"{option} {path} is a file; give a directory (it is created if missing)")
    if path.is_dir():
        if not os.access(path, os.W_OK | os.X_OK):
            raise OutputError(f"{option} {path} is not writable; choose another directory")
    else:
        _check_parent(path, option)
    return path


def _own_files(out: Path) -> list[Path]:
    """The files and folders of ``out`` a run wrote (``RUN_FILES``, its trackers' tables, ``MANIFEST``)."""
    found = [out / name for name in RUN_FILES if (out / name).exists()]
    if (out / "sweep.json").exists():  # a sweep's own folders and figure (a plain run's runs/ is not its)
        found += [p for p in (out / "runs", out / SWEEP_FIGURE) if p.exists()]
    conf = read_config(out) or {}
    trackers = conf.get("trackers") if isinstance(conf.get("trackers"), list) else []
    for name in trackers:
        found += [p for p in (out / f"records_{name}.csv", out / f"results_{name}.csv") if p.exists()]
    for line in _manifest(out):
        p = out / line
        if p.exists() and out.resolve() in p.resolve().parents:
            found.append(p)
    if (out / MANIFEST).exists():
        found.append(out / MANIFEST)
    return found


def _manifest(out: Path) -> list[str]:
    try:
        return [line for line in (out / MANIFEST).read_text().splitlines() if line.strip()]
    except OSError:
        return []


def foreign_files(out: str | Path, paths: Iterable[str | Path]) -> list[Path]:
    """Those of ``paths`` (inside ``out``) that exist and are not in the run's ``MANIFEST``: files
    trackagent did not write, which it must not replace."""
    out = Path(out)
    known = set(_manifest(out))
    return [Path(p) for p in paths
            if Path(p).exists() and str(Path(p).resolve().relative_to(out.resolve())) not in known]


def note_files(out: str | Path, paths: Iterable[str | Path]) -> None:
    """Add ``paths`` (inside ``out``) to the run's ``MANIFEST``: ``--overwrite`` removes them with the run."""
    out = Path(out)
    known = set(_manifest(out))
    new = [str(Path(p).resolve().relative_to(out.resolve())) for p in paths]
    with open(out / MANIFEST, "a") as f:
        for rel in new:
            if rel not in known:
                f.write(rel + "\n")
                known.add(rel)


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
    check_lock(out, option)
    if overwrite and resume:
        raise OutputError("--overwrite and --resume exclude each other; pick one")
    if resume:
        conf = read_config(out)
        if conf is None:
            raise OutputError(f"--resume: {out} holds no run to resume (no readable config.json); drop --resume")
        return conf
    if out.is_dir() and _own_files(out) and not overwrite and not _failed_before_tracking(out):
        conf = read_config(out) or {}
        raise OutputError(f"{out} already holds a run (status {conf.get('status', 'unknown')}); pass "
                          "--overwrite to replace it, " + ("--resume to continue it, " if resumable else "")
                          + "or another --out")
    return None


def _failed_before_tracking(out: Path) -> bool:
    """Whether ``out`` holds only a run that failed before it recorded a frame (a refused input):
    nothing to keep, so a retry may replace it without ``--overwrite``."""
    conf = read_config(out) or {}
    if conf.get("status") != "failed":
        return False
    tables = [out / "records.csv", *out.glob("records_*.csv"), out / "jobs"]
    for t in tables:
        if t.is_dir() and any(t.iterdir()):
            return False
        if t.is_file():
            with open(t) as f:
                if sum(1 for _ in zip(range(2), f)) > 1:  # a header and a row
                    return False
    return True


def _proc_start(pid: int) -> str | None:
    """The start time of process ``pid`` (Linux /proc, clock ticks since boot), None when unknown;
    ``"zombie"`` for a process that ended but was not reaped yet."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except (OSError, IndexError):
        return None
    return "zombie" if fields[0] in ("Z", "X") else fields[19]


def _alive(owner: dict) -> bool:
    """Whether the process that wrote a lock still runs (the same pid and start time)."""
    try:
        pid = int(owner["pid"])
        os.kill(pid, 0)
    except (KeyError, TypeError, ValueError, ProcessLookupError):
        return False
    except PermissionError:  # another user's process
        return True
    start = _proc_start(pid)
    if start == "zombie":
        return False
    return start is None or owner.get("start") in (None, start)


def _read_lock(path: Path) -> dict | None:
    try:
        owner = json.loads(path.read_text())
        return owner if isinstance(owner, dict) else {}
    except FileNotFoundError:
        return None
    except (OSError, ValueError):
        return {}  # unreadable: nobody can be named as its owner, so it is stale


def _busy(out: Path, owner: dict, option: str) -> OutputError:
    return OutputError(f"{option} {out} is in use by another run (pid {owner.get('pid')}); wait for it to end, "
                       f"stop it, or choose another {option}")


def check_lock(out: str | Path, option: str = "--out") -> None:
    """OutputError when another live process holds the run lock of ``out`` (before any work)."""
    owner = _read_lock(Path(out) / LOCK_FILE)
    if owner and owner.get("pid") != os.getpid() and _alive(owner):
        raise _busy(Path(out), owner, option)


class RunLock:
    """One run per output folder: ``out/.trackagent.lock`` holds the owner's pid (and its start
    time) while the run writes there. A lock whose process has ended (killed, crashed) is stale
    and taken over; a live owner's makes ``acquire`` raise OutputError naming its pid.
    ``release`` removes the lock, and ``out`` again when the lock created it and it stayed empty.
    Use as a context manager."""

    def __init__(self, out: str | Path, option: str = "--out"):
        self.out, self.option = Path(out), option
        self.path = self.out / LOCK_FILE
        self._created = False
        self._held = False

    def acquire(self) -> "RunLock":
        self._created = not self.out.exists()
        self.out.mkdir(parents=True, exist_ok=True)
        me = {"pid": os.getpid(), "start": _proc_start(os.getpid())}
        tmp = self.out / f"{LOCK_FILE}.{os.getpid()}"
        tmp.write_text(json.dumps(me))
        try:
            for _ in range(5):
                try:
                    os.link(tmp, self.path)  # atomic, and the lock is whole once it exists
                    self._held = True
                    return self
                except FileExistsError:
                    pass
                owner = _read_lock(self.path)
                if owner is None:  # released meanwhile: try again
                    continue
                if owner.get("pid") != os.getpid() and _alive(owner):
                    raise _busy(self.out, owner, self.option)
                os.replace(tmp, self.path)  # stale: take it over, then make sure no one else did too
                if _read_lock(self.path) == me:
                    self._held = True
                    return self
                tmp.write_text(json.dumps(me))
            owner = _read_lock(self.path) or {}
            raise _busy(self.out, owner, self.option)
        except BaseException:
            tmp.unlink(missing_ok=True)
            self._cleanup_dir()
            raise
        finally:
            tmp.unlink(missing_ok=True)

    def release(self) -> None:
        if self._held:
            owner = _read_lock(self.path)
            if owner is not None and owner.get("pid") == os.getpid():
                self.path.unlink(missing_ok=True)
            self._held = False
        self._cleanup_dir()

    def _cleanup_dir(self) -> None:
        if self._created:
            with contextlib.suppress(OSError):
                self.out.rmdir()  # only when empty
            self._created = False

    def __enter__(self) -> "RunLock":
        return self.acquire()

    def __exit__(self, *exc) -> None:
        self.release()


def clear_run_dir(out: str | Path) -> Path:
    """Remove an earlier run's files from ``out`` (``_own_files``: never a user's own); create ``out``."""
    out = Path(out)
    if out.is_dir():
        parents: set[Path] = set()
        for p in _own_files(out):
            if p.is_dir():
                shutil.rmtree(p)
            elif p.exists():
                p.unlink()
                parents.update(q for q in p.parents if out.resolve() in q.resolve().parents)
        for d in sorted(parents, key=lambda q: len(q.parts), reverse=True):  # folders its files left empty
            with contextlib.suppress(OSError):
                d.rmdir()
    out.mkdir(parents=True, exist_ok=True)
    return out


def prepare_run_dir(out: str | Path, overwrite: bool = False, resume: bool = False,
                    option: str = "--out", resumable: bool = True) -> dict | None:
    """``check_run_dir``, then ``clear_run_dir`` unless resuming. Call it holding the ``RunLock``
    (the CLI checks once before loading and again here: a run that finished into ``out``
    meanwhile is refused, not replaced)."""
    conf = check_run_dir(out, overwrite, resume, option, resumable)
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
        with contextlib.suppress(OSError):  # a full disk may refuse config.json too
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
        """Append ``rows`` (one frame's) whole or not at all: a failed write (a full disk) cuts
        the file back to the frames before it, closes it and raises."""
        buf = io.StringIO()
        w = csv.writer(buf)
        for r in rows:
            w.writerow(record_cells(r))
        size = os.fstat(self._f.fileno()).st_size  # everything before is flushed
        try:
            self._f.write(buf.getvalue())
            self._f.flush()
        except OSError:
            f, self._f = self._f, None
            with contextlib.suppress(OSError):
                f.close()  # its buffer fails to flush again, but the file is closed
            with contextlib.suppress(OSError):
                os.truncate(self.path, size)
            raise

    def end_sequence(self) -> None:
        self.close()

    def close(self) -> None:
        if self._f is not None:
            self._f.close()
            self._f = None
