"""Shared CLI pieces: the error console, the known-error wrapper (exit codes), progress bars,
the thread option, the test interrupt hook."""

from __future__ import annotations

import functools
import os
import signal
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Optional

import typer

# rich (~0.5 s to import on a busy machine), the library and its numpy / torch are imported
# where they are first needed, not here: `--version`, `--help` and a usage error stay instant
# (tests/test_startup.py).


class _LazyConsole:
    """The stderr console (rich), made on the first attribute use."""

    _console = None

    def get(self):
        """The rich ``Console`` itself."""
        if _LazyConsole._console is None:
            from rich.console import Console

            _LazyConsole._console = Console(stderr=True, emoji=False)
        return _LazyConsole._console

    def __getattr__(self, name: str):
        return getattr(self.get(), name)


console = _LazyConsole()
"""Where the CLI's messages go (stderr; rich imported on first use)."""

EXIT_ERROR = 1
"""Bad input: one red line naming the file / option and the fix."""
EXIT_USAGE = 2
"""A malformed option value (typer / click usage error)."""
EXIT_INTERRUPTED = 130
"""Ctrl-C (128 + SIGINT); after SIGTERM 143 (``trackagent.cli.signals.exit_code``)."""
EXIT_STDOUT_CLOSED = 128 + signal.SIGPIPE
"""The reader of stdout went away (``--jsonl | head -1``): 128 + SIGPIPE, what a shell reports
for a process that SIGPIPE ended; the run stopped early (``status`` interrupted)."""
EXIT_NOTHING_TRACKED = 3
"""The run finished but tracked nothing (``trackagent.score.health``: no object-frame updated, or
no update moved a pose): its table shows only the initial and reinit poses. ``--force`` exits 0."""


def force_option(what: str):
    """The ``--force`` option: go on past a plausibility check (``what`` it accepts)."""
    return typer.Option(False, "--force", help=f"Go on past a plausibility check: {what}.")


def report_health(rows_by_tracker: dict) -> list[str]:
    """Print each tracker's health line (``trackagent.score.health``) and, where one tracked
    nothing, a red warning; returns those problems (for ``exit_if_nothing_tracked``)."""
    from trackagent.score.health import health

    bad = []
    for name, rows in rows_by_tracker.items():
        h = health(rows)
        prefix = f"{name}: " if len(rows_by_tracker) > 1 else ""
        console.print(prefix + h.line(), highlight=False, soft_wrap=True)
        bad += [f"{name}: {p}" for p in h.problems()]
    for p in bad:
        console.print(f"[bold red]warning:[/] {p}", highlight=False, soft_wrap=True)
    return bad


def exit_if_nothing_tracked(problems: list[str], force: bool) -> None:
    """Exit ``EXIT_NOTHING_TRACKED`` when ``report_health`` found problems, unless ``force``."""
    if problems and not force:
        console.print(f"exit {EXIT_NOTHING_TRACKED}: the run tracked nothing (--force accepts it)", highlight=False)
        raise typer.Exit(EXIT_NOTHING_TRACKED)


def threads_option(default: int | None = None):
    """The ``--threads N`` option (torch CPU threads; see ``trackagent.runtime.DEFAULT_THREADS``)."""
    from trackagent.runtime import DEFAULT_THREADS, MAX_THREADS

    return typer.Option(default or DEFAULT_THREADS, "--threads", min=1, max=MAX_THREADS, metavar="N",
                        help="Torch CPU threads (default 1: as fast idle, and several times faster than 2 "
                             "when another job shares the cores).")


def device_callback(value: str) -> str:
    """The ``--device`` option's check (``trackagent.runtime.check_device``) as a usage error."""
    from trackagent.runtime import DeviceError, check_device

    try:
        return check_device(value)
    except DeviceError as exc:
        raise typer.BadParameter(str(exc)) from None


def device_option(default: str = "cpu", help: str = "Torch device of the network."):
    """The ``--device cpu|cuda[:N]`` option, checked while the options are parsed (a usage
    error for a malformed device or one this machine lacks; torch is imported only for cuda)."""
    return typer.Option(default, "--device", metavar="cpu|cuda[:N]", callback=device_callback, help=help)


LOOPBACK = "127.0.0.1"
"""Where the web viewer listens unless ``--bind`` says otherwise."""


def bind_option():
    """The ``--bind ADDR`` option of the web viewer (None: not given, ``LOOPBACK``; a command
    refuses it where nothing is served)."""
    return typer.Option(None, "--bind", metavar="ADDR",
                        help=f"Address the web viewer listens on (default {LOOPBACK}; 0.0.0.0 exposes it to the network).")


def refuse_unused(given: dict[str, bool], needs: str) -> None:
    """A usage error for the first option of ``given`` (flag -> whether the user gave it) that
    has no effect without ``needs`` (e.g. ``--viz``): an option that does nothing is refused,
    not ignored."""
    for flag, was_given in given.items():
        if was_given:
            raise typer.BadParameter(f"has no effect without {needs}; give {needs} too, or leave it out",
                                     param_hint=flag)


