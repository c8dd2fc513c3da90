"""Atomic file writes (temp file + rename, so a reader never sees half a file), strict JSON, and
where the shipped files (checkpoints, loss detectors) are."""

from __future__ import annotations

import contextlib
import hashlib
import json
import math
import os
from pathlib import Path
from typing import Iterator

import numpy as np

__all__ = ["missing_file", "atomic_path", "write_text_atomic", "write_bytes_atomic", "write_json", "SHIPPED_DIRS", "shipped_path",
           "cached_arrays"]

_PACKAGE = Path(__file__).resolve().parent
SHIPPED_DIRS = (_PACKAGE / "checkpoints", _PACKAGE.parent / "data" / "checkpoints")
"""Where the shipped files are: ``trackagent/checkpoints`` in an installed wheel (package data,
from ``data/checkpoints``), ``<repo>/data/checkpoints`` in the source tree (editable)."""


def missing_file(path: str | Path) -> str | None:
    """Why ``path`` is not a readable file, in a few words ("is a directory, not a file", "not
    found"), or None when it is a file."""
    path = Path(path)
    if path.is_file():
        return None
    return "is a directory, not a file" if path.is_dir() else "not found"


def shipped_path(name: str) -> Path:
    """The shipped file ``name``, found in the installed package or in the source tree's
    ``data/checkpoints`` (the latter path when in neither)."""
    for d in SHIPPED_DIRS:
        if (d / name).is_file():
            return d / name
    return SHIPPED_DIRS[-1] / name


@contextlib.contextmanager
def atomic_path(path: str | Path) -> Iterator[Path]:
    """A temporary path beside ``path`` (same folder, same extension, so numpy and matplotlib
    keep the name) to write to; on success it is renamed over ``path`` in one step, on an
    error it is removed. Readers see the old file or the new one, never half of one."""
    path = Path(path)
    tmp = path.with_name(f"{path.name}.tmp{path.suffix}")
    try:
        yield tmp
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def write_text_atomic(path: str | Path, text: str) -> None:
    """Write UTF-8 text atomically (``atomic_path``)."""
    with atomic_path(path) as tmp:
        tmp.write_text(text, encoding="utf-8")


def write_bytes_atomic(path: str | Path, data: bytes) -> None:
    """Write bytes atomically (``atomic_path``)."""
    with atomic_path(path) as tmp:
        tmp.write_bytes(data)


def write_json(path: str | Path, obj) -> None:
    """Write strict JSON atomically (NaN / inf become null)."""
    write_text_atomic(path, json.dumps(json_finite(obj), indent=2, default=json_default, allow_nan=False))


def json_finite(o):
    """NaN / inf floats -> None (strict JSON readers reject bare NaN)."""
    if isinstance(o, float) and not math.isfinite(o):
        return None
    if isinstance(o, dict):
        return {k: json_finite(v) for k, v in o.items()}
    if isinstance(o, (list, tuple)):
        return [json_finite(v) for v in o]
    return o


def json_default(o):
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, (np.floating, np.integer, np.bool_)):
        return json_finite(o.item())
    if isinstance(o, Path):
        return str(o)
    raise TypeError(f"not JSON serialisable: {type(o)}")


def cached_arrays(folder: str | Path, key: bytes, compute) -> dict[str, np.ndarray]:
    """Arrays computed once per machine and kept in ``folder`` (named by a SHA-1 of ``key``):
    the stored ones when readable, else ``compute()`` (a dict of arrays), stored (a per-process
    temporary file renamed into place, so concurrent processes never see half a file; an
    unwritable folder only skips the storing) and returned."""
    path = Path(folder) / f"{hashlib.sha1(key).hexdigest()[:20]}.npz"
    try:
        with np.load(path) as z:
            return {k: z[k] for k in z.files}
    except (OSError, KeyError, ValueError, EOFError):
        pass  # not stored yet (or unreadable): compute
    arrays = compute()
    tmp = path.with_name(f"{path.stem}.{os.getpid()}.tmp.npz")
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        np.savez(tmp, **arrays)
        os.replace(tmp, path)
    except OSError:
        tmp.unlink(missing_ok=True)
    return arrays
