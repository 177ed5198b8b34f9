"""The agent's bus side: the one module that touches zenoh and the clock.

Threads and ownership (see ``docs/zenoh-notes.md`` for the zenoh facts behind them):

- zenoh callbacks (subscribers, queryables) only copy the payload bytes into a bounded
  ``queue.Queue`` with ``put_nowait``; a full queue is counted (``queue_overflow``),
  never waited on, and callbacks never call zenoh;
- one worker thread drains the queue: decode (:mod:`agent.wire`), join
  (:mod:`agent.join`), ``pipeline.update``, publish, answer queries. Pipelines, joiners
  and publishers are touched by that thread alone;
- :meth:`AgentRuntime.stop` undeclares callback entities first (zenoh-python can hang at
  exit when a callback subscriber stays declared), then stops the worker, drops the
  queries still queued, undeclares publishers and the liveliness token.

Usage::

    with zenoh.open(build_zenoh_config(cfg.zenoh)) as session:
        with AgentRuntime(cfg).start(session):
            stop_event.wait()
"""

from __future__ import annotations

import argparse
import dataclasses
import enum
import gc
import importlib
import logging
import queue
import signal
import sys
import threading
import time
from collections.abc import Callable
from typing import Any, Self

import numpy as np
import zenoh

from agent import wire
from agent.config import AgentConfig, RobotConfig, ZenohSettings
from agent.counters import Counters
from agent.join import Joiner
from agent.wire import WireError

log = logging.getLogger("pwmp.agent")

AXIS_BASE = 1
"""Axes are numbered from 1 on the bus, as in :mod:`agent.detector`."""

INPUTS = {"joint_states": "state", "joint_torques": "torque", "joint_samples": "sample"}
_WAKE = object()


def build_zenoh_config(settings: ZenohSettings) -> zenoh.Config:
    """A ``zenoh.Config`` from the file (if any) with the agent's settings inserted."""
    cfg = (zenoh.Config.from_file(str(settings.config_file))
           if settings.config_file is not None else zenoh.Config())
    for key, value in settings.json5_items():
        cfg.insert_json5(key, value)
    return cfg


