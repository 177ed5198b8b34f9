"""Watch a robot's outputs on the bus: alarms, localisation, residuals.

A client-side helper (the demo's live view, the replay-vs-offline tests, the
benchmark): one callback subscriber on ``<prefix>/<robot>/**`` that only decodes and
queues what arrives, plus functions that turn the received messages back into
:func:`pwmp.models.core.detector.alarm_intervals` rows — the very function behind ``pwmp detect``,
so an agent run and the offline run are compared on identical terms.
"""

from __future__ import annotations

import queue
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Self

import numpy as np
import zenoh

from pwmp.agent import wire
from pwmp.models.core.detector import AlarmEvent, Localisation, alarm_intervals


@dataclass
class Received:
    """One output message: ``kind`` in {alarm, localisation, residuals}, the key, the
    decoded body and the monotonic arrival time."""

    kind: str
    key: str
    body: dict
    arrived: float = field(default_factory=time.monotonic)


def _kind(key: str) -> str | None:
    parts = key.split("/")
    if len(parts) >= 2 and parts[-2] == "alarms":
        return "alarm"
    if parts[-1] in ("localisation", "residuals"):
        return parts[-1]
    return None


class BusWatcher:
    """Subscribe to a robot's outputs; ``on_message`` (optional) sees each one.

    The zenoh callback decodes and enqueues only; ``on_message`` runs in the thread
    that calls :meth:`drain` / :meth:`wait_for` (never in zenoh's).
    """

    def __init__(self, session: zenoh.Session, robot: str, prefix: str = "robots",
                 on_message: Callable[[Received], None] | None = None):
        self.key = f"{prefix}/{robot}/**"
        self.messages: list[Received] = []
        self._q: queue.Queue = queue.Queue()
        self._on_message = on_message
        self._sub = session.declare_subscriber(self.key, self._callback)

    def _callback(self, sample: zenoh.Sample) -> None:
        key = str(sample.key_expr)
        kind = _kind(key)
        if kind is None:
            return
        body = wire.decode_output(bytes(sample.payload),
                                  wire.JSON if "json" in str(sample.encoding)
                                  else wire.MSGPACK)
        self._q.put(Received(kind, key, body))

    def drain(self, timeout: float = 0.0) -> int:
        """Move queued messages into :attr:`messages` (waiting up to ``timeout`` for
        the first one); returns how many."""
        n = 0
        try:
            item = self._q.get(timeout=timeout) if timeout > 0 else self._q.get_nowait()
            while True:
                self.messages.append(item)
                n += 1
                if self._on_message is not None:
                    self._on_message(item)
                item = self._q.get_nowait()
        except queue.Empty:
            return n

    def wait_for(self, pred: Callable[[BusWatcher], bool], timeout: float) -> bool:
        """Drain until ``pred(self)`` holds (True) or ``timeout`` seconds pass (False)."""
        end = time.monotonic() + timeout
        while not pred(self):
            left = end - time.monotonic()
            if left <= 0:
                return False
            self.drain(min(left, 0.05))
        return True

    def of(self, kind: str) -> list[Received]:
        return [m for m in self.messages if m.kind == kind]

    def close(self) -> None:
        self._sub.undeclare()

    def __enter__(self) -> Self:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def events_from_messages(messages: list[Received]) -> list:
    """Alarm and localisation messages back into detector events (arrival order)."""
    out: list = []
    for m in messages:
        b = m.body
        if m.kind == "alarm" and b.get("type") == "alarm":
            out.append(AlarmEvent(
                b["axis"], b["t"], b["kind"], b["state"], _f(b.get("M")),
                _f(b.get("eta")), _f(b.get("ratio")), b.get("severity", 0),
                b.get("model_id", ""), b.get("acked", False), b.get("latched", False),
                b.get("peak_ratio"), b.get("sample", -1)))
        elif m.kind == "localisation":
            out.append(Localisation(
                b["t"], b["faulty_axis"], list(b["active"]),
                [(r["axis"], _f(r["ratio"])) for r in b["ranking"]],
                bool(b.get("several", False)), b.get("model_id", ""),
                b.get("sample", -1)))
    out.sort(key=lambda e: e.t)  # stable: events of one instant keep their order
    return out


def intervals_from_messages(messages: list[Received], n_rows: int, dt: float) -> list:
    """``pwmp detect``'s alarm rows from bus messages on the ``t = row · dt`` timeline."""
    rows = alarm_intervals(events_from_messages(messages), n_rows,
                           row_of_t=lambda t: round(t / dt))
    return [{k: iv[k] for k in ("axis", "start", "end", "peak_ratio", "localised_axis",
                                 "several")}
            for iv in rows]


def residual_rows(messages: list[Received], dt: float) -> tuple[np.ndarray, np.ndarray]:
    """``(rows, M)`` from residual messages (single or full-rate batch form)."""
    rows, Ms = [], []
    for m in messages:
        if m.kind != "residuals":
            continue
        t = np.atleast_1d(np.asarray(m.body["t"], dtype=float))
        M = np.atleast_2d(np.asarray(_nan(m.body["M"]), dtype=float))
        rows.append(np.rint(t / dt).astype(np.int64))
        Ms.append(M)
    if not rows:
        return np.empty(0, np.int64), np.empty((0, 0))
    return np.concatenate(rows), np.concatenate(Ms)


def _f(x) -> float:
    return float("nan") if x is None else float(x)


def _nan(x):
    if isinstance(x, list):
        return [_nan(v) for v in x]
    return float("nan") if x is None else x


