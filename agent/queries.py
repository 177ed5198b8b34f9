"""The agent's queryables: ``alarms/**`` (current states), ``agent/status``, the
operator commands ``agent/ack`` / ``agent/reset`` and ``agent/reload``
(``docs/wire.md``).

A zenoh callback only queues the query (:meth:`QueryDesk.callback`; a full queue is
counted as ``query_overflow``, and the querier gets its timeout); the worker thread
answers them between two steps (:meth:`QueryDesk.serve`), with the pure part done by
:class:`pwmp.agent.worker.AgentWorker`. A ``?format=json|msgpack`` parameter chooses
the reply's encoding.
"""

from __future__ import annotations

import logging
import queue
from collections.abc import Callable
from typing import Any

import zenoh

from pwmp.agent import wire
from pwmp.agent.counters import COMMANDS, Counters
from pwmp.agent.worker import AgentWorker, Output

log = logging.getLogger("pwmp.agent")

WRITES = (*COMMANDS, "reload")
"""Queryables whose queries change state: only answered on their exact key."""
KINDS = ("alarms", "status", "reload", *COMMANDS)
"""Every queryable of a robot (``alarms/**`` and ``agent/<kind>``)."""


def drop_query(query: Any) -> None:
    """Finalise a query without a reply (the querier sees its timeout)."""
    try:
        query.drop()
    except Exception:  # already finalised: nothing to do
        log.debug("query.drop failed", exc_info=True)


class QueryDesk:
    """Queued queries of every robot, answered by the worker thread.

    Parameters
    ----------
    worker : AgentWorker
    fmt : str
        The agent's default reply format (``agent.format``).
    counters : Counters
        Agent-wide (``query_overflow``, ``reload_overflow``).
    status : callable(int) -> dict
        Robot index -> its ``agent/status`` reply.
    reload : callable(int, query) -> bool
        Queue a reload whose reply the loader sends; False when its queue is full.
    publish : callable(Output)
        Hand an output (a command's events) to the publisher thread.
    wake : callable()
        Wake the worker thread (after a callback queued a query).
    """

    def __init__(self, worker: AgentWorker, fmt: str, counters: Counters,
                 status: Callable[[int], dict], reload: Callable[[int, Any], bool],
                 publish: Callable[[Output], None], wake: Callable[[], None]):
        self.worker, self.fmt, self.counters = worker, fmt, counters
        self._status, self._reload, self._publish, self._wake = (status, reload,
                                                                 publish, wake)
        self._q: queue.Queue = queue.Queue(maxsize=256)

    def key_expr(self, idx: int, kind: str) -> str:
        """The key robot ``idx``'s queryable ``kind`` is declared on."""
        suffix = "alarms/**" if kind == "alarms" else f"agent/{kind}"
        return self.worker.robots[idx].cfg.key(suffix)

    def callback(self, idx: int, kind: str) -> Callable[[zenoh.Query], None]:
        """The zenoh callback of robot ``idx``'s queryable ``kind``: queue, wake."""
        def on_query(query: zenoh.Query) -> None:
            try:
                self._q.put_nowait((idx, kind, query))
            except queue.Full:
                self.counters.incr("query_overflow")
                return      # the querier gets its timeout; nothing blocks here
            self._wake()
        return on_query

    def serve(self) -> None:
        """Answer every queued query (worker thread)."""
        if not self._q.queue:   # unlocked peek; callbacks wake us after a put
            return
        while True:
            try:
                idx, kind, query = self._q.get_nowait()
            except queue.Empty:
                return
            self._serve(idx, kind, query)

    def _serve(self, idx: int, kind: str, query: zenoh.Query) -> None:
        robot = self.worker.robots[idx]
        fmt = self.fmt
        if query.parameters.get("format") in wire.FORMATS:
            fmt = query.parameters.get("format")
        enc = zenoh.Encoding(wire.FORMATS[fmt])
        key = robot.cfg.key(f"agent/{kind}")
        if kind in WRITES and str(query.key_expr) != key:
            # a wildcard query (robots/**, robots/*/agent/ack) reaches every
            # queryable it intersects: it must not ack, reset or reload anything
            with query:
                self._refuse(idx, kind, query, fmt, enc,
                             f"a {kind} must be sent to {key} exactly, not to "
                             f"{query.key_expr}")
            return
        if kind == "reload":              # answered once the loader is done
            if not self._reload(idx, query):
                self.counters.incr("reload_overflow")
                drop_query(query)
            return
        with query:                       # finalised even if a reply fails
            if kind == "status":
                query.reply(key, wire.encode(self._status(idx), fmt), encoding=enc)
            elif kind in COMMANDS:
                self._command(idx, kind, query, fmt, enc)
            else:
                asked = zenoh.KeyExpr(str(query.key_expr))
                for out in self.worker.current_states(idx):
                    if asked.intersects(out.key):
                        query.reply(out.key, wire.encode(out.message, fmt),
                                    encoding=enc)

    def drop_all(self) -> None:
        """Finalise every query still queued, unanswered (at stop)."""
        while True:
            try:
                _, _, query = self._q.get_nowait()
            except queue.Empty:
                return
            drop_query(query)

    def _refuse(self, idx: int, kind: str, query: zenoh.Query, fmt: str,
                enc: zenoh.Encoding, why: str, by: str = "unknown") -> None:
        """Answer a state-changing query (command, reload) with an error reply,
        counted in ``status.commands.rejected`` and logged."""
        robot = self.worker.robots[idx]
        robot.counters.commands_rejected += 1
        log.warning("%s: %s query on %s by %s refused: %s", robot.cfg.name, kind,
                    query.key_expr, by, why)
        query.reply_err(wire.encode(wire.command_error(kind, why), fmt), encoding=enc)

    def _command(self, idx: int, kind: str, query: zenoh.Query, fmt: str,
                 enc: zenoh.Encoding) -> None:
        """An operator's ``agent/ack`` or ``agent/reset`` query (``?axis=S;by=NAME``,
        ``axis`` required: ``S``, ``S,T,…`` or ``all``): applies
        :meth:`AgentWorker.command`, publishes the resulting "acked"/"reset" events on
        the alarm keys, and replies with the changed axes and every axis' state. A bad
        parameter or a pipeline without alarm commands gets an error reply
        (:meth:`_refuse`)."""
        robot = self.worker.robots[idx]
        by = query.parameters.get("by") or "unknown"
        try:
            axes, events = self.worker.command(idx, kind, query.parameters.get("axis"))
        except ValueError as exc:
            self._refuse(idx, kind, query, fmt, enc, str(exc), by)
            return
        for out in events:
            self._publish(out)
        log.info("%s: %s axes %s by %s: %d changed", robot.cfg.name, kind, axes, by,
                 len(events))
        changed = sorted({int(o.message["axis"]) for o in events})
        msg = wire.command_reply(kind, by, changed,
                                 [o.message for o in self.worker.current_states(idx)])
        query.reply(robot.cfg.key(f"agent/{kind}"), wire.encode(msg, fmt), encoding=enc)
