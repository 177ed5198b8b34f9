"""The agent's bus shell: the one module that owns the zenoh session's entities, the
threads and the clock. What it does with a message is the worker's
(:class:`pwmp.agent.worker.AgentWorker`, zenoh-free).

Threads and ownership (see ``docs/zenoh-notes.md`` for the zenoh facts behind them):

- zenoh callbacks (subscribers, queryables) only copy the payload bytes into the
  bounded :class:`pwmp.agent.inbox.Inbox` (queries into
  :class:`pwmp.agent.queries.QueryDesk`); a full box is counted (``queue_overflow``), never waited on, and callbacks never call
  zenoh. Robots under a shared prefix (``agent.subscribe``) have one subscriber on a
  FIFO channel instead, which the worker thread reads itself;
- one worker thread takes what is queued (up to ``coalesce`` messages a step) and hands
  it to :meth:`AgentWorker.step` (one ``pipeline.update`` per robot and run), then
  answers the queries, publishes the due residuals and the states owed after a
  reconnect. Pipelines and joiners are touched by that thread alone;
- one publisher thread (:class:`pwmp.agent.outbox.Outbox`) owns every ``put``;
- a loader thread builds a new pipeline on reload (SIGHUP or the ``agent/reload``
  query); the worker swaps it in between two batches, or keeps the old one and counts
  the reason when the new file is unusable;
- a persister thread (:class:`pwmp.agent.persist.StatePersister`) writes the alarm
  states after transitions;
- zenoh's transport events and the alarm publishers' matching listeners set flags in
  :class:`pwmp.agent.link.LinkMonitor`;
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

import logging
import threading
import time
from collections import Counter
from collections.abc import Callable
from typing import Any, Self

import zenoh

from pwmp.agent import wire
from pwmp.agent.config import SHARED_FROM, AgentConfig, RobotConfig, ZenohSettings
from pwmp.agent.counters import AXIS_BASE, Counters
from pwmp.agent.inbox import Inbox
from pwmp.agent.link import LinkMonitor
from pwmp.agent.loader import Loader
from pwmp.agent.outbox import Outbox
from pwmp.agent.persist import StatePersister
from pwmp.agent.queries import KINDS, QueryDesk
from pwmp.agent.shared_input import SharedInput
from pwmp.agent.delivery import query_status
from pwmp.agent.status import BusFigures, QueueStatus, robot_status
from pwmp.agent.ros2 import CDR
from pwmp.agent.worker import (AgentWorker, Output, input_handler,
                                ros2_input_handler)

log = logging.getLogger("pwmp.agent")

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
    """``RobotPipeline(load_model(robot.model))`` with the alarm timing and latching of
    ``[detector]`` (``cfg.detector.alarms``; the pipeline reads nothing else of it)."""
    from pwmp.models.core.modelfile import load_model
    from pwmp.models.core.pipeline import RobotPipeline

    return RobotPipeline(load_model(robot.model), alarm_params=cfg.detector.alarms)


def shared_prefixes(cfg: AgentConfig) -> set[str]:
    """The prefixes whose robots share one input subscriber (``agent.subscribe``);
    ROS 2 robots (``ros2`` set) always have their own."""
    if cfg.subscribe == "robot":
        return set()
    counts = Counter(r.prefix for r in cfg.robots if r.ros2 is None)
    return {p for p, n in counts.items()
            if cfg.subscribe == "prefix" or n >= SHARED_FROM}


class RobotBus:
    """One robot's zenoh side: its input counters (written by callbacks), its
    publishers by key, its callback entities (undeclared first) and liveliness token."""

    __slots__ = ("cfg", "counters", "pubs", "entities", "token")

    def __init__(self, robot: RobotConfig):
        self.cfg = robot
        self.counters = Counters()
        self.pubs: dict[str, zenoh.Publisher] = {}
        self.entities: list = []
        self.token = None


class AgentRuntime:
    """Zenoh I/O around one pipeline per robot.

    Parameters
    ----------
    cfg : AgentConfig
    pipeline_factory : callable(RobotConfig, AgentConfig) -> Pipeline, optional
        Builds each robot's :class:`pwmp.models.core.pipeline.Pipeline`; defaults to
        :func:`default_pipeline_factory`.
    clock : callable() -> float
        Monotonic seconds, for uptime, lag and the residual rate limit.

    Attributes
    ----------
    worker : AgentWorker
        The zenoh-free worker; :meth:`start` adds one robot per ``cfg.robots``.
    counters : Counters
        Agent-wide counters (outputs, errors, overflows).
    """

    def __init__(self, cfg: AgentConfig, pipeline_factory: Callable | None = None, *,
                 clock: Callable[[], float] = time.monotonic):
        self.cfg = cfg
        self._factory = pipeline_factory or default_pipeline_factory
        self._clock = clock
        self.counters = Counters()
        self.worker = AgentWorker(cfg)
        self.max_depth = 0
        self._inq = Inbox(cfg.queue_size)
        self._out = Outbox(cfg.output_queue_size, self.counters)
        self._link = LinkMonitor(clock, self._inq.wake)
        self._persister = StatePersister(cfg.state_file)
        self._loader = Loader(self._factory, cfg, self.worker, self._inq.wake)
        self._queries = QueryDesk(self.worker, cfg.format, self.counters, self._status,
                                  self._loader.request, self._publish, self._inq.wake)
        self._stop = threading.Event()
        self._closing = threading.Event()               # stop() or a failed start()
        self._worker: threading.Thread | None = None
        self._metrics = None            # the Prometheus endpoint ([metrics] port)
        self._threads: list[threading.Thread] = []
        self._session: zenoh.Session | None = None
        self._robots: list[RobotBus] = []
        self._started_at = 0.0
        self._encoding = zenoh.Encoding(wire.FORMATS[cfg.format])
        self._session_entities: list = []
        self._shared = SharedInput(self.counters, self._closing)

    # ------------------------------------------------------------------ lifecycle

    def start(self, session: zenoh.Session) -> AgentRuntime:
        """Build pipelines, declare every entity on ``session``, start the threads."""
        if self._worker is not None:
            raise RuntimeError("AgentRuntime already started")
        self._session = session
        self._started_at = self._clock()
        saved = self._persister.load()
        shared = shared_prefixes(self.cfg)
        try:
            for robot_cfg in self.cfg.robots:
                idx = self.worker.add(robot_cfg, self._factory(robot_cfg, self.cfg))
                self._persister.restore(self.worker.robots[idx], saved)
                self._robots.append(RobotBus(robot_cfg))
                self._declare(idx, own_input=robot_cfg.ros2 is not None
                              or robot_cfg.prefix not in shared)
            for prefix in sorted(shared):
                # a ROS 2 robot's bridge key (<prefix>/<robot>/joint_states) also
                # matches the shared subscriber: its own subscriber takes it
                self._shared.declare(session, prefix, self.cfg.queue_size, {
                    r.cfg.name: (self._input_handler(i, self._shared.put)
                                 if r.cfg.ros2 is None else _elsewhere)
                    for i, r in enumerate(self._robots) if r.cfg.prefix == prefix})
            if self.cfg.zenoh.mode != "router":
                self._session_entities.append(
                    session.info.declare_transport_events_listener(
                        self._link.on_transport, history=True))
        except BaseException:
            self._closing.set()
            for entity in self._session_entities:
                _undeclare(entity)
            self._session_entities.clear()
            self._shared.undeclare(_undeclare)
            self._shared.clear()
            self._undeclare_all()
            self._robots.clear()
            self.worker.robots.clear()
            self._session = None
            raise
        if any(r.counters.restored_axes for r in self.worker.robots):
            self._link.republish.set()   # announce the restored states, now and to
            self._link.rearm.set()       # subscribers that match later
        self._worker = threading.Thread(target=self._run, name="pwmp-agent-worker",
                                        daemon=True)
        self._worker.start()
        for name, target in (("pwmp-agent-publisher", self._out.run),
                             ("pwmp-agent-loader",
                              lambda: self._loader.run(self._stop)),
                             ("pwmp-agent-persister",
                              lambda: self._persister.run(self._stop))):
            thread = threading.Thread(target=target, name=name, daemon=True)
            thread.start()
            self._threads.append(thread)
        if self.cfg.metrics.port is not None:   # prometheus_client only when asked for
            from pwmp.agent.bridges.metrics import StatusCollector, serve

            m = self.cfg.metrics
            self._metrics, _ = serve(StatusCollector(self._statuses), m.port, m.address)
        return self

    def stop(self, timeout: float = 5.0) -> None:
        """Undeclare everything and stop the threads (each bounded by ``timeout``)."""
        if self._metrics is not None:
            self._metrics.shutdown()
            self._metrics = None
        self._closing.set()
        for entity in self._session_entities:
            _undeclare(entity)
        self._session_entities.clear()
        for robot in self._robots:           # no more callbacks from here on
            for entity in robot.entities:
                _undeclare(entity)
            robot.entities.clear()
        self._stop.set()
        self._inq.wake()
        if self._worker is not None:         # it works off what was received first
            self._worker.join(timeout)
            if self._worker.is_alive():
                log.error("worker did not stop within %.1f s", timeout)
        self._shared.undeclare(_undeclare)   # channels, not callbacks: safe after
        self._out.close(timeout)             # after every queued output
        if self._worker is not None and not self._worker.is_alive():
            try:                                  # the last warm-up estimate
                self._persister.offer(self.worker, final=True)
            except Exception:                     # never keeps stop() from finishing
                log.exception("final state document not built")
        self._persister.wake()
        for thread in self._threads:
            thread.join(timeout)
            if thread.is_alive():
                log.error("%s did not stop within %.1f s", thread.name, timeout)
        self._persister.flush()
        self._queries.drop_all()
        self._loader.drop_all()              # reload queries never answered
        self._undeclare_all()

    def request_reload(self, robot: str | None = None) -> None:
        """Reload the model of ``robot`` (every robot when None), e.g. on SIGHUP.
        Safe from a signal handler: it only queues the request."""
        for idx, r in enumerate(self._robots):
            if (robot is None or r.cfg.name == robot) and not self._loader.request(idx):
                self.counters.incr("reload_overflow")

    def publishers(self, robot: str) -> dict[str, zenoh.Publisher]:
        """The output publishers of ``robot`` by key (for matching checks)."""
        for r in self._robots:
            if r.cfg.name == robot:
                return dict(r.pubs)
        raise KeyError(robot)

    def wait_link(self, up: bool, timeout: float) -> bool:
        """Block until the link is up (or down); False after ``timeout``."""
        return self._link.wait(up, timeout)

    def link_status(self) -> dict:
        """``{"drops", "reconnects", "down_s", "up"}`` (down_s includes a running
        outage)."""
        return self._link.status().to_dict()

    def __enter__(self) -> Self:
        return self

    def __exit__(self, *exc) -> None:
        self.stop()

    # ------------------------------------------------------------------ declare

    def _declare(self, idx: int, own_input: bool = True) -> None:
        s, robot = self._session, self._robots[idx]
        key = robot.cfg.key
        # one subscriber for the three input keys: each callback subscriber gets its
        # own Python thread, so two subscribers would hand samples to the queue in a
        # racy order (a fast replay then looks like badly skewed streams to the join);
        # one subscriber keeps the order in which the link delivered them. Robots
        # under a shared prefix get theirs from the prefix's subscriber (start()).
        ros2 = self.worker.robots[idx].cfg.ros2     # joint names resolved
        if own_input:
            handle = self._input_handler(idx)
            robot.entities.append(s.declare_subscriber(
                key("joint_$*") if ros2 is None else ros2.input_key,
                lambda sample: handle(str(sample.key_expr), sample)))
        for kind in KINDS:
            robot.entities.append(s.declare_queryable(
                self._queries.key_expr(idx, kind), self._queries.callback(idx, kind)))
        for a in range(AXIS_BASE, AXIS_BASE + self.worker.robots[idx].n_axes):
            pub = self._alarm_publisher(idx, a)
            # a subscriber appearing (SCADA starting, or back after a router restart)
            # gets every axis' current state
            robot.entities.append(pub.declare_matching_listener(self._link.on_matching))
        robot.pubs[key("localisation")] = s.declare_publisher(
            key("localisation"), encoding=self._encoding,
            congestion_control=zenoh.CongestionControl.BLOCK,
            reliability=zenoh.Reliability.RELIABLE, priority=zenoh.Priority.DATA_HIGH)
        full = self.cfg.detector.full_rate_residuals   # every row, nothing dropped
        robot.pubs[key("residuals")] = s.declare_publisher(
            key("residuals"), encoding=self._encoding,
            congestion_control=(zenoh.CongestionControl.BLOCK if full
                                else zenoh.CongestionControl.DROP),
            priority=zenoh.Priority.DATA_LOW)
        if ros2 is not None and ros2.diagnostics_key:
            robot.pubs[ros2.diagnostics_key] = s.declare_publisher(
                ros2.diagnostics_key, encoding=zenoh.Encoding(CDR),
                congestion_control=zenoh.CongestionControl.BLOCK,
                reliability=zenoh.Reliability.RELIABLE)
        robot.token = s.liveliness().declare_token(key("agent/alive"))

    def _alarm_publisher(self, idx: int, axis: int,
                         key: str | None = None) -> zenoh.Publisher:
        """The publisher of one axis' alarm key (or of its other per-axis ``key``,
        ``domain/axisS``), declared now."""
        key = key or self.worker.robots[idx].alarm_key(axis)
        pub = self._robots[idx].pubs[key] = self._session.declare_publisher(
            key, encoding=self._encoding,
            congestion_control=zenoh.CongestionControl.BLOCK,
            reliability=zenoh.Reliability.RELIABLE, priority=zenoh.Priority.DATA_HIGH)
        return pub

    def _undeclare_all(self) -> None:
        for robot in self._robots:
            for entity in (*robot.entities, *robot.pubs.values(), robot.token):
                if entity is not None:
                    _undeclare(entity)
            robot.entities.clear()
            robot.pubs.clear()
            robot.token = None

    # ------------------------------------------------------------------ callbacks

    def _input_handler(self, idx: int, put: Callable[[tuple], Any] | None = None):
        """``handle(key, sample)`` of robot ``idx``
        (:func:`pwmp.agent.worker.input_handler` into the inbox, or ``put``)."""
        make = (input_handler if self._robots[idx].cfg.ros2 is None
                else ros2_input_handler)
        return make(idx, self._robots[idx].counters, put or self._inq.put, self._clock)

    # ------------------------------------------------------------------ worker thread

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
        items = self._shared.pull(limit) if self._shared else []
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
        worker, link = self.worker, self._link
        if link.lost.is_set():
            link.lost.clear()
            worker.link_lost()
        self._loader.apply_swaps()     # between two batches: atomic
        for out in worker.step(items, self._clock()):
            self._publish(out)
        # input queue depth behind this step's batch (once a step, not a message)
        depth = self._inq.qsize()
        if depth > self.max_depth:
            self.max_depth = depth
        self._queries.serve()
        for out in worker.due_residuals(self._clock()):
            self._publish(out)
        if link.republish.is_set():
            link.republish.clear()
            for idx in range(len(worker.robots)):
                for out in worker.current_states(idx):
                    self._publish(out)
                self.counters.incr("state_republished")
        self._persister.offer(worker)

    def _publish(self, out: Output) -> None:
        """Encode ``out`` and hand it to the publisher thread (an alarm key not
        declared at start gets its publisher now)."""
        pub = self._robots[out.robot].pubs.get(out.key)
        if pub is None:     # only per-axis keys can be new: the others are declared
            pub = self._alarm_publisher(out.robot, int(out.message["axis"]), out.key)
        self._out.put(pub, out.payload(self.cfg.format), out.droppable)

    # ------------------------------------------------------------------ status

    def _statuses(self) -> dict:
        """Every robot's status as its queryable answers it, for a Prometheus scrape:
        the scrape thread reads what the worker publishes, never its counters."""
        return {r.cfg.name: query_status(self._session, f"{r.cfg.prefix}/{r.cfg.name}",
                                          2.0)
                for r in self._robots}

    def _status(self, idx: int) -> dict:
        """Robot ``idx``'s ``agent/status`` reply
        (:func:`pwmp.agent.status.robot_status`)."""
        cfg = self.cfg
        return robot_status(self.worker, idx, BusFigures(
            robot_in=self._robots[idx].counters.snapshot(),
            agent=self.counters.snapshot(),
            uptime_s=self._clock() - self._started_at,
            queue=QueueStatus(self._inq.qsize(), cfg.queue_size, self.max_depth),
            output_depth=self._out.qsize(), output_capacity=cfg.output_queue_size,
            link=self._link.status(),
            state_file=None if cfg.state_file is None else str(cfg.state_file),
            state_saves=self._persister.saves, state_errors=self._persister.errors,
        )).to_dict()


def _elsewhere(key: str, sample: Any) -> None:
    """A shared subscriber's sample of a robot with its own subscriber: taken there."""


def _undeclare(entity: Any) -> None:
    try:
        entity.undeclare()
    except Exception:  # undeclaring after session close is a no-op
        log.debug("undeclare failed", exc_info=True)
