"""Executors: where independent jobs run. The job is the unit, the executor is swappable.

``run_jobs(executor, fn, jobs, ...)`` calls ``fn(*args)`` for every ``(name, args)`` job and
hands each result to ``on_result`` in the calling process as it arrives, whatever runs the
job:

- ``serial``: this process, one job after the other (the default);
- ``processes:N``: N local worker processes (``concurrent.futures``, ``spawn``: every
  worker opens its own EGL context);
- ``ray`` / ``ray:ADDRESS``: Ray tasks on a local instance or on the cluster at ADDRESS
  (``ray:auto`` reads ``RAY_ADDRESS``); the optional extra ``pip install -e ".[cluster]"``.

A job that raises, or whose worker dies, is retried once; a job that fails twice is
reported by name in the returned ``JobFailure`` list and the other jobs' results are kept.
Results never depend on the executor: ``fn`` must be a top-level function of its arguments.
"""

from __future__ import annotations

import logging
import multiprocessing
import os
import socket
import traceback
from collections import deque
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass
from typing import Any, Callable, Sequence

__all__ = ["ExecutorError", "ExecutorSpec", "JobFailure", "parse_executor", "executor_option", "check_executor", "run_jobs",
           "EXECUTOR_HELP"]

log = logging.getLogger("trackagent")

EXECUTOR_HELP = "serial | processes:N | ray | ray:ADDRESS (e.g. ray:10.0.0.5:6379, ray:auto)"
RAY_INSTALL = 'pip install -e ".[cluster]"'


class ExecutorError(ValueError):
    """A bad or unusable executor (misspelt, Ray missing or unreachable); the message names the fix."""


@dataclass(frozen=True)
class ExecutorSpec:
    """Which executor runs the jobs."""

    kind: str = "serial"
    """``serial`` | ``processes`` | ``ray``."""
    workers: int = 1
    """Worker processes of ``processes`` (and the CPUs of a local Ray instance; 0: all cores)."""
    address: str | None = None
    """Ray cluster address (``host:port`` or ``auto``); None: start a local Ray instance."""

    @property
    def label(self) -> str:
        """The spec as written on the command line (``processes:2``, ``ray:HOST:PORT``)."""
        if self.kind == "processes":
            return f"processes:{self.workers}"
        if self.kind == "ray" and self.address:
            return f"ray:{self.address}"
        return self.kind


@dataclass(frozen=True)
class JobFailure:
    """A job that failed on every attempt."""

    name: str
    error: str
    """The last attempt's exception, one line (``Type: message``)."""
    attempts: int


def parse_executor(text: str) -> ExecutorSpec:
    """``serial`` / ``processes:N`` / ``ray`` / ``ray:ADDRESS`` -> ExecutorSpec; ExecutorError
    names the accepted forms for anything else."""
    raw = text.strip()
    kind, sep, arg = raw.partition(":")
    kind = kind.lower()
    if kind == "serial" and not sep:
        return ExecutorSpec()
    if kind == "processes":
        if not sep or not arg.isdigit() or int(arg) < 1:
            raise ExecutorError(f"bad executor {text!r}: give the number of processes, e.g. processes:2")
        return ExecutorSpec("processes", int(arg))
    if kind == "ray":
        if sep and not arg.strip():
            raise ExecutorError(f"bad executor {text!r}: use ray (a local instance) or ray:HOST:PORT")
        return ExecutorSpec("ray", 0, arg.strip() or None)
    raise ExecutorError(f"unknown executor {text!r}: use {EXECUTOR_HELP}")


def executor_option(executor: str | None, workers: int | None = None) -> ExecutorSpec:
    """The CLI's ``--executor`` / ``--workers N`` (shorthand for ``processes:N``) -> spec."""
    if executor is None:
        return ExecutorSpec("processes", workers) if workers and workers > 1 else ExecutorSpec()
    spec = parse_executor(executor)
    if workers is not None and spec != ExecutorSpec("processes", workers):
        raise ExecutorError(f"--workers {workers} is shorthand for --executor processes:{workers}; "
                            f"give one of --workers / --executor {executor}")
    return spec