def serve_config(bind: str | None, check: bool = True):
    """The web viewer's ``ServeConfig`` for ``--bind`` (None: ``LOOPBACK``; ports from
    $TRACKAGENT_WEB_PORT / $TRACKAGENT_GRPC_PORT): a warning line for an address other than
    loopback; with ``check`` the address and both ports are checked now, before any work
    (ViewerError)."""
    from trackagent.viewers.serve import ServeConfig, check_serve, is_loopback

    bind = bind or LOOPBACK
    cfg = ServeConfig.from_env(bind)
    if not is_loopback(bind):
        console.print(f"[yellow]warning:[/] the web viewer will listen on {bind}: anyone who can reach this "
                      "machine can watch it", highlight=False)
    if check:
        check_serve(cfg)
    return cfg


def warn_oversubscribed(threads: int, workers: int = 1, flag: str = "--workers") -> None:
    """One ``warning:`` line on stderr when ``workers`` x ``threads`` exceed the CPU cores this
    process may use (``os.sched_getaffinity``); the command goes on (``eval`` refuses instead)."""
    from trackagent.runtime import oversubscription

    message = oversubscription(workers, threads, flag=flag)
    if message:
        console.print(f"warning: {message} (threads beyond the cores only compete for them)",
                      markup=False, highlight=False, soft_wrap=True)


def error_line(message: str) -> None:
    """Print one red error line (no rich markup or emoji read from the message)."""
    from rich.markup import escape

    console.print(f"[bold red]error:[/] {escape(str(message))}", highlight=False, soft_wrap=True)


def known_errors() -> tuple[type[BaseException], ...]:
    """Library errors whose message is already one line naming the file and the fix."""
    from trackagent.viewers.serve import ViewerError

    from trackagent.agent.checkpoint import CheckpointError
    from trackagent.data.bop import BopError
    from trackagent.data.objects import ObjectLoadError
    from trackagent.data.sources import SourceError
    from trackagent.errors import EvalError
    from trackagent.eval.executors import ExecutorError
    from trackagent.eval.jobs import JobsFailed
    from trackagent.eval.sweep import SweepError
    from trackagent.run.rundir import OutputError
    from trackagent.runtime import DeviceError, ThreadsError
    from trackagent.score.records import RunError
    from trackagent.train import TrainError

    errors: list[type[BaseException]] = [BopError, EvalError, ObjectLoadError, RunError, SweepError,
                                         CheckpointError, TrainError, ExecutorError, JobsFailed, SourceError,
                                         OutputError, ThreadsError, DeviceError, ViewerError]
    try:
        from trackagent.render import EGLUnavailableError

        errors.append(EGLUnavailableError)
    except ImportError:
        pass
    try:
        from trackagent.data.datasets import DatasetError

        errors.append(DatasetError)
    except ImportError:
        pass
    return tuple(errors)


def os_error_line(exc: OSError) -> str:
    """One line for an error of the file system (a full disk, a read-only or missing folder)."""
    import errno

    where = f" ({exc.filename})" if exc.filename else ""
    if exc.errno in (errno.ENOSPC, errno.EDQUOT):
        return (f"{exc.strerror}{where}: free some space and run again; the run directory's status says failed, "
                "and `--resume` continues a dataset run after its last whole frame")
    return f"{exc.strerror or exc}{where}" if exc.strerror else str(exc)


def friendly(fn):
    """Turn the library's known errors into one red line and exit code 1, Ctrl-C into one
    line and exit code 130 (143 after SIGTERM); usage errors pass to typer (exit code 2). The
    library's error classes are imported only once an exception needs them."""
    from trackagent.cli.signals import exit_code

    @functools.wraps(fn)
    def wrapper(*args, **kwargs):
        try:
            return fn(*args, **kwargs)
        except (typer.Exit, typer.Abort, typer.BadParameter):
            raise
        except KeyboardInterrupt:  # before known_errors(): its imports (torch) would delay a Ctrl-C
            console.print("interrupted", highlight=False)
            raise typer.Exit(exit_code())
        except Exception as exc:
            from trackagent.errors import EvalError  # the usual one: no need for the others' imports

            if not isinstance(exc, EvalError):
                from trackagent.run.rundir import RunInterrupted

                if isinstance(exc, RunInterrupted):
                    console.print(str(exc), highlight=False, soft_wrap=True, markup=False)
                    raise typer.Exit(exit_code())
                if isinstance(exc, OSError) and not isinstance(exc, known_errors()):
                    error_line(os_error_line(exc))
                    raise typer.Exit(EXIT_ERROR)
                if not isinstance(exc, known_errors()):
                    raise
            error_line(str(exc))
            raise typer.Exit(EXIT_ERROR)

    return wrapper


