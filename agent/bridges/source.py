"""The zenoh side of the SCADA bridges: one subscriber set, one worker, one truth.

:class:`AgentSource` subscribes, per robot, to the agent's ``alarms/**``,
``localisation`` and ``residuals`` keys and to the liveliness of ``agent/alive``; when
the agent (re)appears it queries ``agent/status`` for every axis' current state. The
zenoh callbacks only enqueue (zenoh-python: callbacks never block nor call zenoh); one
worker thread folds the messages into :class:`~pwmp.agent.bridges.view.RobotView` and
hands each :class:`Change` to the bridge's listeners. Operator commands
(:meth:`AgentSource.command`) are the agent's ``agent/ack`` / ``agent/reset``
queries: the agent's latched state stays the one truth, and its answer comes back as
an alarm event like any other.

On a deployed router this needs the bridge identity's rights (``deploy/``: subscribe
outputs, query status, watch liveliness, send alarm commands) and no more.
"""

from __future__ import annotations

import copy
import logging
import queue
import re
import threading
from dataclasses import dataclass

from pwmp.agent import wire
from pwmp.agent.bridges.view import RobotView, ViewError
from pwmp.agent.counters import Counters
from pwmp.agent.delivery import query_status
from pwmp.models.core.errors import PwmpError

log = logging.getLogger("pwmp.bridges")

COMMANDS = ("ack", "reset")
_UNSAFE = re.compile(r"[^A-Za-z0-9_.@+-]")


class CommandError(PwmpError):
    """An operator command the agent refused (``answered``) or did not answer."""

    def __init__(self, message: str, answered: bool = True):
        super().__init__(message)
        self.answered = answered


@dataclass(frozen=True)
class Change:
    """What changed for one robot; ``view`` is a copy taken after the change.

    ``what`` is ``alarm`` (``axes`` changed state), ``status`` (a status reply
    re-synchronised every axis), ``localisation``, ``residuals`` or ``alive``.
    """

    robot: str
    what: str
    axes: tuple[int, ...]
    view: RobotView


