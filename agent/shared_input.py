"""Shared input subscribers: one ``<prefix>/*/joint_$*`` subscriber for every robot
under a prefix (``agent.subscribe``), on a FIFO channel the worker thread reads itself.

No Python thread takes the GIL per message (a callback subscriber's thread does, and
with a hundred robots that hand-over, not the work, is what limits the agent). Zenoh
cannot wake the worker through a channel, so an idle worker polls (``SHARED_POLL`` of
:mod:`pwmp.agent.runtime`).
"""

from __future__ import annotations

import logging
import threading
from collections.abc import Callable
from typing import Any

import zenoh

from pwmp.agent.counters import Counters

log = logging.getLogger("pwmp.agent")


class SharedInput:
    """The shared subscribers of one agent and the messages of the current pull.

    Parameters
    ----------
    counters : Counters
        Agent-wide: ``in_unknown_robot``, ``shared_input_errors``.
    closing : threading.Event
        Set once the agent stops: a channel ending then is expected, not an error.
    """

    def __init__(self, counters: Counters, closing: threading.Event):
        self.counters, self._closing = counters, closing
        self._entries: list[tuple] = []     # (prefix, try_recv, deliver): worker-read
        self._subs: list = []               # their (channel) subscribers
        self._pulled: list[tuple] = []      # their messages of the current pull

    def __bool__(self) -> bool:
        """Whether any shared subscriber is (still) read."""
        return bool(self._entries)

    def declare(self, session: zenoh.Session, prefix: str, size: int,
                handlers: dict[str, Callable[[str, Any], None]]) -> None:
        """One subscriber for ``prefix`` on a FIFO channel of ``size``; its samples
        go to ``handlers[robot name](key, sample)`` (made with the pull's ``put``:
        :meth:`put`); a robot without handler is counted (``in_unknown_robot``) and
        dropped."""
        sub = session.declare_subscriber(f"{prefix}/*/joint_$*",
                                         zenoh.handlers.FifoChannel(size))
        self._subs.append(sub)        # undeclared after the worker's last pull
        counters, start = self.counters, len(prefix) + 1

        def deliver(sample: zenoh.Sample) -> None:
            key = str(sample.key_expr)
            handle = handlers.get(key[start:key.rfind("/")])
            if handle is None:
                counters.incr("in_unknown_robot")
                return
            handle(key, sample)
        self._entries.append((prefix, sub.handler.try_recv, deliver))

    @property
    def put(self) -> Callable[[tuple], None]:
        """Where the handlers put their input messages during a :meth:`pull`."""
        return self._pulled.append

    def pull(self, limit: int) -> list:
        """Up to ``limit`` messages from the FIFO channels, as inbox items (worker
        thread)."""
        pulled = self._pulled
        for entry in list(self._entries):
            prefix, try_recv, deliver = entry
            try:
                while len(pulled) < limit and (sample := try_recv()) is not None:
                    deliver(sample)
            except zenoh.ZError:                    # undeclared: stop() is under way
                self._entries.remove(entry)
                if not self._closing.is_set():      # or not: say so, never silently
                    self.counters.incr("shared_input_errors")
                    log.exception("shared input subscriber for %s ended", prefix)
            except Exception:                       # a bug: counted, logged, go on
                self.counters.incr("shared_input_errors")
                log.exception("shared input subscriber for %s", prefix)
        items = pulled[:]
        pulled.clear()
        return items

    def undeclare(self, undeclare: Callable[[Any], None]) -> None:
        """Undeclare every subscriber (after the worker's last pull, or on a failed
        start)."""
        for sub in self._subs:
            undeclare(sub)
        self._subs.clear()

    def clear(self) -> None:
        self._entries.clear()
