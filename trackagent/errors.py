"""Errors shared by the layers: one line naming the problem and the fix (the CLI prints it)."""

from __future__ import annotations

import logging

log = logging.getLogger("trackagent")


class EvalError(RuntimeError):
    """Bad evaluation input (unknown sequence, object, tracker ...); message names the fix."""
