"""Thread-safe counters shared by zenoh callbacks (writers) and the status reply."""

from __future__ import annotations

import threading
from collections import Counter


class Counters:
    """A lock-guarded ``Counter``; callbacks only ever call :meth:`incr`."""

    def __init__(self):
        self._lock = threading.Lock()
        self._c: Counter[str] = Counter()

    def incr(self, key: str, n: int = 1) -> None:
        with self._lock:
            self._c[key] += n

    def get(self, key: str) -> int:
        with self._lock:
            return self._c[key]

    def snapshot(self) -> dict[str, int]:
        with self._lock:
            return dict(self._c)
