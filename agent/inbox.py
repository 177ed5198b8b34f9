"""The agent's input box: many zenoh callback threads put, one worker takes.

A bounded multi-producer, single-consumer FIFO on a ``collections.deque`` (whose
``append``/``popleft`` are atomic): a put never blocks and says whether it fitted (the
caller counts what did not); the worker takes everything queued, up to a limit, in one
call, and sleeps on an event only when the box is empty. Unlike ``queue.Queue`` there is
no lock and no condition notification per message, which is most of what a message cost
the callbacks of a busy agent.
"""

from __future__ import annotations

import threading
from collections import deque


class Inbox:
    """Bounded FIFO of ``maxsize`` items; :meth:`put` from any thread, :meth:`take`
    from one.

    The bound is exact for one producer and may be exceeded by at most one item per
    concurrent producer (the length test and the append are not one atomic step).
    """

    def __init__(self, maxsize: int):
        if not (isinstance(maxsize, int) and maxsize >= 1):
            raise ValueError(f"maxsize must be an int >= 1, got {maxsize!r}")
        self.maxsize = maxsize
        self._items: deque = deque()
        self._ready = threading.Event()
        self._sleeping = False

    def put(self, item) -> bool:
        """Queue ``item``; False (nothing queued) when the box is full."""
        items = self._items
        if len(items) >= self.maxsize:
            return False
        items.append(item)
        if self._sleeping:
            self._ready.set()
        return True

    def wake(self) -> None:
        """Make a waiting (or the next) :meth:`take` return at once."""
        self._ready.set()

    def take(self, limit: int, timeout: float) -> list:
        """Up to ``limit`` items, oldest first; waits up to ``timeout`` s when empty
        (and returns ``[]`` if nothing came, or after :meth:`wake`)."""
        items = self._items
        if not items:
            self._sleeping = True       # announced before the second look: a put in
            if not items:               # between sees it and sets the event
                self._ready.wait(timeout)
            self._sleeping = False
        self._ready.clear()             # anything put before this is taken below
        popleft = items.popleft
        return [popleft() for _ in range(min(limit, len(items)))]

    def qsize(self) -> int:
        return len(self._items)
