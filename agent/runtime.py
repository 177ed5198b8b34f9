"""The agent's bus side: the one module that touches zenoh and the clock.

Threads and ownership (see ``docs/zenoh-notes.md`` for the zenoh facts behind them):

- zenoh callbacks (subscribers, queryables) only copy the payload bytes into the
  bounded :class:`pwmp.agent.inbox.Inbox` (queries into a ``queue.Queue``); a full box is
  counted (``queue_overflow``), never waited on, and callbacks never call zenoh. Robots
  under a shared prefix (``agent.subscribe``) have one subscriber on a FIFO channel
  instead, which the worker reads itself;
- one worker thread takes what is queued (up to ``coalesce`` messages a step): decode
  and join each robot's share (:class:`pwmp.agent.ingest.RobotInput`; a backlog of
  single-sample messages as one run), one ``pipeline.update`` per robot, operator
  commands (``agent/ack``, ``agent/reset``) and the other queries. Pipelines and joiners
  are touched by that thread alone;
- one publisher thread owns every ``put``: the worker hands it ``(publisher, bytes)``
  through a bounded queue, so an alarm ``put`` with congestion control ``BLOCK`` held
  up by a slow subscriber never stalls input processing; residual telemetry (``DROP``)
  is shed by the worker, counted, once that queue is half full;
- a loader thread builds a new pipeline on reload (SIGHUP or the ``agent/reload``
  query); the worker swaps it in between two batches, or keeps the old one and counts
  the reason when the new file is unusable;
- a persister thread writes the alarm states (:mod:`pwmp.agent.state`) after transitions;
- zenoh's transport events (a callback that only sets flags) tell the worker that the
  link to the router dropped (derivative buffers are reset on the next data, the gap is
  counted) and came back (every axis' current state is published again, so SCADA
  converges); a matching listener on each alarm key does the same for a subscriber that
  appears later;
- :meth:`AgentRuntime.stop` undeclares callback entities first (zenoh-python can hang at
  exit when a callback subscriber stays declared), then stops the worker — which first
  works off what was received, shared channels included — undeclares those channels,
  drops the queries still queued, undeclares publishers and the liveliness token.

Usage::

    with zenoh.open(build_zenoh_config(cfg.zenoh)) as session:
        with AgentRuntime(cfg).start(session):
            stop_event.wait()
"""

from __future__ import annotations

import dataclasses
import enum
import logging
import queue
import threading
import time
from collections import Counter
from collections.abc import Callable
from typing import Any, Self

import numpy as np
import zenoh

from pwmp.agent import state as state_file
from pwmp.agent import wire
from pwmp.agent.config import SHARED_FROM, AgentConfig, RobotConfig, ZenohSettings
from pwmp.agent.counters import Counters
from pwmp.agent.inbox import Inbox
from pwmp.agent.ingest import RobotInput, merge_segments
from pwmp.agent.join import JoinParams

log = logging.getLogger("pwmp.agent")

AXIS_BASE = 1
"""Axes are numbered from 1 on the bus, as in :mod:`pwmp.models.core.detector`."""

INPUTS = {"joint_states": "state", "joint_torques": "torque", "joint_samples": "sample"}
_IN_COUNTER = {suffix: f"in_{kind}" for suffix, kind in INPUTS.items()}
COMMANDS = {"ack": "ack", "reset": "reset_alarm"}
"""Operator queryables ``agent/<command>`` -> the pipeline method they call."""
WRITES = (*COMMANDS, "reload")
"""Queryables whose queries change state: only answered on their exact key."""
SHARED_POLL = 1e-3
"""With shared subscribers, an idle worker looks at their FIFO channels this often
(seconds): the latency they add at low load, ≈ 1 % of a core spent looking."""


def build_zenoh_config(settings: ZenohSettings) -> zenoh.Config:
    """A ``zenoh.Config`` from the file (if any) with the agent's settings inserted."""
    cfg = (zenoh.Config.from_file(str(settings.config_file))
           if settings.config_file is not None else zenoh.Config())
    for key, value in settings.json5_items():
        cfg.insert_json5(key, value)
    return cfg


def default_pipeline_factory(robot: RobotConfig, cfg: AgentConfig):
    """``RobotPipeline(load_model(robot.model), cfg.detector)``, latching alarms when
    ``detector.latching``."""
    from pwmp.models.core.detector import AlarmParams
    from pwmp.models.core.pipeline import RobotPipeline
    from pwmp.models.core.modelfile import load_model

    return RobotPipeline(load_model(robot.model), cfg.detector,
                         alarm_params=AlarmParams(latching=cfg.detector.latching))


RELOAD_REASONS = ("unreadable", "incompatible", "invalid", "error")
"""Why a reloaded model was refused: ``unreadable`` (ModelFileError: corrupted,
truncated, other schema), ``incompatible`` (other axis count), ``invalid`` (another
PwmpError, e.g. no η calibration), ``error`` (anything else the factory raised)."""


def _reload_reason(exc: BaseException) -> str:
    from pwmp.models.core.errors import ModelFileError, PwmpError

    if isinstance(exc, ModelFileError):
        return "unreadable"
    if isinstance(exc, PwmpError):
        return "invalid"
    return "error"


def _state_dict(state: Any) -> dict:
    if hasattr(state, "to_dict"):
        return dict(state.to_dict())
    if dataclasses.is_dataclass(state):
        return {f.name: getattr(state, f.name) for f in dataclasses.fields(state)}
    return {"state": str(state)}


