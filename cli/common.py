"""Shared CLI pieces: the error console, the known-error wrapper, progress bars."""

from __future__ import annotations

import functools

import typer
from rich.console import Console
from rich.markup import escape
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn

console = Console(stderr=True)


def known_errors() -> tuple[type[BaseException], ...]:
    """Library errors whose message is already one line naming the file and the fix."""
    from trackagent.bop import BopError
    from trackagent.evaluate import EvalError
    from trackagent.objects import ObjectLoadError
    from trackagent.runs import RunError

    from trackagent.sweep import SweepError

    from trackagent.agent.checkpoint import CheckpointError
    from trackagent.executors import ExecutorError
    from trackagent.jobs import JobsFailed
    from trackagent.train import TrainError
    from trackagent.sources import SourceError

    errors: list[type[BaseException]] = [BopError, EvalError, ObjectLoadError, RunError, SweepError,
                                         CheckpointError, TrainError, SourceError, ExecutorError, JobsFailed]
    try:
        from trackagent.render import EGLUnavailableError

        errors.append(EGLUnavailableError)
    except ImportError:
        pass
    try:
        from trackagent.datasets import DatasetError

        errors.append(DatasetError)
    except ImportError:
        pass
    return tuple(errors)


def print_error(exc: BaseException) -> None:
    """The one red error line of a known error."""
    console.print(f"[bold red]error:[/] {escape(str(exc))}", highlight=False, soft_wrap=True)


def friendly(fn):
    """Turn the library's known errors into one red line and exit code 1."""

    @functools.wraps(fn)
    def wrapper(*args, **kwargs):
        try:
            return fn(*args, **kwargs)
        except (typer.Exit, KeyboardInterrupt):
            raise  # before known_errors(): its imports (torch) would delay a Ctrl-C by seconds
        except known_errors() as exc:
            print_error(exc)
            raise typer.Exit(1)

    return wrapper


def progress_bar(con: Console | None = None) -> Progress:
    """A rich progress bar (frames done / total, elapsed, remaining)."""
    return Progress(TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(),
                    TimeElapsedColumn(), TimeRemainingColumn(), console=con or console,
                    transient=False)