def default_pipeline_factory(robot: RobotConfig, cfg: AgentConfig):
    """``RobotPipeline(load_model(robot.model), cfg.detector)``."""
    from agent.pipeline import RobotPipeline
    from models.modelfile import load_model

    return RobotPipeline(load_model(robot.model), cfg.detector)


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
        self.joiner = Joiner(cfg.join)
        self.counters = Counters()      # written by callbacks (in) and worker
        self.rejected: dict[str, int] = {}
        self.out_of_domain = np.zeros(self.n_axes, dtype=np.int64)
        self.processed = 0
        self.pipeline_errors = 0
        self.lag_last = 0.0
        self.lag_max = 0.0
        self.last_residual: tuple | None = None
        self.residual_sent_at = -np.inf
        self.residual_dirty = False
        self.alarm_pubs: dict[int, zenoh.Publisher] = {}
        self.loc_pub = self.res_pub = None
        self.entities: list = []        # callback entities, undeclared first
        self.token = None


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
        self._inq: queue.Queue = queue.Queue(maxsize=cfg.queue_size)
        self._queries: queue.Queue = queue.Queue(maxsize=256)
        self._stop = threading.Event()
        self._worker: threading.Thread | None = None
        self._session: zenoh.Session | None = None
        self._robots: list[_Robot] = []
        self._started_at = 0.0
        self._encoding = zenoh.Encoding(wire.FORMATS[cfg.format])
        self.counters = Counters()

    # ------------------------------------------------------------------ lifecycle

    def start(self, session: zenoh.Session) -> AgentRuntime:
        """Build pipelines, declare every entity on ``session``, start the worker."""
        if self._worker is not None:
            raise RuntimeError("AgentRuntime already started")
        self._session = session
        self._started_at = self._clock()
        try:
            for robot_cfg in self.cfg.robots:
                robot = _Robot(robot_cfg, self._factory(robot_cfg, self.cfg), self.cfg)
                self._robots.append(robot)
                self._declare(len(self._robots) - 1, robot)
        except BaseException:
            self._undeclare_all()
            raise
        self._worker = threading.Thread(target=self._run, name="pwmp-agent-worker",
                                        daemon=True)
        self._worker.start()
        return self

    def stop(self, timeout: float = 5.0) -> None:
        """Undeclare everything and stop the worker (bounded by ``timeout``)."""
        for robot in self._robots:           # no more callbacks from here on
            for entity in robot.entities:
                _undeclare(entity)
            robot.entities.clear()
        self._stop.set()
        self._wake()
        if self._worker is not None:
            self._worker.join(timeout)
            if self._worker.is_alive():
                log.error("worker did not stop within %.1f s", timeout)
        self._drop_queries()
        self._undeclare_all()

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

    def _declare(self, idx: int, robot: _Robot) -> None:
        s, key = self._session, robot.cfg.key
        # one subscriber for the three input keys: each callback subscriber gets its
        # own Python thread, so two subscribers would hand samples to the queue in a
        # racy order (a fast replay then looks like badly skewed streams to the join);
        # one subscriber keeps the order in which the link delivered them
        robot.entities.append(s.declare_subscriber(
            key("joint_$*"), self._on_sample(idx)))
        robot.entities.append(s.declare_queryable(
            key("alarms/**"), self._on_query(idx, "alarms")))
        robot.entities.append(s.declare_queryable(
            key("agent/status"), self._on_query(idx, "status")))
        for a in range(AXIS_BASE, AXIS_BASE + robot.n_axes):
            robot.alarm_pubs[a] = self._alarm_publisher(robot, a)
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
        counters, clock, inq = self._robots[idx].counters, self._clock, self._inq

        def callback(sample: zenoh.Sample) -> None:
            key = str(sample.key_expr)
            kind = INPUTS.get(key[key.rfind("/") + 1:])
            if kind is None:                  # joint_<something else>: not ours
                counters.incr("in_unknown_key")
                return
            counters.incr(f"in_{kind}")
            item = (idx, kind, bytes(sample.payload), str(sample.encoding), clock())
            try:
                inq.put_nowait(item)
            except queue.Full:
                counters.incr("queue_overflow")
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

    def _wake(self) -> None:
        try:
            self._inq.put_nowait(_WAKE)
        except queue.Full:
            pass            # the worker is busy and will look at the queries anyway

    # ------------------------------------------------------------------ worker

    def _run(self) -> None:
        poll = min(0.05, self.cfg.detector.publish_period / 2)
        coalesce = self.cfg.coalesce
        while not self._stop.is_set():
            try:
                items = [self._inq.get(timeout=poll)]
            except queue.Empty:
                items = []
            # a backlog is worked off in one pipeline call per robot: batch and
            # sample-by-sample updates give identical outputs, and one call on k
            # samples costs far less than k calls (the per-call overhead dominates)
            while items and len(items) < coalesce:
                try:
                    items.append(self._inq.get_nowait())
                except queue.Empty:
                    break
            try:
                segments: dict[int, list] = {}
                for item in items:
                    if item is not _WAKE:
                        idx, segs = self._process(*item)
                        segments.setdefault(idx, []).extend(segs)
                for idx, segs in segments.items():
                    for seg in merge_segments(segs):
                        self._update(self._robots[idx], seg)
                self._serve_queries()
                self._publish_residuals()
            except Exception:                 # keep the agent alive; count and log
                self.counters.incr("worker_errors")
                log.exception("agent worker error")

    def _process(self, idx: int, kind: str, payload: bytes, encoding: str,
                 arrived: float) -> tuple[int, list]:
        """Decode and join one message; returns the robot and its completed segments."""
        robot = self._robots[idx]
        lag = self._clock() - arrived
        robot.lag_last, robot.lag_max = lag, max(robot.lag_max, lag)
        enc = wire.JSON if "json" in encoding else wire.MSGPACK
        limits = self.cfg.limits
        try:
            if kind == "state":
                segments = robot.joiner.add_states(
                    wire.decode_joint_states(payload, robot.n_axes, encoding=enc,
                                             limits=limits))
            elif kind == "torque":
                segments = robot.joiner.add_torques(
                    wire.decode_joint_torques(payload, robot.n_axes, encoding=enc,
                                              limits=limits))
            else:
                segments = robot.joiner.add_samples(
                    wire.decode_joint_samples(payload, robot.n_axes, encoding=enc,
                                              limits=limits))
        except WireError as err:
            reason = err.reason.value
            robot.rejected[reason] = robot.rejected.get(reason, 0) + 1
            log.debug("%s/%s: %s", robot.cfg.name, kind, err)
            return idx, []
        return idx, segments

    def _update(self, robot: _Robot, seg) -> None:
        if seg.reset:
            robot.pipeline.reset()
        try:
            out = robot.pipeline.update(seg.t, seg.q, seg.tau, seg.qd)
        except Exception:
            robot.pipeline_errors += 1
            log.exception("%s: pipeline.update failed", robot.cfg.name)
            robot.pipeline.reset()
            return
        robot.processed += seg.t.shape[0]
        in_domain = getattr(out, "in_domain", None)
        if in_domain is not None and np.size(in_domain):
            robot.out_of_domain += np.sum(~np.asarray(in_domain, bool), axis=0)
        for event in out.events:
            self._publish_event(robot, event)
        if np.size(out.t):
            if self.cfg.detector.full_rate_residuals:
                msg = wire.residual_message(np.asarray(out.t), np.asarray(out.M),
                                            np.asarray(out.eta), np.asarray(out.ratio))
                robot.res_pub.put(wire.encode(msg, self.cfg.format))
                return
            robot.last_residual = (float(out.t[-1]), np.asarray(out.M)[-1],
                                   np.asarray(out.eta), np.asarray(out.ratio)[-1])
            robot.residual_dirty = True

    def _publish_event(self, robot: _Robot, event: Any) -> None:
        if hasattr(event, "faulty_axis"):
            msg = wire.localisation_message(event.to_dict())
            robot.loc_pub.put(wire.encode(msg, self.cfg.format))
            return
        axis = int(event.axis)
        pub = robot.alarm_pubs.get(axis)
        if pub is None:
            pub = robot.alarm_pubs[axis] = self._alarm_publisher(robot, axis)
        pub.put(wire.encode(wire.alarm_message(axis, event.to_dict()), self.cfg.format))

    def _publish_residuals(self) -> None:
        now = self._clock()
        period = self.cfg.detector.publish_period
        for robot in self._robots:
            if robot.residual_dirty and now - robot.residual_sent_at >= period:
                msg = wire.residual_message(*robot.last_residual)
                robot.res_pub.put(wire.encode(msg, self.cfg.format))
                robot.residual_sent_at, robot.residual_dirty = now, False

    # ------------------------------------------------------------------ queries

    def _serve_queries(self) -> None:
        while True:
            try:
                idx, kind, query = self._queries.get_nowait()
            except queue.Empty:
                return
            with query:                       # finalised even if a reply fails
                fmt = self.cfg.format
                if query.parameters.get("format") in wire.FORMATS:
                    fmt = query.parameters.get("format")
                enc = zenoh.Encoding(wire.FORMATS[fmt])
                robot = self._robots[idx]
                if kind == "status":
                    query.reply(robot.cfg.key("agent/status"),
                                wire.encode(self._status(robot), fmt), encoding=enc)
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
            try:
                query.drop()
            except Exception:  # already finalised: nothing to do
                log.debug("query.drop failed", exc_info=True)

    def _current_states(self, robot: _Robot) -> list[tuple[str, dict]]:
        out = []
        for i, state in enumerate(robot.pipeline.states):
            axis = i + AXIS_BASE
            body = {k: _plain_enum(v) for k, v in _state_dict(state).items()}
            if "state" not in body and "condition" in body:
                body["state"] = body["condition"]     # agent.detector.AxisAlarmState
            body["type"] = "state"
            out.append((wire.axis_key(robot.cfg.prefix, robot.cfg.name, axis),
                        wire.alarm_message(axis, body)))
        return out

    def _status(self, robot: _Robot) -> dict:
        c = robot.counters.snapshot()
        j = robot.joiner.counts
        return {
            "v": wire.WIRE_SCHEMA,
            "robot": robot.cfg.name,
            "model_id": str(getattr(robot.pipeline, "model_id", "")),
            "uptime_s": self._clock() - self._started_at,
            "samples": {
                "in": {k: c.get(f"in_{k}", 0) for k in INPUTS.values()},
                "joined": j["joined"],
                "direct": j["direct"],
                "processed": robot.processed,
                "rejected": dict(robot.rejected),
                "dropped": j["dropped"],
                "pending": j["pending"],
                "gaps": j["gaps"],
                "segments": j["segments"],
                "queue_overflow": c.get("queue_overflow", 0),
                "out_of_domain": robot.out_of_domain,
                "pipeline_errors": robot.pipeline_errors,
            },
            "lag_s": {"last": robot.lag_last, "max": robot.lag_max},
            "queue": {"depth": self._inq.qsize(), "capacity": self.cfg.queue_size},
            "axes": [msg for _, msg in self._current_states(robot)],
        }