def _plain_enum(x: Any) -> Any:
    return x.value if isinstance(x, enum.Enum) else x


class _Robot:
    """Everything one robot needs; owned by the worker thread after start()."""

    def __init__(self, robot: RobotConfig, pipeline, cfg: AgentConfig):
        self.cfg = robot
        self.pipeline = pipeline
        self.n_axes = int(pipeline.n_axes)
        self.join = cfg.join
        self.input = RobotInput(robot.name, self.n_axes, sample_join(cfg.join, pipeline),
                                cfg.limits)
        self.counters = Counters()      # written by callbacks (in) and worker
        self.out_of_domain = np.zeros(self.n_axes, dtype=np.int64)
        self.watch(pipeline)
        self.processed = 0
        self.pipeline_errors = 0
        self.lag_last = 0.0
        self.lag_max = 0.0
        self.last_residual: tuple | None = None
        self.residual_sent_at = -np.inf
        self.residual_dirty = False
        self.alarm_pubs: dict[int, zenoh.Publisher] = {}
        self.loc_pub = self.res_pub = self.token = None
        self.entities: list = []        # callback entities, undeclared first
        self.force_reset = False        # link dropped: reset buffers on the next data
        self.link_resets = 0
        self.state_dirty = False
        self.last_t = 0.0               # latest sample time: operator commands' time
        self.commands = dict.fromkeys(COMMANDS, 0)
        self.commands_rejected = 0
        self.reloads = 0
        self.reload_rejected = dict.fromkeys(RELOAD_REASONS, 0)
        self.last_reload_error: str | None = None
        self.restored_axes = 0

    def watch(self, pipeline) -> None:
        """The axes ``pipeline`` watches (an axis without polynomial is unmonitored:
        its out-of-domain count is reported null, as by ``pwmp detect``)."""
        self.unmonitored = set(getattr(pipeline, "unmonitored_axes", ()))
        self.watched = np.array([a not in self.unmonitored
                                 for a in range(AXIS_BASE, AXIS_BASE + self.n_axes)])


#: rows per full-rate residual message (``detector.full_rate_residuals``)
FULL_RATE_ROWS = 250


