"""Did the agent get what a producer sent? End-to-end accounting for ``pwmp replay``.

A publisher cannot see whether its last messages left its session before it closed
(zenoh has no flush). The agent can: its status (``<prefix>/<robot>/agent/status``)
counts the input messages it received per kind. A producer that knows how many messages
it sent on each input key reads that status before and after, and the difference is the
balance::

    sent = received (agent's ``samples.in`` delta)    and, of the samples received,
    processed + rejected (by reason) + dropped + pending  is what the agent did with them.

The status query travels the same route and priority lane as the data, behind it, so a
reply proves that everything sent before it reached the agent's session; the counts are
then polled until they stop short of nothing or a bound passes.
"""

from __future__ import annotations

import time
from collections import Counter
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field

from pwmp.agent import wire

@dataclass(frozen=True)
class AgentCounts:
    """The accounting part of one agent status reply (docs/wire.md, ``agent/status``)."""

    received: Mapping[str, int]    # kind -> messages
    processed: int                 # samples
    rejected: Mapping[str, int]    # reason -> messages refused by the decoder
    dropped: Mapping[str, int]     # "stream/reason" -> samples the join dropped
    pending: int                   # samples waiting for their partner now

    @classmethod
    def from_status(cls, body: Mapping) -> AgentCounts:
        s = body["samples"]
        return cls(received={k: int(v) for k, v in s["in"].items()},
                   processed=int(s["processed"]),
                   rejected={k: int(v) for k, v in s["rejected"].items()},
                   dropped={f"{stream}/{reason}": int(n)
                            for stream, reasons in s["dropped"].items()
                            for reason, n in reasons.items()},
                   pending=sum(int(n) for n in s["pending"].values()))

    def minus(self, before: AgentCounts | None) -> AgentCounts:
        """What happened since ``before`` (``None``: since the agent started)."""
        if before is None:
            return self
        return AgentCounts(
            received={k: v - before.received.get(k, 0) for k, v in self.received.items()},
            processed=self.processed - before.processed,
            rejected=_delta(self.rejected, before.rejected),
            dropped=_delta(self.dropped, before.dropped), pending=self.pending)


def _delta(now: Mapping[str, int], before: Mapping[str, int]) -> dict[str, int]:
    d = Counter(now)
    d.subtract(before)
    return {k: v for k, v in d.items() if v}


@dataclass
class Delivery:
    """The balance of one robot's replay: messages sent per kind against received."""

    base: str
    sent: Counter = field(default_factory=Counter)  # kind -> messages
    samples: int = 0
    counts: AgentCounts | None = None              # deltas; None: no agent answered

    @property
    def lost(self) -> int:
        """Messages sent that the agent never counted (0 when it cannot be known)."""
        if self.counts is None:
            return 0
        return sum(max(0, n - self.counts.received.get(k, 0)) for k, n in self.sent.items())

    def summary(self) -> str:
        sent = sum(self.sent.values())
        if self.counts is None:
            return (f"{self.base}: {sent} messages sent, not checked (no agent status "
                    f"answered on {self.base}/agent/status)")
        c = self.counts
        received = sum(c.received.get(k, 0) for k in self.sent)
        text = (f"{self.base}: agent received {received} of {sent} messages "
                f"({self.samples} samples): processed {c.processed}, rejected "
                f"{_reasons(c.rejected)}, dropped {_reasons(c.dropped)}, "
                f"pending {c.pending}")
        if self.lost:
            text += f"; LOST {self.lost} between the producer and the agent"
        return text


def _reasons(counts: Mapping[str, int]) -> str:
    return ", ".join(f"{k} {v}" for k, v in sorted(counts.items())) or "none"


def query_status(session, base: str, timeout: float) -> dict | None:
    """The ``agent/status`` reply body of the agent of ``base`` (``<prefix>/<robot>``),
    or None when no agent answers within ``timeout`` seconds. The one status client of
    replay's balance, the agent's Prometheus scrape and the SCADA bridges."""
    for reply in session.get(f"{base}/agent/status", timeout=timeout):
        if reply.ok is not None:
            return wire.decode_output(bytes(reply.ok.payload), str(reply.ok.encoding))
    return None


def query_counts(session, base: str, timeout: float) -> AgentCounts | None:
    """The agent's counts for ``base``, or None if none answers."""
    body = query_status(session, base, timeout)
    return None if body is None else AgentCounts.from_status(body)


def settle(deliveries: Mapping[str, Delivery], baseline: Mapping[str, AgentCounts | None],
           query: Callable[[str], AgentCounts | None], *, timeout: float = 10.0,
           period: float = 0.05, clock: Callable[[], float] = time.monotonic) -> None:
    """Fill each delivery's counts, polling until they are final or ``timeout``.

    Final: every message sent was received, and two polls in a row agree (the agent's
    worker has stopped turning received samples into processed/dropped ones). Each poll
    is a status round trip. A robot whose agent never answered keeps ``counts = None``.
    """
    end = clock() + timeout
    open_ = dict(deliveries)
    while open_:
        for base, d in list(open_.items()):
            now = query(base)
            if now is None:
                if baseline.get(base) is None:
                    del open_[base]       # no agent before nor after: cannot be checked
                continue
            previous, d.counts = d.counts, now.minus(baseline.get(base))
            if d.lost == 0 and d.counts == previous:
                del open_[base]
        if not open_ or clock() >= end:
            return
        time.sleep(period)  # between two round trips; each poll itself waits for a reply
