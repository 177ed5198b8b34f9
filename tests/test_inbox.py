"""The agent's input box: bounded, never blocking, FIFO, and a sleeping taker wakes."""

from __future__ import annotations

import threading

import pytest

from pwmp.agent.inbox import Inbox


def test_fifo_bounded_and_taken_in_chunks():
    box = Inbox(5)
    assert [box.put(i) for i in range(7)] == [True] * 5 + [False] * 2
    assert box.qsize() == 5
    assert box.take(3, 0.0) == [0, 1, 2]
    assert box.put(5) and box.take(10, 0.0) == [3, 4, 5]
    assert box.take(10, 0.0) == [] and box.qsize() == 0


def test_empty_take_waits_for_its_timeout_or_a_wake():
    box = Inbox(4)
    woke = threading.Event()
    got = []

    def taker():
        got.append(box.take(4, 30.0))
        woke.set()
    th = threading.Thread(target=taker)
    th.start()
    box.wake()
    assert woke.wait(10.0) and got == [[]]
    th.join()


def test_a_put_wakes_a_sleeping_taker_and_nothing_is_lost():
    """Producers race a taker that sleeps whenever the box is empty: every item comes
    out exactly once, in each producer's order, and no take waits its full timeout
    while items are queued (that would hang this test for 30 s a miss)."""
    box = Inbox(1_000_000)
    n, producers = 20_000, 4
    seen: list = []
    done = threading.Event()

    def taker():
        while len(seen) < n * producers:
            seen.extend(box.take(64, 30.0))
        done.set()

    def producer(p):
        for i in range(n):
            assert box.put((p, i))
    threads = [threading.Thread(target=producer, args=(p,)) for p in range(producers)]
    t = threading.Thread(target=taker)
    t.start()
    for th in threads:
        th.start()
    for th in threads:
        th.join()
    assert done.wait(20.0)     # a lost wake-up would sleep 30 s
    t.join()
    assert sorted(seen) == [(p, i) for p in range(producers) for i in range(n)]
    for p in range(producers):
        assert [i for q, i in seen if q == p] == list(range(n))


def test_bad_size_is_refused():
    with pytest.raises(ValueError, match="maxsize"):
        Inbox(0)