def check_executor(spec: ExecutorSpec, timeout_s: float = 3.0) -> None:
    """Fail before any job starts: Ray not installed, or its address not reachable."""
    if spec.kind != "ray":
        return
    if spec.address is None and os.environ.get("RAY_ADDRESS"):
        # ray.init() without an address joins $RAY_ADDRESS, retrying without end where none answers
        raise ExecutorError(f"executor ray starts a local Ray instance, but RAY_ADDRESS is set "
                            f"({os.environ['RAY_ADDRESS']}), which Ray would join instead: use --executor ray:auto "
                            "for that cluster, or unset RAY_ADDRESS")
    try:
        # local: optional extra [cluster]
        import ray  # noqa: F401
    except ImportError:
        raise ExecutorError(f"executor {spec.label} needs Ray, which is not installed: {RAY_INSTALL} "
                            "(or use --executor processes:N)") from None
    addr = spec.address
    if addr == "auto":
        addr = os.environ.get("RAY_ADDRESS")
        if not addr:
            raise ExecutorError("executor ray:auto: RAY_ADDRESS is not set; start a cluster with "
                                "`ray start --head` and pass ray:HOST:PORT")
    if addr is None or addr.startswith(("ray://", "http://", "https://")):
        return
    host, _, port = addr.rpartition(":")
    if not host or not port.isdigit():
        raise ExecutorError(f"bad Ray address {spec.address!r}: use ray:HOST:PORT, e.g. ray:10.0.0.5:6379")
    try:
        socket.create_connection((host, int(port)), timeout=timeout_s).close()
    except OSError as exc:
        raise ExecutorError(f"cannot reach a Ray cluster at {addr} ({exc.strerror or exc}): start one there with "
                            "`ray start --head --port PORT`, check the address, or use --executor ray for a "
                            "local instance") from None


def _one_line(exc: BaseException) -> str:
    msg = str(exc).strip().splitlines()
    return f"{type(exc).__name__}: {msg[0] if msg else ''}".rstrip(": ")


Job = tuple[str, tuple]
OnResult = Callable[[int, Any], None]
Progress = Callable[[int, int], None]


def run_jobs(spec: ExecutorSpec, fn: Callable, jobs: Sequence[Job], on_result: OnResult,
             progress: Progress | None = None, retries: int = 1) -> list[JobFailure]:
    """Run ``fn(*args)`` for every ``(name, args)`` of ``jobs`` on the executor ``spec``.

    ``on_result(index, result)`` is called in this process for every finished job (in
    completion order); ``progress(done, total)`` once before the first job and after every
    job that finished or finally failed. A failed job is retried ``retries`` times; returns
    the jobs that failed every attempt. ExecutorError (before any job starts) explains an
    unusable executor.
    """
    check_executor(spec)
    total = len(jobs)
    state = _Tally(total, on_result, progress)
    if total:
        runner = {"serial": _run_serial, "processes": _run_processes, "ray": _run_ray}[spec.kind]
        runner(spec, fn, jobs, state, retries)
    return [JobFailure(jobs[i][0], err, n) for i, (err, n) in sorted(state.failed.items())]


class _Tally:
    """Bookkeeping shared by the executors: results, failures, progress."""

    def __init__(self, total: int, on_result: OnResult, progress: Progress | None):
        self.total, self.on_result, self.progress = total, on_result, progress
        self.done = 0
        self.attempts: dict[int, int] = {}
        self.failed: dict[int, tuple[str, int]] = {}
        if progress:
            progress(0, total)

    def ok(self, i: int, result) -> None:
        self.on_result(i, result)
        self._tick()

    def error(self, i: int, name: str, err: str, retries: int) -> bool:
        """Count a failed attempt; True when the job gets another one."""
        n = self.attempts[i] = self.attempts.get(i, 0) + 1
        if n <= retries:
            log.warning("job %s failed (%s); retrying", name, err)
            return True
        log.warning("job %s failed %d times (%s); giving up", name, n, err)
        self.failed[i] = (err, n)
        self._tick()
        return False

    def _tick(self) -> None:
        self.done += 1
        if self.progress:
            self.progress(self.done, self.total)


