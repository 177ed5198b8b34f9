"""Stop signals reach a waiting verb although another thread received them."""

from __future__ import annotations

import signal
import threading
import time

from pwmp.cli._signals import SLICE_S, restore, stop_on_signals, wait_stop


def _signal_other_thread(sig) -> threading.Thread:
    """A thread that receives ``sig`` itself (as zenoh's threads may) once it runs."""
    started = threading.Event()
    done = threading.Event()

    def body():
        started.set()
        done.wait(5.0)

    t = threading.Thread(target=body, daemon=True)
    t.start()
    assert started.wait(5.0)
    signal.pthread_kill(t.ident, sig)
    done.set()
    return t


def test_a_signal_delivered_to_another_thread_ends_the_wait():
    stop = threading.Event()
    old = stop_on_signals(stop)
    try:
        t0 = time.monotonic()
        _signal_other_thread(signal.SIGINT)
        assert wait_stop(stop, timeout=10.0)
        assert time.monotonic() - t0 < 10.0
    finally:
        restore(old)
    assert signal.getsignal(signal.SIGINT) is old[signal.SIGINT]


def test_sigterm_sets_the_stop_event_too():
    stop = threading.Event()
    old = stop_on_signals(stop)
    try:
        _signal_other_thread(signal.SIGTERM)
        assert wait_stop(stop, timeout=10.0)
    finally:
        restore(old)


def test_the_wait_ends_at_its_timeout_without_a_signal():
    stop = threading.Event()
    t0 = time.monotonic()
    assert wait_stop(stop, timeout=3 * SLICE_S) is False
    assert time.monotonic() - t0 >= 3 * SLICE_S
    assert wait_stop(stop, timeout=0) is False


def test_a_set_event_returns_at_once():
    stop = threading.Event()
    stop.set()
    assert wait_stop(stop) and wait_stop(stop, timeout=0)