INTERRUPT_ENV = "TRACKAGENT_INTERRUPT_AT"
"""Tests only: ``KIND:N`` stops a command exactly as a Ctrl-C would once N units of KIND are
done, so a test knows where the run stopped. KIND is ``frame`` (tracked frames of ``track``),
``job`` (finished jobs of ``eval``) or ``render`` (rendered frames of a dataset generation).
``KIND:N:wait`` instead prints ``waiting for a signal after KIND N`` on stderr and waits (at
most 10 minutes) for a real signal, which then lands at that known point."""

INTERRUPT_KINDS = ("frame", "job", "render")


def interrupt_hook(kind: str) -> Callable[[int], None]:
    """``check(done)``, called by a command after each unit of ``kind``: raises
    KeyboardInterrupt (or waits for a signal) at the point ``TRACKAGENT_INTERRUPT_AT`` names;
    does nothing when the variable is unset or names another kind."""
    spec = os.environ.get(INTERRUPT_ENV, "")
    parts = spec.split(":")
    if len(parts) not in (2, 3) or parts[0] not in INTERRUPT_KINDS or not parts[1].isdigit() \
            or parts[2:] not in ([], ["wait"]):
        if spec:
            raise typer.BadParameter(f"{INTERRUPT_ENV}={spec!r}: use KIND:N or KIND:N:wait, KIND one of "
                                     f"{', '.join(INTERRUPT_KINDS)}")
        return lambda done: None
    if parts[0] != kind:
        return lambda done: None
    at, wait = int(parts[1]), parts[2:] == ["wait"]
    fired = []

    def check(done: int) -> None:
        if done < at or fired:
            return
        fired.append(done)
        if not wait:
            raise KeyboardInterrupt
        import time

        sys.stderr.write(f"waiting for a signal after {kind} {at}\n")
        sys.stderr.flush()
        # Short sleeps, not one long one: a process-directed signal may be delivered to another
        # thread (open3d's, torch's), which does not interrupt the main thread's sleep; Python
        # runs the handler (SIGINT: KeyboardInterrupt) at the next check, within 0.05 s.
        deadline = time.monotonic() + 600
        while time.monotonic() < deadline:
            time.sleep(0.05)
        raise RuntimeError(f"{INTERRUPT_ENV}={spec}: no signal came in 600 s")

    return check


def progress_bar(con=None):
    """A rich progress bar (frames done / total, elapsed, remaining) on ``con`` (a rich
    Console; default: ``console``)."""
    from rich.progress import (
        BarColumn,
        MofNCompleteColumn,
        Progress,
        TextColumn,
        TimeElapsedColumn,
        TimeRemainingColumn,
    )

    con = console.get() if con is None or isinstance(con, _LazyConsole) else con
    return Progress(TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(),
                    TimeElapsedColumn(), TimeRemainingColumn(), console=con, transient=False)


def check_trackers(names, hint: str) -> None:
    """A usage error unless every name is a tracker (before anything is loaded)."""
    from trackagent.errors import EvalError
    from trackagent.run.config import check_tracker

    try:
        for name in names:
            check_tracker(name)
    except EvalError as exc:
        raise typer.BadParameter(str(exc), param_hint=hint) from None


def viz_serve_config(viz: bool, bind: str):
    """The viewer's ServeConfig, checked before any work (None without --viz; with a display
    the native viewer is spawned, so the ports are not checked)."""
    if not viz:
        return None
    return serve_config(bind, check=not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")))


def make_viz_tracer(viz: bool, save: Optional[Path], name: str, level: str = "frame", serve_cfg=None):
    """The Rerun tracer of ``--viz`` / ``--save FILE`` (None without either); prints the web viewer's URL."""
    if not viz and save is None:
        return None
    from trackagent.viewers.rerun_tracer import RerunTracer

    if save is not None:
        save.parent.mkdir(parents=True, exist_ok=True)
    tracer = RerunTracer(name, save=save, viz=viz, level=level, serve=serve_cfg)
    if tracer.url:
        console.print(f"Rerun web viewer (live): [bold]{tracer.url}[/]", highlight=False)
    return tracer


def check_detector_use(detector, policy) -> None:
    """``--detector`` with a reinit policy that reads no loss detector is a usage error, not ignored."""
    if detector is not None and not policy.uses_detector:
        raise typer.BadParameter(f"is read by --reinit learned[...]; --reinit {policy} reads no loss detector",
                                 param_hint="--detector")


def check_checkpoint_taker(tracker: str, checkpoint) -> None:
    """``--checkpoint`` with a tracker that reads none (ICP) is a usage error, not ignored."""
    from trackagent.run.config import AGENT_TRACKERS, GN_TRACKERS

    if checkpoint is not None and tracker not in AGENT_TRACKERS and tracker not in GN_TRACKERS:
        raise typer.BadParameter(f"tracker {tracker} takes no checkpoint (agent trackers and gn do)",
                                 param_hint="--checkpoint")