def merge_segments(segments: list) -> list:
    """Concatenate consecutive joined segments that need no reset in between (and agree
    on carrying ``qd``), so that a backlog becomes one pipeline call."""
    out: list = []
    group: list = []

    def close():
        if len(group) == 1:
            out.append(group[0])
        elif group:
            first = group[0]
            out.append(dataclasses.replace(
                first, t=np.concatenate([g.t for g in group]),
                q=np.concatenate([g.q for g in group]),
                tau=np.concatenate([g.tau for g in group]),
                qd=None if first.qd is None else np.concatenate([g.qd for g in group])))
        group.clear()

    for seg in segments:
        if group and (seg.reset or (seg.qd is None) != (group[0].qd is None)):
            close()
        group.append(seg)
    close()
    return out


def _undeclare(entity: Any) -> None:
    try:
        entity.undeclare()
    except Exception:  # undeclaring after session close is a no-op
        log.debug("undeclare failed", exc_info=True)


# --------------------------------------------------------------------------- main


def run_agent(cfg: AgentConfig, stop: threading.Event,
              pipeline_factory: Callable | None = None,
              on_ready: Callable[[], None] | None = None) -> int:
    """Open the session, run until ``stop`` is set, shut down cleanly."""
    with zenoh.open(build_zenoh_config(cfg.zenoh)) as session:
        runtime = AgentRuntime(cfg, pipeline_factory)
        runtime.start(session)
        # models and pipelines live as long as the process: move them out of the
        # collector's reach so that full collections (tens of ms on a loaded machine)
        # do not rescan them on the latency path
        gc.collect()
        gc.freeze()
        try:
            if on_ready is not None:
                on_ready()
            log.info("agent running for %s", ", ".join(r.name for r in cfg.robots))
            while not stop.wait(1.0):
                pass
        finally:
            runtime.stop()
    return 0