class AgentSource:
    """Shared zenoh subscriber of the bridges.

    Parameters
    ----------
    robots : sequence of str
        Robot names (one key chunk each).
    prefix : str
        Key prefix of the agent (``agent.prefix``, default ``robots``).
    timeout : float
        Seconds to wait for a status or command reply.
    queue_size : int
        Messages waiting for the worker; overflow is counted (``dropped.queue``).
    """

    def __init__(self, robots, prefix: str = "robots", timeout: float = 5.0,
                 queue_size: int = 4096):
        self.robots, self.prefix = tuple(robots), prefix
        self.timeout, self.queue_size = float(timeout), int(queue_size)
        self.counters = Counters()
        self._views = {r: RobotView(r) for r in self.robots}
        self._lock = threading.Lock()
        self._q: queue.Queue = queue.Queue(maxsize=self.queue_size)
        self._listeners: list = []
        self._session = None
        self._entities: list = []
        self._worker: threading.Thread | None = None

    # ------------------------------------------------------------------ public
    def key(self, robot: str, suffix: str) -> str:
        return f"{self.prefix}/{robot}/{suffix}"

    def add_listener(self, fn) -> None:
        """``fn(change)`` is called from the worker thread for every :class:`Change`."""
        self._listeners.append(fn)

    def view(self, robot: str) -> RobotView:
        with self._lock:
            return copy.deepcopy(self._views[robot])

    def queue_depth(self) -> int:
        return self._q.qsize()

    def start(self, session) -> AgentSource:
        """Declare the subscriptions on ``session``; the worker starts at once."""
        import zenoh

        self._session = session
        self._worker = threading.Thread(target=self._run, name="pwmp-bridge-source",
                                        daemon=True)
        self._worker.start()

        def direct(callback):
            # run in zenoh's receiving thread (it only enqueues): by default each
            # callback subscriber gets its own Python thread, and an alarm and the
            # localisation after it (two keys) would reach the queue in a racy order
            return zenoh.handlers.Callback(callback, indirect=False)
        for robot in self.robots:
            for suffix, kind in (("alarms/**", "alarm"), ("localisation", "localisation"),
                                 ("residuals", "residuals")):
                self._entities.append(session.declare_subscriber(
                    self.key(robot, suffix), direct(self._on_sample(robot, kind))))
        for robot in self.robots:
            self._entities.append(session.liveliness().declare_subscriber(
                self.key(robot, "agent/alive"), direct(self._on_token(robot)),
                history=True))
            # absence is not announced, and a liveliness get may miss a token (zenoh
            # 1.10, a fresh session): the status query decides until a token is seen
            self._put(("probe", robot, None, None))
        return self

    def stop(self) -> None:
        for entity in reversed(self._entities):
            try:
                entity.undeclare()
            except Exception:             # session already closed: nothing to free
                log.debug("undeclare failed", exc_info=True)
        self._entities.clear()
        if self._worker is not None:
            self._q.put(None)
            self._worker.join(timeout=self.timeout + 1.0)
            self._worker = None

    def command(self, robot: str, command: str, axis: int | str, by: str) -> dict:
        """Send ``agent/ack`` or ``agent/reset`` for ``axis`` (1-based or ``all``) of
        ``robot`` on behalf of ``by``; the agent's reply body.

        Raises
        ------
        CommandError
            Unknown robot or command, an error reply, or no reply within ``timeout``.
        """
        if robot not in self._views:
            raise CommandError(f"unknown robot {robot!r} (known: {', '.join(self.robots)})")
        if command not in COMMANDS:
            raise CommandError(f"unknown command {command!r}")
        who = _UNSAFE.sub("_", by or "opcua")[:64]
        sel = f"{self.key(robot, 'agent/' + command)}?axis={axis};by={who}"
        self.counters.incr(f"commands.{command}")
        replies = list(self._session.get(sel, timeout=self.timeout))
        for reply in replies:
            if reply.ok is not None:
                return wire.decode_output(bytes(reply.ok.payload), str(reply.ok.encoding))
        self.counters.incr("commands.failed")
        if not replies:
            raise CommandError(f"{sel}: no agent answered within {self.timeout:g} s",
                               answered=False)
        err = replies[0].err
        try:
            reason = wire.decode_output(bytes(err.payload), str(err.encoding))["error"]
        except Exception:                  # not the agent's error body: say what came
            reason = bytes(err.payload).decode("utf-8", "replace")
        raise CommandError(f"{sel}: {reason}")

    # ------------------------------------------------------------------ callbacks
    def _put(self, item) -> None:
        try:
            self._q.put_nowait(item)
        except queue.Full:
            self.counters.incr("dropped.queue")
            log.error("bridge input queue full (%d): a message was dropped",
                      self.queue_size)

    def _on_sample(self, robot: str, kind: str):
        def callback(sample) -> None:
            self._put(("sample", robot, kind, (bytes(sample.payload),
                                               str(sample.encoding))))
        return callback

    def _on_token(self, robot: str):
        import zenoh

        def callback(sample) -> None:
            self._put(("alive", robot, sample.kind == zenoh.SampleKind.PUT, None))
        return callback

    # ------------------------------------------------------------------ worker
    def _run(self) -> None:
        while (item := self._q.get()) is not None:
            try:
                self._handle(*item)
            except Exception:                    # a bug must not end the bridge
                self.counters.incr("errors.worker")
                log.exception("bridge worker failed on %s", item[:3])

    def _handle(self, op: str, robot: str, arg, data) -> None:
        if op == "probe":
            if self.view(robot).alive is None:
                self._alive(robot, self.query_status(robot) is not None, probed=True)
            return
        if op == "alive":
            self._alive(robot, arg)
            return
        self.counters.incr(f"received.{arg}")
        try:
            body = wire.decode_output(*data)
        except Exception as exc:
            self._reject(robot, arg, "malformed", str(exc))
            return
        if not isinstance(body, dict):
            self._reject(robot, arg, "not_a_map", type(body).__name__)
            return
        try:
            with self._lock:
                view = self._views[robot]
                if arg == "alarm":
                    axes, what = view.apply_alarm(body), "alarm"
                    if body.get("kind") == "active":
                        self.counters.incr(f"alarms.{robot}.{body['axis']}")
                elif arg == "localisation":
                    axes, what = (), "localisation" if view.apply_localisation(body) else ""
                else:
                    axes, what = view.apply_residuals(body), "residuals"
        except ViewError as exc:
            self._reject(robot, arg, exc.reason, exc.detail)
            return
        if what and (axes or what == "localisation"):
            self._emit(robot, what, axes)

    def _reject(self, robot: str, kind: str, reason: str, detail: str) -> None:
        self.counters.incr(f"rejected.{reason}")
        log.warning("%s: %s message rejected (%s): %s", robot, kind, reason, detail)

    def _alive(self, robot: str, alive: bool, probed: bool = False) -> None:
        with self._lock:
            if probed and self._views[robot].alive is not None:
                return            # a token event came first: it is the better witness
            changed = self._views[robot].set_alive(alive)
        if alive and changed:  # (re)appeared: every axis' state from its status
            self._sync(robot)
        if changed:
            log.info("%s: agent %s", robot, "alive" if alive else "gone")
            self._emit(robot, "alive", ())

    def query_status(self, robot: str) -> dict | None:
        """The agent's ``agent/status`` reply body, or None (no answer in time)."""
        self.counters.incr("status_queries")
        body = query_status(self._session, f"{self.prefix}/{robot}", self.timeout)
        if body is not None:
            return body
        self.counters.incr("status_unanswered")
        log.warning("%s: the agent did not answer %s within %g s", robot,
                    self.key(robot, "agent/status"), self.timeout)
        return None

    def _sync(self, robot: str) -> None:
        """Every axis' state from ``agent/status`` (a new or restarted agent)."""
        try:
            body = self.query_status(robot)
            if body is None:
                return
            with self._lock:
                axes = self._views[robot].apply_status(body)
        except (ViewError, ValueError) as exc:
            self._reject(robot, "status", getattr(exc, "reason", "malformed"), str(exc))
            return
        self._emit(robot, "status", axes)

    def _emit(self, robot: str, what: str, axes: tuple[int, ...]) -> None:
        view = self.view(robot)
        for fn in self._listeners:
            try:
                fn(Change(robot, what, tuple(axes), view))
            except Exception:
                self.counters.incr("errors.listener")
                log.exception("bridge listener failed on %s %s", robot, what)
