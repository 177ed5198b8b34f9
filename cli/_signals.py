"""SIGINT/SIGTERM as a stop event, and waits that see it within a bounded time.

CPython runs a Python signal handler in the main thread only, between bytecodes. The
kernel may deliver a process-directed signal to any thread that does not block it
(zenoh's runtime threads, a writer thread): the main thread, asleep in an untimed
``Event.wait()``, is then not interrupted, the handler never runs and the verb ignores
Ctrl-C (CI: ``pwmp record`` still running 10 s after SIGINT). :func:`wait_stop` waits
in slices of :data:`SLICE_S`, so a handler runs at most one slice after the signal.
"""

from __future__ import annotations

import signal
import threading
import time

#: longest a stop signal waits for its handler when another thread received it (s)
SLICE_S = 0.1

STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM)


def stop_on_signals(stop: threading.Event) -> dict:
    """SIGINT and SIGTERM set ``stop``; returns the previous handlers (for
    :func:`restore`)."""
    return {sig: signal.signal(sig, lambda *_: stop.set()) for sig in STOP_SIGNALS}


def restore(handlers: dict) -> None:
    """Put back the handlers :func:`stop_on_signals` returned."""
    for sig, handler in handlers.items():
        signal.signal(sig, handler)


def wait_stop(stop: threading.Event, timeout: float | None = None) -> bool:
    """``stop.wait(timeout)`` in slices of :data:`SLICE_S` (see the module docstring);
    True when ``stop`` is set."""
    deadline = None if timeout is None else time.monotonic() + timeout
    while True:
        left = SLICE_S if deadline is None else min(SLICE_S, deadline - time.monotonic())
        if left <= 0:
            return stop.is_set()
        if stop.wait(left):
            return True
