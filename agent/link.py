"""The agent's link to the router, as zenoh's transport events report it.

The transport-events callback (:meth:`LinkMonitor.on_transport`) and the alarm
publishers' matching listeners (:meth:`LinkMonitor.on_matching`) only set flags and
counters here; the worker thread reads the flags: ``lost`` (reset derivative buffers on
the next data, the gap is counted), ``republish`` (publish every axis' current state
again, so SCADA converges) and ``rearm`` (a subscriber that appears later is owed the
states too).
"""

from __future__ import annotations

import logging
import threading
from collections.abc import Callable

import zenoh

from pwmp.agent.status import LinkStatus

log = logging.getLogger("pwmp.agent")


class LinkMonitor:
    """Link state written by zenoh callbacks, read by the worker and ``status``.

    Parameters
    ----------
    clock : callable() -> float
        Monotonic seconds (outage durations).
    wake : callable()
        Wakes the worker after a change.
    """

    def __init__(self, clock: Callable[[], float], wake: Callable[[], None]):
        self._clock, self._wake = clock, wake
        self._lock = threading.Lock()
        self._cond = threading.Condition(self._lock)
        self._transports: set[str] = set()
        self._down_since: float | None = None
        self.drops = self.reconnects = 0
        self.down_s = 0.0
        self.lost = threading.Event()
        self.republish = threading.Event()
        self.rearm = threading.Event()

    def on_transport(self, event) -> None:
        """Transport opened/closed (zenoh thread): flags and counters only."""
        zid, now = str(event.transport.zid), self._clock()
        with self._lock:
            if event.kind == zenoh.SampleKind.PUT:
                was_up = bool(self._transports)
                self._transports.add(zid)
                if not was_up and self._down_since is not None:
                    self.reconnects += 1
                    self.down_s += now - self._down_since
                    self._down_since = None
                    log.warning("link to the router is back")
                    self.republish.set()
            else:
                self._transports.discard(zid)
                if not self._transports and self._down_since is None:
                    self._down_since = now
                    self.drops += 1
                    self.rearm.set()
                    log.warning("link to the router lost; zenoh reconnects")
                    self.lost.set()
            self._cond.notify_all()
        self._wake()

    def on_matching(self, status) -> None:
        """A matching listener of an alarm publisher: armed by a link drop or restored
        states, the subscriber that (re)appears is owed the current states; a fresh
        agent's all-normal states are not pushed (late joiners query ``alarms/**``)."""
        if status.matching and self.rearm.is_set():
            self.republish.set()
            self._wake()

    def wait(self, up: bool, timeout: float) -> bool:
        """Block until the link is up (or down); False after ``timeout``."""
        with self._cond:
            return self._cond.wait_for(
                lambda: (self._down_since is None and bool(self._transports)) == up,
                timeout)

    def status(self) -> LinkStatus:
        """``status.link`` (``down_s`` includes a running outage)."""
        with self._lock:
            down_s = self.down_s
            if self._down_since is not None:
                down_s += self._clock() - self._down_since
            return LinkStatus(self.drops, self.reconnects, down_s,
                              self._down_since is None)