def _factory_from_spec(spec: str) -> Callable:
    module, _, name = spec.partition(":")
    return getattr(importlib.import_module(module), name)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of ``pwmp agent`` / ``python -m agent.runtime``."""
    from agent.config import add_arguments as add_config_arguments

    add_config_arguments(parser)
    parser.add_argument("--pipeline-factory", metavar="MODULE:CALLABLE",
                        help="alternative pipeline factory (tests, experiments)")
    parser.add_argument("--log-level", default="INFO")


def run(args: argparse.Namespace) -> int:
    """Run until SIGINT/SIGTERM; every zenoh resource is closed on the way out."""
    from agent.config import ConfigError, config_from_args

    logging.basicConfig(level=args.log_level.upper(),
                        format="%(asctime)s %(name)s %(levelname)s %(message)s")
    try:
        cfg = config_from_args(args)
    except ConfigError as err:
        print(f"pwmp-agent: {err}", file=sys.stderr)
        return 2
    factory = _factory_from_spec(args.pipeline_factory) if args.pipeline_factory else None
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    return run_agent(cfg, stop, factory,
                     on_ready=lambda: print("pwmp-agent: ready", flush=True))


def main(argv: list[str] | None = None) -> int:
    """``python -m agent.runtime -c agent.toml [--mode ...]``; SIGINT/SIGTERM stop it."""
    parser = argparse.ArgumentParser(prog="pwmp-agent", description=main.__doc__)
    add_arguments(parser)
    return run(parser.parse_args(argv))


if __name__ == "__main__":
    sys.exit(main())
