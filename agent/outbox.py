"""The agent's output path: one publisher thread owns every ``put``.

The worker hands it ``(publisher, bytes)`` through a bounded queue
(:meth:`Outbox.put`, never blocking), so an alarm ``put`` with congestion control
``BLOCK`` held up by a slow subscriber never stalls input processing; droppable outputs
(rate-limited residual telemetry, ``DROP``) are shed by the worker, counted, once that
queue is half full.
"""

from __future__ import annotations

import logging
import queue

from pwmp.agent.counters import Counters

log = logging.getLogger("pwmp.agent")


class Outbox:
    """Bounded output queue of ``size`` items and the loop that publishes them.

    Counts into ``counters``: ``outputs_sent``, ``output_errors``, ``residuals_shed``,
    ``output_overflow``.
    """

    def __init__(self, size: int, counters: Counters):
        self.size = size
        self.counters = counters
        self._q: queue.Queue = queue.Queue(maxsize=size)
        self._high = max(1, size // 2)

    def qsize(self) -> int:
        return self._q.qsize()

    def put(self, pub, payload: bytes, droppable: bool = False) -> None:
        """Hand one output to the publisher thread; never blocks the worker."""
        if droppable and self._q.qsize() >= self._high:
            self.counters.incr("residuals_shed")
            return
        try:
            self._q.put_nowait((pub, payload))
        except queue.Full:
            self.counters.incr("output_overflow")
            log.error("output queue full (%d): an output was dropped", self.size)

    def run(self) -> None:
        """The publisher thread: ``pub.put`` each output until :meth:`close`."""
        while True:
            item = self._q.get()
            if item is None:
                return
            pub, payload = item
            try:
                pub.put(payload)
                self.counters.incr("outputs_sent")
            except Exception:
                self.counters.incr("output_errors")
                log.exception("publish failed")

    def close(self, timeout: float) -> None:
        """End :meth:`run` after every queued output (bounded by ``timeout``)."""
        try:
            self._q.put(None, timeout=timeout)
        except queue.Full:
            log.error("publisher thread stuck: %d outputs not sent", self._q.qsize())

    def drain(self) -> int:
        """Forget every queued output without publishing it (a worker driven without
        its publisher thread, e.g. a benchmark); returns how many."""
        n = 0
        while True:
            try:
                self._q.get_nowait()
            except queue.Empty:
                return n
            n += 1