def _run_serial(spec, fn, jobs, state: _Tally, retries: int) -> None:
    for i, (name, args) in enumerate(jobs):
        while True:
            try:
                result = fn(*args)
            except Exception as exc:  # noqa: BLE001 - a job's failure is reported, not raised
                log.debug("job %s:\n%s", name, traceback.format_exc())
                if state.error(i, name, _one_line(exc), retries):
                    continue
                break
            state.ok(i, result)
            break


def _run_processes(spec, fn, jobs, state: _Tally, retries: int) -> None:
    """At most ``workers`` jobs in flight, so that when a worker dies the suspects are known:
    they are rerun one at a time (``isolate``), and only a death there counts as a failure."""

    ctx = multiprocessing.get_context("spawn")
    queue: deque[int] = deque(range(len(jobs)))
    isolate: set[int] = set()
    pool = ProcessPoolExecutor(max_workers=min(spec.workers, len(jobs)), mp_context=ctx)
    inflight: dict = {}
    try:
        while queue or inflight:
            limit = 1 if isolate else spec.workers
            while queue and len(inflight) < limit:
                i = queue.popleft()
                inflight[pool.submit(fn, *jobs[i][1])] = i
            finished, _ = wait(inflight, return_when=FIRST_COMPLETED)
            broken = False
            for fut in finished:
                i = inflight.pop(fut)
                try:
                    result = fut.result()
                except BrokenProcessPool:
                    broken = True
                    inflight[fut] = i  # a suspect, handled below
                    continue
                except Exception as exc:  # noqa: BLE001
                    isolate.discard(i)
                    if state.error(i, jobs[i][0], _one_line(exc), retries):
                        queue.appendleft(i)
                    continue
                isolate.discard(i)
                state.ok(i, result)
            if broken:
                suspects = sorted(inflight.values())
                inflight.clear()
                pool.shutdown(wait=True, cancel_futures=True)
                pool = ProcessPoolExecutor(max_workers=min(spec.workers, len(jobs)), mp_context=ctx)
                if len(suspects) == 1:  # the worker died running this job alone
                    i = suspects[0]
                    isolate.discard(i)
                    if state.error(i, jobs[i][0], "worker process died", retries):
                        queue.appendleft(i)
                else:
                    isolate.update(suspects)
                    queue.extendleft(reversed(suspects))
    except BaseException as exc:
        if not isinstance(exc, Exception):  # Ctrl-C / SIGTERM to this process only: end the running jobs now
            for proc in list((getattr(pool, "_processes", None) or {}).values()):
                proc.terminate()
        raise
    finally:
        pool.shutdown(wait=True, cancel_futures=True)


def _run_ray(spec, fn, jobs, state: _Tally, retries: int) -> None:
    """Ray retries a task whose worker died (``max_retries``) or that raised
    (``retry_exceptions``) itself; a task that fails every attempt raises on ``ray.get``."""
    import ray  # local: optional extra [cluster]

    started = not ray.is_initialized()
    if started:
        if spec.address:
            ray.init(address=spec.address, log_to_driver=False)
        else:
            ray.init(num_cpus=spec.workers or None, include_dashboard=False, log_to_driver=False)
    try:
        remote = ray.remote(num_cpus=1, max_retries=retries, retry_exceptions=True)(fn)
        refs = {remote.remote(*args): i for i, (_, args) in enumerate(jobs)}
        pending = list(refs)
        while pending:
            ready, pending = ray.wait(pending, num_returns=1)
            for ref in ready:
                i = refs[ref]
                try:
                    result = ray.get(ref)
                except Exception as exc:  # noqa: BLE001 - RayTaskError / WorkerCrashedError
                    cause = getattr(exc, "cause", None) or exc
                    state.attempts[i] = retries  # Ray made the earlier attempts
                    state.error(i, jobs[i][0], _one_line(cause), retries)
                    continue
                state.ok(i, result)
    finally:
        if started:
            ray.shutdown()
