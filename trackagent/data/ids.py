"""Sequence and id lists as the CLI and configs write them (``48``, ``seq48``, ``000048``,
``48-53,55``): standard library only, so the CLI checks them before loading anything heavy."""

from __future__ import annotations

import re

from trackagent.errors import EvalError


def parse_scene(text: str) -> int:
    """``48``, ``seq48``, ``000048`` -> 48."""
    m = re.fullmatch(r"(?:seq)?0*(\d+)", text.strip().lower())
    if not m:
        raise EvalError(f"bad sequence {text!r}: use e.g. 48, seq48 or 000048")
    return int(m.group(1))


def parse_ids(text: str) -> list[int]:
    """``48-53`` / ``1,5,7`` / ``48-50,52`` -> sorted ids; an id named twice (``1,1``, ``48-50,49``)
    is refused (EvalError), not merged: a list that repeats one was probably meant otherwise."""
    out: set[int] = set()
    for part in text.split(","):
        part = part.strip()
        if not part:
            continue
        a, sep, b = part.partition("-")
        try:
            lo = parse_scene(a)
            hi = parse_scene(b) if sep else lo
        except EvalError:
            raise EvalError(f"bad id list {text!r}: use e.g. 48-59 or 1,5,7") from None
        if hi < lo:
            raise EvalError(f"bad id range {part!r}: the end is smaller than the start")
        twice = sorted(out.intersection(range(lo, hi + 1)))
        if twice:
            raise EvalError(f"bad id list {text!r}: {', '.join(map(str, twice))} named twice; name each id once")
        out.update(range(lo, hi + 1))
    if not out:
        raise EvalError(f"empty id list {text!r}")
    return sorted(out)
