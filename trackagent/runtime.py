"""Process-wide runtime settings and provenance: CPU threads, package version, git revision,
checkpoint hashes — what a run directory records so it can be reproduced."""

from __future__ import annotations

import functools
import hashlib
import os
import platform
import re
import subprocess
import sys
from pathlib import Path

from trackagent import __version__

__all__ = ["DEFAULT_THREADS", "set_threads", "usable_cores", "oversubscription", "check_parallelism",
           "package_version", "git_revision", "file_sha256", "provenance", "ThreadsError", "interruptible", "interrupted",
           "MAX_THREADS", "DeviceError", "check_device", "check_seed"]

DEFAULT_THREADS = 1
"""Torch CPU threads unless ``--threads`` says otherwise. Measured on the 2-core development
machine (README, "Threads"): with another job running, 2 threads were 8x slower than 1
(torch's threads spin against the other job); idle, 2 threads saved at most ~6 %."""


MAX_THREADS = 1024
"""The most ``--threads`` taken: more than the cores of any machine this runs on (threads
beyond the cores only compete for them), and far below where OpenMP's per-thread stacks
exhaust the memory (``OMP_NUM_THREADS=1000000`` fails inside torch's import)."""


class ThreadsError(ValueError):
    """More threads x workers than CPU cores; the message names the fix."""


def check_seed(seed) -> int:
    """``seed`` when it is an integer >= 0 (numpy's generators take no negative seed); a
    ValueError naming it otherwise."""
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise ValueError(f"seed must be an integer >= 0, got {seed!r}")
    return seed


class DeviceError(ValueError):
    """A torch device that is malformed or not on this machine; the message names the fix."""


_DEVICE = re.compile(r"(cpu|cuda)(?::(\d+))?")


def check_device(device: str) -> str:
    """``device`` when it names a torch device this machine has: ``cpu``, ``cuda`` or
    ``cuda:N`` (N below the visible GPUs); DeviceError otherwise, before any work (torch
    itself fails later with an AssertionError or falls back silently)."""
    m = _DEVICE.fullmatch(str(device))
    if m is None or (m[1] == "cpu" and m[2] is not None):
        raise DeviceError(f"device {device!r}: use cpu, cuda or cuda:N")
    if m[1] == "cuda":
        import torch  # local: only for a GPU device

        n = torch.cuda.device_count() if torch.cuda.is_available() else 0
        if n == 0:
            raise DeviceError(f"device {device}: torch {torch.__version__} sees no CUDA device on this machine "
                              "(a CPU build, or no GPU); use cpu")
        if m[2] is not None and int(m[2]) >= n:
            raise DeviceError(f"device {device}: torch sees {n} CUDA device(s) (cuda:0..cuda:{n - 1})")
    return str(device)


def set_threads(n: int) -> None:
    """Use ``n`` CPU threads for torch in this process, and for child processes (which read
    ``OMP_NUM_THREADS`` / ``MKL_NUM_THREADS`` when they import torch)."""
    if not 1 <= n <= MAX_THREADS:
        raise ThreadsError(f"threads must be 1..{MAX_THREADS}, got {n}")
    os.environ["OMP_NUM_THREADS"] = os.environ["MKL_NUM_THREADS"] = str(n)
    import torch  # local: torch (~1 s to import) only where tensors are needed

    torch.set_num_threads(n)


def usable_cores() -> int:
    """The CPU cores this process may run on: its affinity mask (``taskset``, a cgroup cpuset,
    a scheduler's allocation), which can be fewer than the machine's ``os.cpu_count()``."""
    try:
        return len(os.sched_getaffinity(0)) or 1
    except AttributeError:  # no sched_getaffinity (macOS)
        return os.cpu_count() or 1


def oversubscription(workers: int, threads: int, cores: int | None = None,
                     flag: str = "--workers") -> str | None:
    """One line saying that ``workers`` processes x ``threads`` threads exceed the usable CPU
    cores (they would only fight each other), with a setting that fits; None when they fit."""
    cores = cores or usable_cores()
    if workers * threads <= cores:
        return None
    fit = f"--threads {cores // workers}" if workers <= cores else f"{flag} {cores} --threads 1"
    if workers == 1:
        return f"--threads {threads} exceeds the {cores} CPU cores this process may use: use {fit} or fewer"
    return (f"{flag} {workers} x --threads {threads} = {workers * threads} threads exceeds the {cores} CPU "
            f"cores this process may use: lower one of them (e.g. {fit})")


def check_parallelism(workers: int, threads: int, cores: int | None = None) -> None:
    """Refuse ``workers * threads`` above the usable CPU cores (they would only fight each other)."""
    message = oversubscription(workers, threads, cores)
    if message:
        raise ThreadsError(message)


def package_version() -> str:
    """The ``trackagent`` version (``trackagent.__version__``, equal to pyproject.toml's: no
    ``importlib.metadata`` scan of the installed distributions)."""
    return __version__


def git_revision() -> str:
    """The source tree's commit, ``+dirty`` when it has uncommitted changes to tracked files
    (``unknown`` outside a git checkout)."""
    here = Path(__file__).resolve().parent
    try:
        rev = subprocess.run(["git", "rev-parse", "HEAD"], capture_output=True, text=True, cwd=here,
                             timeout=5).stdout.strip()
        if not rev:
            return "unknown"
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], capture_output=True,
                               text=True, cwd=here, timeout=5).stdout.strip()
        return rev + ("+dirty" if dirty else "")
    except (OSError, subprocess.SubprocessError):
        return "unknown"


def file_sha256(path: str | Path) -> str:
    """Hex SHA-256 of a file's bytes."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def provenance(argv: list[str] | None = None) -> dict:
    """Who made a run: package version, git revision, command line, Python / torch versions,
    torch threads."""

    import torch  # local: torch (~1 s to import) only where tensors are needed

    return {"version": package_version(), "git_revision": git_revision(),
            "command": list(sys.argv if argv is None else argv),
            "python": platform.python_version(), "torch": torch.__version__,
            "threads": torch.get_num_threads()}


def interruptible(fn):
    """``fn`` (a compiled numba function) with a Ctrl-C or SIGTERM that lands during the call
    raised as the ``KeyboardInterrupt`` it is: when the signal's handler runs while numba's
    dispatcher is inside the call (e.g. in ``_numba_unpickle``, which compiled code calls back),
    CPython reports "returned a result with an exception set", a chain of ``SystemError`` s caused
    by that ``KeyboardInterrupt`` (seen in the ``icp`` tracker's SIGINT and SIGTERM tests), and
    the CLI's interrupt handling would treat it as a crash."""

    @functools.wraps(fn)
    def call(*args, **kwargs):
        try:
            return fn(*args, **kwargs)
        except SystemError as exc:
            if interrupted(exc):
                raise KeyboardInterrupt from None
            raise

    return call


def interrupted(exc: BaseException) -> bool:
    """Whether ``exc`` is a ``SystemError`` whose chain of causes holds a ``KeyboardInterrupt``
    (see ``interruptible``)."""
    seen = 0
    while isinstance(exc, SystemError) and seen < 16:
        exc, seen = exc.__cause__, seen + 1
        if isinstance(exc, KeyboardInterrupt):
            return True
    return False
