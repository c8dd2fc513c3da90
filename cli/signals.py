"""Signals for the CLI's long work: SIGTERM (a scheduler's stop) and SIGHUP (the terminal
closed) are handled like Ctrl-C, and SIGINT is honoured even when the process inherited it as
ignored (a background job of a shell script starts with SIGINT ignored, and Python keeps an
inherited SIG_IGN). An ignored SIGHUP stays ignored: ``nohup trackagent ...`` asked for that.

They raise ``KeyboardInterrupt`` in the main thread, so every command's Ctrl-C path (status
``interrupted`` in config.json, partial results kept, one line) runs unchanged; ``exit_code()``
is then 128 + the signal's number: 130 after SIGINT, 143 after SIGTERM, 129 after SIGHUP.
"""

from __future__ import annotations

import signal
import threading

__all__ = ["install", "exit_code", "INTERRUPT_CODES", "quiet_teardown"]

INTERRUPT_CODES = (128 + signal.SIGINT, 128 + signal.SIGTERM, 128 + signal.SIGHUP, 128 + signal.SIGPIPE)
"""The exit codes of an interrupted command (130, 143, 129; 141 when its stdout was closed)."""

_received: int = signal.SIGINT


def _terminate(signum, frame):
    global _received
    _received = signum
    raise KeyboardInterrupt


def install() -> None:
    """SIGINT -> ``KeyboardInterrupt`` (also when inherited as ignored), SIGTERM and SIGHUP
    (unless ignored, as under ``nohup``) -> the same, remembered for ``exit_code()``. Only from
    the main thread (elsewhere a no-op)."""
    if threading.current_thread() is not threading.main_thread():
        return
    signal.signal(signal.SIGINT, signal.default_int_handler)
    signal.signal(signal.SIGTERM, _terminate)
    if signal.getsignal(signal.SIGHUP) is not signal.SIG_IGN:
        signal.signal(signal.SIGHUP, _terminate)


def exit_code() -> int:
    """The exit code for an interrupted command: 143 once SIGTERM arrived, 129 once SIGHUP did,
    else 130 (Ctrl-C)."""
    return 128 + int(_received)


def _leave(signum, frame):
    import os
    import sys

    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
        except (OSError, ValueError):
            pass
    os._exit(128 + int(signum))


def quiet_teardown() -> None:
    """After a command's work (its outputs written and closed): a signal during the
    interpreter's teardown (atexit callbacks of torch, open3d, ...) ends the process at once with
    128 + its number, instead of a ``KeyboardInterrupt`` traceback from inside a callback.
    Only from the main thread; an ignored SIGHUP stays ignored."""
    if threading.current_thread() is not threading.main_thread():
        return
    signal.signal(signal.SIGINT, _leave)
    signal.signal(signal.SIGTERM, _leave)
    if signal.getsignal(signal.SIGHUP) is not signal.SIG_IGN:
        signal.signal(signal.SIGHUP, _leave)