class AgentRuntime:
    """Zenoh I/O around one pipeline per robot.

    Parameters
    ----------
    cfg : AgentConfig
    pipeline_factory : callable(RobotConfig, AgentConfig) -> pipeline, optional
        Builds each robot's pipeline (``n_axes``, ``model_id``, ``update``, ``reset``,
        ``states``); defaults to :func:`default_pipeline_factory`.
    clock : callable() -> float
        Monotonic seconds, for uptime, lag and the residual rate limit.
    """

    def __init__(self, cfg: AgentConfig, pipeline_factory: Callable | None = None, *,
                 clock: Callable[[], float] = time.monotonic):
        self.cfg = cfg
        self._factory = pipeline_factory or default_pipeline_factory
        self._clock = clock
        self._inq = Inbox(cfg.queue_size)
        self._queries: queue.Queue = queue.Queue(maxsize=256)
        self._stop = threading.Event()
        self._worker: threading.Thread | None = None
        self._session: zenoh.Session | None = None
        self._robots: list[_Robot] = []
        self._started_at = 0.0
        self._encoding = zenoh.Encoding(wire.FORMATS[cfg.format])
        self.counters = Counters()
        self.max_depth = 0
        self._residual_due: dict[_Robot, None] = {}   # robots with unsent residuals
        # output path: one publisher thread
        self._outq: queue.Queue = queue.Queue(maxsize=cfg.output_queue_size)
        self._out_high = max(1, cfg.output_queue_size // 2)
        self._threads: list[threading.Thread] = []
        # reload: loader thread -> worker
        self._reload_q: queue.Queue = queue.Queue(maxsize=64)
        self._swaps: queue.Queue = queue.Queue()
        # link state, written by the transport-events callback
        self._link_lock = threading.Lock()
        self._link_cond = threading.Condition(self._link_lock)
        self._transports: set[str] = set()
        self._down_since: float | None = None
        self.link = {"drops": 0, "reconnects": 0, "down_s": 0.0}
        self._link_lost = threading.Event()
        self._republish = threading.Event()
        self._rearm = threading.Event()
        self._session_entities: list = []
        self._shared: list[tuple] = []     # (prefix, try_recv, deliver): worker-read
        self._shared_subs: list = []        # their (channel) subscribers
        self._pulled: list[tuple] = []     # their messages of the current pull
        self._closing = threading.Event()               # stop() or a failed start()
        # persistence: worker -> persister thread (latest document wins)
        self._persist_lock = threading.Lock()
        self._persist_doc: dict | None = None
        self._persist_ev = threading.Event()
        self.state_saves = 0
        self.state_errors: list[str] = []

    # ------------------------------------------------------------------ lifecycle

    def start(self, session: zenoh.Session) -> AgentRuntime:
        """Build pipelines, declare every entity on ``session``, start the worker."""
        if self._worker is not None:
            raise RuntimeError("AgentRuntime already started")
        self._session = session
        self._started_at = self._clock()
        saved = self._load_state()
        shared = shared_prefixes(self.cfg)
        try:
            for robot_cfg in self.cfg.robots:
                robot = _Robot(robot_cfg, self._factory(robot_cfg, self.cfg), self.cfg)
                self._restore(robot, saved)
                self._robots.append(robot)
                self._declare(len(self._robots) - 1, robot,
                              own_input=robot_cfg.prefix not in shared)
            for prefix in sorted(shared):
                self._declare_shared(prefix)
            if self.cfg.zenoh.mode != "router":
                self._session_entities.append(
                    session.info.declare_transport_events_listener(
                        self._on_transport, history=True))
        except BaseException:
            self._closing.set()
            for entity in (*self._session_entities, *self._shared_subs):
                _undeclare(entity)
            self._session_entities.clear()
            self._shared_subs.clear()
            self._shared.clear()
            self._undeclare_all()
            self._robots.clear()
            self._session = None
            raise
        if any(r.restored_axes for r in self._robots):
            self._republish.set()     # announce the restored states, now and to
            self._rearm.set()         # subscribers that match later
        for name, target in (("pwmp-agent-worker", self._run),
                             ("pwmp-agent-publisher", self._out_run),
                             ("pwmp-agent-loader", self._loader_run),
                             ("pwmp-agent-persister", self._persist_run)):
            thread = threading.Thread(target=target, name=name, daemon=True)
            thread.start()
            if target == self._run:
                self._worker = thread
            else:
                self._threads.append(thread)
        return self

    def stop(self, timeout: float = 5.0) -> None:
        """Undeclare everything and stop the threads (each bounded by ``timeout``)."""
        self._closing.set()
        for entity in self._session_entities:
            _undeclare(entity)
        self._session_entities.clear()
        for robot in self._robots:           # no more callbacks from here on
            for entity in robot.entities:
                _undeclare(entity)
            robot.entities.clear()
        self._stop.set()
        self._wake()
        if self._worker is not None:         # it works off what was received first
            self._worker.join(timeout)
            if self._worker.is_alive():
                log.error("worker did not stop within %.1f s", timeout)
        for sub in self._shared_subs:        # channels, not callbacks: safe after
            _undeclare(sub)
        self._shared_subs.clear()
        try:
            self._outq.put(None, timeout=timeout)    # after every queued output
        except queue.Full:
            log.error("publisher thread stuck: %d outputs not sent", self._outq.qsize())
        self._persist_ev.set()
        for thread in self._threads:
            thread.join(timeout)
            if thread.is_alive():
                log.error("%s did not stop within %.1f s", thread.name, timeout)
        self._flush_state()
        self._drop_queries()
        while True:                                  # reload queries never answered
            try:
                item = self._swaps.get_nowait()
            except queue.Empty:
                break
            _drop_query(item[-1])
        self._undeclare_all()

    def request_reload(self, robot: str | None = None) -> None:
        """Reload the model of ``robot`` (every robot when None), e.g. on SIGHUP.
        Safe from a signal handler: it only queues the request."""
        for idx, r in enumerate(self._robots):
            if robot is None or r.cfg.name == robot:
                try:
                    self._reload_q.put_nowait((idx, None))
                except queue.Full:
                    self.counters.incr("reload_overflow")

    def publishers(self, robot: str) -> dict[str, zenoh.Publisher]:
        """The output publishers of ``robot`` by key (for matching checks)."""
        for r in self._robots:
            if r.cfg.name == robot:
                pubs = {str(p.key_expr): p for p in r.alarm_pubs.values()}
                for p in (r.loc_pub, r.res_pub):
                    if p is not None:
                        pubs[str(p.key_expr)] = p
                return pubs
        raise KeyError(robot)

    def __enter__(self) -> Self:
        return self

    def __exit__(self, *exc) -> None:
        self.stop()

    # ------------------------------------------------------------------ declare

    def _declare(self, idx: int, robot: _Robot, own_input: bool = True) -> None:
        s, key = self._session, robot.cfg.key
        # one subscriber for the three input keys: each callback subscriber gets its
        # own Python thread, so two subscribers would hand samples to the queue in a
        # racy order (a fast replay then looks like badly skewed streams to the join);
        # one subscriber keeps the order in which the link delivered them. Robots
        # under a shared prefix get theirs from the prefix's subscriber (start()).
        if own_input:
            robot.entities.append(s.declare_subscriber(
                key("joint_$*"), self._on_sample(idx)))
        robot.entities.append(s.declare_queryable(
            key("alarms/**"), self._on_query(idx, "alarms")))
        robot.entities.append(s.declare_queryable(
            key("agent/status"), self._on_query(idx, "status")))
        robot.entities.append(s.declare_queryable(
            key("agent/reload"), self._on_query(idx, "reload")))
        for command in COMMANDS:
            robot.entities.append(s.declare_queryable(
                key(f"agent/{command}"), self._on_query(idx, command)))
        for a in range(AXIS_BASE, AXIS_BASE + robot.n_axes):
            robot.alarm_pubs[a] = self._alarm_publisher(robot, a)
            # a subscriber appearing (SCADA starting, or back after a router restart)
            # gets every axis' current state
            robot.entities.append(robot.alarm_pubs[a].declare_matching_listener(
                self._on_matching))
        robot.loc_pub = s.declare_publisher(
            key("localisation"), encoding=self._encoding,
            congestion_control=zenoh.CongestionControl.BLOCK,
            reliability=zenoh.Reliability.RELIABLE, priority=zenoh.Priority.DATA_HIGH)
        full = self.cfg.detector.full_rate_residuals   # every row, nothing dropped
        robot.res_pub = s.declare_publisher(
            key("residuals"), encoding=self._encoding,
            congestion_control=(zenoh.CongestionControl.BLOCK if full
                                else zenoh.CongestionControl.DROP),
            priority=zenoh.Priority.DATA_LOW)
        robot.token = s.liveliness().declare_token(key("agent/alive"))

    def _declare_shared(self, prefix: str) -> None:
        """One input subscriber for every robot under ``prefix``, on a FIFO channel the
        worker reads itself (:meth:`_pull_shared`): no Python thread takes the GIL per
        message. (A callback subscriber's thread does, and with a hundred robots that
        hand-over, not the work, is what limits the agent.)"""
        sub = self._session.declare_subscriber(
            f"{prefix}/*/joint_$*", zenoh.handlers.FifoChannel(self.cfg.queue_size))
        self._shared_subs.append(sub)       # undeclared after the worker's last pull
        self._shared.append((prefix, sub.handler.try_recv,
                             self._on_shared_sample(prefix, self._pulled.append)))

    def _pull_shared(self, limit: int) -> list:
        """Up to ``limit`` messages from the shared subscribers' FIFO channels, as
        inbox items (worker thread)."""
        pulled = self._pulled
        for entry in list(self._shared):
            prefix, try_recv, deliver = entry
            try:
                while len(pulled) < limit and (sample := try_recv()) is not None:
                    deliver(sample)
            except zenoh.ZError:                    # undeclared: stop() is under way
                self._shared.remove(entry)
                if not self._closing.is_set():      # or not: say so, never silently
                    self.counters.incr("shared_input_errors")
                    log.exception("shared input subscriber for %s ended", prefix)
            except Exception:                       # a bug: counted, logged, go on
                self.counters.incr("shared_input_errors")
                log.exception("shared input subscriber for %s", prefix)
        items = pulled[:]
        pulled.clear()
        return items

    def _alarm_publisher(self, robot: _Robot, axis: int) -> zenoh.Publisher:
        return self._session.declare_publisher(
            wire.axis_key(robot.cfg.prefix, robot.cfg.name, axis),
            encoding=self._encoding, congestion_control=zenoh.CongestionControl.BLOCK,
            reliability=zenoh.Reliability.RELIABLE, priority=zenoh.Priority.DATA_HIGH)

    def _undeclare_all(self) -> None:
        for robot in self._robots:
            for entity in robot.entities:
                _undeclare(entity)
            robot.entities.clear()
            for pub in (*robot.alarm_pubs.values(), robot.loc_pub, robot.res_pub,
                        robot.token):
                if pub is not None:
                    _undeclare(pub)
            robot.alarm_pubs.clear()
            robot.loc_pub = robot.res_pub = robot.token = None

    # ------------------------------------------------------------------ callbacks

    def _on_sample(self, idx: int):
        """The callback of robot ``idx``'s own input subscriber."""
        handle = self._input_handler(idx)
        return lambda sample: handle(str(sample.key_expr), sample)

    def _input_handler(self, idx: int, put: Callable[[tuple], Any] | None = None):
        """``handle(key, sample)``: counts the message and hands ``put`` its inbox item
        (``put`` returning False — the inbox full — is counted as ``queue_overflow``)."""
        counters, clock = self._robots[idx].counters, self._clock
        put = put or self._inq.put

        def handle(key: str, sample: zenoh.Sample) -> None:
            suffix = key[key.rfind("/") + 1:]
            kind = INPUTS.get(suffix)
            if kind is None:                  # joint_<something else>: not ours
                counters.incr("in_unknown_key")
                return
            counters.incr(_IN_COUNTER[suffix])
            if put((idx, kind, bytes(sample.payload), str(sample.encoding),
                    clock())) is False:
                counters.incr("queue_overflow")
        return handle

    def _on_shared_sample(self, prefix: str, put: Callable[[tuple], Any]):
        """What the worker does with a sample of a prefix's shared subscriber
        (``<prefix>/*/joint_$*``): dispatch on the robot's name to ``put``; a robot
        this agent does not watch is counted (``in_unknown_robot``) and dropped."""
        handlers = {r.cfg.name: self._input_handler(i, put)
                    for i, r in enumerate(self._robots) if r.cfg.prefix == prefix}
        counters, start = self.counters, len(prefix) + 1

        def callback(sample: zenoh.Sample) -> None:
            key = str(sample.key_expr)
            handle = handlers.get(key[start:key.rfind("/")])
            if handle is None:
                counters.incr("in_unknown_robot")
                return
            handle(key, sample)
        return callback

    def _on_query(self, idx: int, kind: str):
        def callback(query: zenoh.Query) -> None:
            try:
                self._queries.put_nowait((idx, kind, query))
            except queue.Full:
                self.counters.incr("query_overflow")
                return      # the querier gets its timeout; nothing blocks here
            self._wake()
        return callback

    def _on_matching(self, status) -> None:
        # armed by a link drop or restored states: the subscriber that (re)appears is
        # owed the current states; a fresh agent's all-normal states are not pushed
        # (late joiners query ``alarms/**``)
        if status.matching and self._rearm.is_set():
            self._republish.set()
            self._wake()

    def _on_transport(self, event) -> None:
        """Transport opened/closed (zenoh thread): flags and counters only."""
        zid, now = str(event.transport.zid), self._clock()
        with self._link_lock:
            if event.kind == zenoh.SampleKind.PUT:
                was_up = bool(self._transports)
                self._transports.add(zid)
                if not was_up and self._down_since is not None:
                    self.link["reconnects"] += 1
                    self.link["down_s"] += now - self._down_since
                    self._down_since = None
                    log.warning("link to the router is back")
                    self._republish.set()
            else:
                self._transports.discard(zid)
                if not self._transports and self._down_since is None:
                    self._down_since = now
                    self.link["drops"] += 1
                    self._rearm.set()
                    log.warning("link to the router lost; zenoh reconnects")
                    self._link_lost.set()
            self._link_cond.notify_all()
        self._wake()

    def wait_link(self, up: bool, timeout: float) -> bool:
        """Block until the link is up (or down); False after ``timeout``."""
        with self._link_cond:
            return self._link_cond.wait_for(
                lambda: (self._down_since is None and bool(self._transports)) == up,
                timeout)

    def link_status(self) -> dict:
        """``{"up", "drops", "reconnects", "down_s"}`` (down_s includes a running
        outage)."""
        with self._link_lock:
            out = dict(self.link)
            out["up"] = self._down_since is None
            if self._down_since is not None:
                out["down_s"] += self._clock() - self._down_since
        return out

    def _wake(self) -> None:
        self._inq.wake()

    # ------------------------------------------------------------------ worker

    def _run(self) -> None:
        poll = min(0.05, self.cfg.detector.publish_period / 2)
        coalesce = self.cfg.coalesce
        while not self._stop.is_set():
            # a backlog is worked off in one pipeline call per robot: batch and
            # sample-by-sample updates give identical outputs, and one call on k
            # samples costs far less than k calls (the per-call overhead dominates).
            # Shared subscribers cannot wake the worker: it polls them every
            # SHARED_POLL seconds when idle
            self._step(self._collect(coalesce, SHARED_POLL if self._shared else poll))
        # stop(): the robots' callback subscribers are gone, the shared channels still
        # hold what came before; work off what was received (a bounded number of steps:
        # a shared channel may keep filling until stop() undeclares it)
        for _ in range(2 * self.cfg.queue_size // coalesce + 2):
            items = self._collect(coalesce, 0.0)
            if not items:
                break
            self._step(items)
        left = self._inq.qsize()
        if left:
            self.counters.incr("unprocessed_at_stop", left)
            log.warning("%d received messages not processed at stop", left)

    def _collect(self, limit: int, wait: float) -> list:
        """A step's messages: the shared channels' first, then the inbox's (waiting
        up to ``wait`` s only when neither had anything)."""
        items = self._pull_shared(limit) if self._shared else []
        return items + self._inq.take(limit, 0.0 if items else wait)

    def _step(self, items: list) -> None:
        try:
            self._work(items)
        except Exception:                     # keep the agent alive; count and log
            self.counters.incr("worker_errors")
            log.exception("agent worker error")

    def _work(self, items: list) -> None:
        """One worker step on the messages taken from the input queue (and the
        queries, swaps, residuals and persistence due)."""
        if self._link_lost.is_set():
            self._link_lost.clear()
            for robot in self._robots:
                robot.force_reset = True
        self._apply_swaps()           # between two batches: atomic
        by_robot: dict[int, list] = {}
        for item in items:
            by_robot.setdefault(item[0], []).append(item)
        for idx, robot_items in by_robot.items():
            robot = self._robots[idx]
            for seg in merge_segments(self._ingest(robot, robot_items)):
                self._update(robot, seg)
        # input queue depth behind this step's batch (once a step, not a message)
        depth = self._inq.qsize()
        if depth > self.max_depth:
            self.max_depth = depth
        self._serve_queries()
        self._publish_residuals()
        if self._republish.is_set():
            self._republish.clear()
            self._publish_states()
        self._persist()

    def _ingest(self, robot: _Robot, items: list) -> list:
        """One robot's messages of this step, in arrival order: lag bookkeeping, then
        :meth:`pwmp.agent.ingest.RobotInput.take`; returns the completed segments."""
        now = self._clock()
        robot.lag_last = now - items[-1][4]
        lag = now - items[0][4]           # the oldest message of the step
        if lag > robot.lag_max:
            robot.lag_max = lag
        return robot.input.take([item[1:4] for item in items])

    def _update(self, robot: _Robot, seg) -> None:
        if seg.reset or robot.force_reset:
            robot.pipeline.reset()
            if robot.force_reset:
                robot.link_resets += 1
                robot.force_reset = False
        try:
            out = robot.pipeline.update(seg.t, seg.q, seg.tau, seg.qd)
        except Exception:
            robot.pipeline_errors += 1
            log.exception("%s: pipeline.update failed", robot.cfg.name)
            robot.pipeline.reset()
            return
        robot.processed += seg.t.shape[0]
        robot.last_t = float(seg.t[-1])
        in_domain = getattr(out, "in_domain", None)
        if in_domain is not None and np.size(in_domain):
            in_domain = np.asarray(in_domain, bool)
            if not in_domain.all():
                robot.out_of_domain += np.sum(~in_domain & robot.watched, axis=0)
        if out.events:
            for event in out.events:
                self._publish_event(robot, event)
            robot.state_dirty = True
        if np.size(out.t):
            if self.cfg.detector.full_rate_residuals:
                # in messages of at most FULL_RATE_ROWS rows: a coalesced batch can hold
                # thousands, and one large BLOCK message fragments over many batches
                t, M = np.asarray(out.t), np.asarray(out.M)
                eta, ratio = np.asarray(out.eta), np.asarray(out.ratio)
                for i in range(0, t.shape[0], FULL_RATE_ROWS):
                    j = slice(i, i + FULL_RATE_ROWS)
                    msg = wire.residual_message(t[j], M[j], eta, ratio[j])
                    self._put(robot.res_pub, wire.encode(msg, self.cfg.format))
                return
            robot.last_residual = (float(out.t[-1]), np.asarray(out.M)[-1],
                                   np.asarray(out.eta), np.asarray(out.ratio)[-1])
            robot.residual_dirty = True
            self._residual_due[robot] = None

    def _publish_event(self, robot: _Robot, event: Any) -> None:
        if hasattr(event, "faulty_axis"):
            msg = wire.localisation_message(event.to_dict())
            self._put(robot.loc_pub, wire.encode(msg, self.cfg.format))
            return
        axis = int(event.axis)
        pub = robot.alarm_pubs.get(axis)
        if pub is None:
            pub = robot.alarm_pubs[axis] = self._alarm_publisher(robot, axis)
        self._put(pub, wire.encode(wire.alarm_message(axis, event.to_dict()),
                                   self.cfg.format))

    def _publish_states(self) -> None:
        """Every axis' current state on its alarm key (``"type": "state"``): after a
        reconnect, at start with restored states, and to a subscriber appearing after
        either."""
        for robot in self._robots:
            for axis, (_, msg) in enumerate(self._current_states(robot), AXIS_BASE):
                pub = robot.alarm_pubs.get(axis)
                if pub is not None:
                    self._put(pub, wire.encode(msg, self.cfg.format))
            self.counters.incr("state_republished")

    # ------------------------------------------------------------------ output thread

    def _put(self, pub, payload: bytes, droppable: bool = False) -> None:
        """Hand one output to the publisher thread; never blocks the worker."""
        if droppable and self._outq.qsize() >= self._out_high:
            self.counters.incr("residuals_shed")
            return
        try:
            self._outq.put_nowait((pub, payload))
        except queue.Full:
            self.counters.incr("output_overflow")
            log.error("output queue full (%d): an output was dropped",
                      self.cfg.output_queue_size)

    def _out_run(self) -> None:
        while True:
            item = self._outq.get()
            if item is None:
                return
            pub, payload = item
            try:
                pub.put(payload)
                self.counters.incr("outputs_sent")
            except Exception:
                self.counters.incr("output_errors")
                log.exception("publish failed")

    # ------------------------------------------------------------------ reload

    def _loader_run(self) -> None:
        while not self._stop.is_set():
            try:
                idx, query = self._reload_q.get(timeout=0.1)
            except queue.Empty:
                continue
            robot = self._robots[idx]
            try:
                pipeline = self._factory(robot.cfg, self.cfg)
                if int(pipeline.n_axes) != robot.n_axes:
                    raise _Incompatible(f"the new model has {pipeline.n_axes} axes, "
                                        f"the robot {robot.n_axes}")
                result = (idx, pipeline, None, None, query)
            except _Incompatible as exc:
                result = (idx, None, "incompatible", str(exc), query)
            except Exception as exc:
                log.debug("reload of %s failed", robot.cfg.name, exc_info=True)
                result = (idx, None, _reload_reason(exc), str(exc), query)
            self._swaps.put(result)
            self._wake()

    def _apply_swaps(self) -> None:
        if not self._swaps.queue:     # unlocked peek; the loader wakes us after a put
            return
        while True:
            try:
                idx, pipeline, reason, detail, query = self._swaps.get_nowait()
            except queue.Empty:
                return
            robot = self._robots[idx]
            old_id = str(getattr(robot.pipeline, "model_id", ""))
            if pipeline is not None:
                try:        # alarms the operator has not seen go away carry over
                    state_file.restore_states(pipeline,
                                              state_file.capture_states(robot.pipeline))
                except Exception:
                    log.warning("%s: alarm states not carried over", robot.cfg.name,
                                exc_info=True)
                robot.pipeline = pipeline
                robot.watch(pipeline)
                robot.input.joiner.params = sample_join(robot.join, pipeline)
                robot.reloads += 1
                robot.force_reset = False     # the new pipeline starts empty anyway
                log.info("%s: model reloaded %s -> %s", robot.cfg.name, old_id,
                         getattr(pipeline, "model_id", ""))
                reply = {"v": wire.WIRE_SCHEMA, "ok": True, "previous": old_id,
                         "model_id": str(getattr(pipeline, "model_id", ""))}
            else:
                robot.reload_rejected[reason] += 1
                robot.last_reload_error = f"{reason}: {detail}"
                log.error("%s: reload rejected (%s), keeping model %s: %s",
                          robot.cfg.name, reason, old_id, detail)
                reply = {"v": wire.WIRE_SCHEMA, "ok": False, "reason": reason,
                         "detail": detail, "model_id": old_id}
            if query is not None:
                with query:
                    query.reply(robot.cfg.key("agent/reload"),
                                wire.encode(reply, self.cfg.format),
                                encoding=self._encoding)

    # ------------------------------------------------------------------ persistence

    def _load_state(self) -> dict:
        if self.cfg.state_file is None:
            return {}
        try:
            return state_file.load_state(self.cfg.state_file)
        except state_file.StateFileError as exc:
            self.state_errors.append(exc.reason)
            log.error("%s; starting with fresh alarm states", exc)
            return {}

    def _restore(self, robot: _Robot, saved: dict) -> None:
        entry = saved.get(f"{robot.cfg.prefix}/{robot.cfg.name}")
        if entry is None:
            return
        try:
            state_file.restore_states(robot.pipeline, entry["axes"],
                                      str(self.cfg.state_file))
        except state_file.StateFileError as exc:
            self.state_errors.append(exc.reason)
            log.error("%s: %s", robot.cfg.name, exc)
            return
        robot.restored_axes = robot.n_axes
        log.info("%s: alarm states restored from %s", robot.cfg.name,
                 self.cfg.state_file)

    def _state_doc(self) -> dict:
        return {f"{r.cfg.prefix}/{r.cfg.name}": {
                    "model_id": str(getattr(r.pipeline, "model_id", "")),
                    "axes": state_file.capture_states(r.pipeline)}
                for r in self._robots}

    def _persist(self) -> None:
        if self.cfg.state_file is None or not any(r.state_dirty for r in self._robots):
            return
        doc = self._state_doc()
        for r in self._robots:
            r.state_dirty = False
        with self._persist_lock:
            self._persist_doc = doc
        self._persist_ev.set()

    def _persist_run(self) -> None:
        while not self._stop.is_set():
            if self._persist_ev.wait(0.1):
                self._persist_ev.clear()
                self._flush_state()

    def _flush_state(self) -> None:
        with self._persist_lock:
            doc, self._persist_doc = self._persist_doc, None
            if doc is None:
                return
            try:
                state_file.save_state(self.cfg.state_file, doc)
                self.state_saves += 1
            except (OSError, ValueError) as exc:
                self.state_errors.append(f"save: {exc}")
                log.error("cannot save alarm states to %s: %s", self.cfg.state_file,
                          exc)

    def _publish_residuals(self) -> None:
        if not self._residual_due:
            return
        now = self._clock()
        period = self.cfg.detector.publish_period
        for robot in list(self._residual_due):   # the robots with new rows only
            if robot.residual_dirty and now - robot.residual_sent_at >= period:
                msg = wire.residual_message(*robot.last_residual)
                self._put(robot.res_pub, wire.encode(msg, self.cfg.format),
                          droppable=True)
                robot.residual_sent_at, robot.residual_dirty = now, False
                del self._residual_due[robot]

    # ------------------------------------------------------------------ queries

    def _serve_queries(self) -> None:
        if not self._queries.queue:   # unlocked peek; callbacks wake us after a put
            return
        while True:
            try:
                idx, kind, query = self._queries.get_nowait()
            except queue.Empty:
                return
            robot = self._robots[idx]
            fmt = self.cfg.format
            if query.parameters.get("format") in wire.FORMATS:
                fmt = query.parameters.get("format")
            enc = zenoh.Encoding(wire.FORMATS[fmt])
            key = robot.cfg.key(f"agent/{kind}")
            if kind in WRITES and str(query.key_expr) != key:
                # a wildcard query (robots/**, robots/*/agent/ack) reaches every
                # queryable it intersects: it must not ack, reset or reload anything
                with query:
                    self._refuse(robot, kind, query, fmt, enc,
                                 f"a {kind} must be sent to {key} exactly, not to "
                                 f"{query.key_expr}")
                continue
            if kind == "reload":              # answered once the loader is done
                try:
                    self._reload_q.put_nowait((idx, query))
                except queue.Full:
                    self.counters.incr("reload_overflow")
                    _drop_query(query)
                continue
            with query:                       # finalised even if a reply fails
                if kind == "status":
                    query.reply(robot.cfg.key("agent/status"),
                                wire.encode(self._status(robot), fmt), encoding=enc)
                    continue
                if kind in COMMANDS:
                    self._command(robot, kind, query, fmt, enc)
                    continue
                asked = zenoh.KeyExpr(str(query.key_expr))
                for key, msg in self._current_states(robot):
                    if asked.intersects(key):
                        query.reply(key, wire.encode(msg, fmt), encoding=enc)

    def _drop_queries(self) -> None:
        while True:
            try:
                _, _, query = self._queries.get_nowait()
            except queue.Empty:
                return
            _drop_query(query)

    def _refuse(self, robot: _Robot, kind: str, query: zenoh.Query, fmt: str,
                enc: zenoh.Encoding, why: str, by: str = "unknown") -> None:
        """Answer a state-changing query (command, reload) with an error reply,
        counted in ``status.commands.rejected`` and logged."""
        robot.commands_rejected += 1
        log.warning("%s: %s query on %s by %s refused: %s", robot.cfg.name, kind,
                    query.key_expr, by, why)
        query.reply_err(wire.encode(wire.command_error(kind, why), fmt), encoding=enc)

    def _command(self, robot: _Robot, kind: str, query: zenoh.Query, fmt: str,
                 enc: zenoh.Encoding) -> None:
        """An operator's ``agent/ack`` or ``agent/reset`` query (``?axis=S;by=NAME``,
        ``axis`` required: ``S``, ``S,T,…`` or ``all``): applies :meth:`Detector.ack` /
        ``reset`` at :meth:`_command_time`, publishes the resulting "acked"/"reset"
        events on the alarm keys, and replies with the changed axes and every axis'
        state. A bad parameter or a pipeline without alarm commands gets an error reply
        (:meth:`_refuse`)."""
        by = query.parameters.get("by") or "unknown"
        try:
            apply = getattr(robot.pipeline, COMMANDS[kind], None)
            if apply is None:
                raise ValueError(f"this robot's pipeline has no alarm {kind}")
            axes = wire.command_axes(query.parameters.get("axis"), robot.n_axes)
        except ValueError as exc:
            self._refuse(robot, kind, query, fmt, enc, str(exc), by)
            return
        t = self._command_time(robot)
        events = [e for axis in axes for e in apply(axis, t)]
        for event in events:
            self._publish_event(robot, event)
        if events:
            robot.state_dirty = True
        robot.commands[kind] += 1
        log.info("%s: %s axes %s by %s: %d changed", robot.cfg.name, kind, axes, by,
                 len(events))
        msg = wire.command_reply(kind, by, sorted({int(e.axis) for e in events}),
                                 [body for _, body in self._current_states(robot)])
        query.reply(robot.cfg.key(f"agent/{kind}"), wire.encode(msg, fmt), encoding=enc)

    @staticmethod
    def _command_time(robot: _Robot) -> float:
        """The time an operator command is stamped with: the latest sample's, or —
        before any sample, e.g. acknowledging a restored alarm right after a restart —
        the latest time in the alarm states, so that it never precedes the alarm."""
        times = [robot.last_t]
        for state in robot.pipeline.states:
            for name in ("since", "active_since"):
                v = getattr(state, name, None)
                if v is not None:
                    times.append(float(v))
        return max(times)

    def _current_states(self, robot: _Robot) -> list[tuple[str, dict]]:
        out = []
        for i, state in enumerate(robot.pipeline.states):
            axis = i + AXIS_BASE
            body = {k: _plain_enum(v) for k, v in _state_dict(state).items()}
            if "state" not in body and "condition" in body:
                body["state"] = body["condition"]     # pwmp.models.core.detector.AxisAlarmState
            body["type"] = "state"
            out.append((wire.axis_key(robot.cfg.prefix, robot.cfg.name, axis),
                        wire.alarm_message(axis, body)))
        return out

    def _status(self, robot: _Robot) -> dict:
        c = robot.counters.snapshot()
        c_all = self.counters.snapshot()
        j = robot.input.joiner.counts
        return {
            "v": wire.WIRE_SCHEMA,
            "robot": robot.cfg.name,
            "model_id": str(getattr(robot.pipeline, "model_id", "")),
            "uptime_s": self._clock() - self._started_at,
            "samples": {
                "in": {k: c.get(f"in_{k}", 0) for k in INPUTS.values()},
                "unknown_key": c.get("in_unknown_key", 0),
                "unknown_robot": c_all.get("in_unknown_robot", 0),
                "joined": j["joined"],
                "direct": j["direct"],
                "processed": robot.processed,
                "rejected": dict(robot.input.rejected),
                "dropped": j["dropped"],
                "pending": j["pending"],
                "gaps": j["gaps"],
                "segments": j["segments"],
                "queue_overflow": c.get("queue_overflow", 0),
                "out_of_domain": [None if a in robot.unmonitored else int(n) for a, n
                                  in enumerate(robot.out_of_domain, AXIS_BASE)],
                "pipeline_errors": robot.pipeline_errors,
                "link_resets": robot.link_resets,
            },
            "lag_s": {"last": robot.lag_last, "max": robot.lag_max},
            "queue": {"depth": self._inq.qsize(), "capacity": self.cfg.queue_size,
                      "max_depth": self.max_depth},
            "output": {"depth": self._outq.qsize(),
                       "capacity": self.cfg.output_queue_size,
                       "sent": c_all.get("outputs_sent", 0),
                       "residuals_shed": c_all.get("residuals_shed", 0),
                       "overflow": c_all.get("output_overflow", 0),
                       "errors": c_all.get("output_errors", 0)},
            "link": self.link_status(),
            "errors": {"worker": c_all.get("worker_errors", 0),
                       "shared_input": c_all.get("shared_input_errors", 0),
                       "query_overflow": c_all.get("query_overflow", 0),
                       "reload_overflow": c_all.get("reload_overflow", 0)},
            "commands": {**robot.commands, "rejected": robot.commands_rejected},
            "model": {"reloads": robot.reloads,
                      "reload_rejected": dict(robot.reload_rejected),
                      "last_reload_error": robot.last_reload_error},
            "state_file": {"path": None if self.cfg.state_file is None
                           else str(self.cfg.state_file),
                           "restored_axes": robot.restored_axes,
                           "saves": self.state_saves,
                           "errors": list(self.state_errors[-5:])},
            "axes": [msg for _, msg in self._current_states(robot)],
        }


GAP_PERIODS = 1.5
"""A step longer than this many sample periods of the robot's model is a gap."""


def sample_join(join: JoinParams, pipeline) -> JoinParams:
    """``join`` with ``max_gap`` capped at :data:`GAP_PERIODS` sample periods of the
    pipeline's model (when it has one): the feature stencils assume the model's fixed
    period, so one missing sample must reset the derivative buffers (a gap, counted)
    rather than feed them a wrong spacing — which spikes q̈, the residual, and raises
    false alarms. Pipelines without a model keep ``join`` as it is."""
    dt = getattr(getattr(getattr(pipeline, "model", None), "features", None), "dt", None)
    if dt is None or not dt > 0 or join.max_gap <= GAP_PERIODS * dt:
        return join
    return dataclasses.replace(join, max_gap=GAP_PERIODS * float(dt))


def shared_prefixes(cfg: AgentConfig) -> set[str]:
    """The prefixes whose robots share one input subscriber (``agent.subscribe``)."""
    if cfg.subscribe == "robot":
        return set()
    counts = Counter(r.prefix for r in cfg.robots)
    return {p for p, n in counts.items() if cfg.subscribe == "prefix" or n >= SHARED_FROM}


class _Incompatible(Exception):
    """A reloaded pipeline that does not fit the robot (other axis count)."""


def _drop_query(query: Any) -> None:
    try:
        query.drop()
    except Exception:  # already finalised: nothing to do
        log.debug("query.drop failed", exc_info=True)


def _undeclare(entity: Any) -> None:
    try:
        entity.undeclare()
    except Exception:  # undeclaring after session close is a no-op
        log.debug("undeclare failed", exc_info=True)
