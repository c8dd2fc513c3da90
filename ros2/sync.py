"""What the node does between the camera's topics and the tracker, without ROS: the newest
depth frame waits in a one-place slot (a frame not yet taken is replaced, and counted as
dropped: the tracker always works on the newest frame, never on a queue), and CameraInfo
messages are matched to a depth image by stamp (the approximate-time pairing of
``message_filters``, for two topics)."""

from __future__ import annotations

import threading
import time
from collections import deque
from typing import Any

__all__ = ["LatestSlot", "InfoMatcher"]


class LatestSlot:
    """A one-place mailbox: ``put`` replaces what is waiting (``dropped`` counts those), ``take``
    waits for the next item."""

    def __init__(self):
        self._cond = threading.Condition()
        self._item: Any = None
        self._full = False
        self.received = 0
        self.dropped = 0

    def put(self, item: Any) -> None:
        with self._cond:
            self.received += 1
            if self._full:
                self.dropped += 1
            self._item, self._full = item, True
            self._cond.notify()

    def take(self, timeout: float | None = None) -> Any | None:
        """The waiting item (None after ``timeout`` seconds with nothing)."""
        with self._cond:
            if not self._full and not self._cond.wait_for(lambda: self._full, timeout):
                return None
            item, self._item, self._full = self._item, None, False
            return item


class InfoMatcher:
    """The last ``keep`` CameraInfo messages by stamp; ``match(stamp)`` the one nearest in stamp
    within ``slop`` seconds (cameras publish both with one stamp; ``slop`` allows for drivers
    that do not)."""

    def __init__(self, slop: float = 0.02, keep: int = 30):
        if not slop >= 0:
            raise ValueError(f"slop must be >= 0 seconds, got {slop}")
        self.slop = float(slop)
        self._infos: deque = deque(maxlen=keep)
        self._cond = threading.Condition()

    def add(self, stamp: float, info: Any) -> None:
        with self._cond:
            self._infos.append((float(stamp), info))
            self._cond.notify_all()

    def _nearest(self, stamp: float):
        best = min(self._infos, key=lambda si: abs(si[0] - stamp), default=None)
        return best[1] if best is not None and abs(best[0] - stamp) <= self.slop else None

    def match(self, stamp: float, wait: float = 0.0) -> Any | None:
        """The matching CameraInfo, waiting up to ``wait`` seconds for it to arrive (it may come
        just after its image); None when there is none."""
        deadline = time.monotonic() + wait
        with self._cond:
            while True:
                found = self._nearest(stamp)
                left = deadline - time.monotonic()
                if found is not None or left <= 0:
                    return found
                self._cond.wait(left)
