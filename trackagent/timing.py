"""Named wall-time sections for the runtime profile (``trackagent bench --profile``).

Core code marks its stages with ``with section("gauss_newton"):``; while no ``Sections``
recorder is active (the default) that is one global lookup and a shared no-op context, so the
marks stay in the hot loops. ``record()`` activates a recorder for a block: sections nest, and
each is recorded under its path (``update/network/gauss_newton``) with its *self* time (its
children's time excluded), so the times of one frame add up to the frame's wall time. The
recorder returns numbers; it never prints.
"""

from __future__ import annotations

import time
from collections import defaultdict
from contextlib import contextmanager
from typing import Iterator

__all__ = ["Sections", "section", "record", "active"]


class Sections:
    """Self time (ms) and call count per section path, accumulated while active."""

    def __init__(self):
        self.ms: dict[str, float] = defaultdict(float)
        self.calls: dict[str, int] = defaultdict(int)
        self._stack: list[list] = []  # [path, start, children's time]

    def reset(self) -> None:
        self.ms.clear()
        self.calls.clear()

    def snapshot(self) -> dict[str, float]:
        """{path: self ms} so far."""
        return dict(self.ms)


_ACTIVE: Sections | None = None


class _Section:
    __slots__ = ("rec", "name")

    def __init__(self, rec: Sections, name: str):
        self.rec, self.name = rec, name

    def __enter__(self):
        st = self.rec._stack
        path = st[-1][0] + "/" + self.name if st else self.name
        st.append([path, time.perf_counter(), 0.0])

    def __exit__(self, *exc):
        path, t0, child = self.rec._stack.pop()
        dt = time.perf_counter() - t0
        self.rec.ms[path] += (dt - child) * 1000.0
        self.rec.calls[path] += 1
        if self.rec._stack:
            self.rec._stack[-1][2] += dt
        return False


class _Null:
    __slots__ = ()

    def __enter__(self):
        return None

    def __exit__(self, *exc):
        return False


_NULL = _Null()


def section(name: str):
    """A context that times its block as ``name`` under the enclosing section, while a
    recorder is active; a no-op otherwise."""
    rec = _ACTIVE
    return _NULL if rec is None else _Section(rec, name)


def active() -> Sections | None:
    """The active recorder, or None."""
    return _ACTIVE


@contextmanager
def record(rec: Sections | None = None) -> Iterator[Sections]:
    """Activate ``rec`` (a new ``Sections`` by default) for the block; the previous one is
    restored after."""
    global _ACTIVE
    prev, _ACTIVE = _ACTIVE, (rec or Sections())
    try:
        yield _ACTIVE
    finally:
        _ACTIVE = prev
