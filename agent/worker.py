"""The agent's worker: input messages in, outputs out, as plain values.

Zenoh-free, thread-free and clock-free (the time is passed in): the bus shell
(:mod:`pwmp.agent.runtime`) calls it from its one worker thread, and tests and
benchmarks drive it directly. For each robot: decode and join
(:class:`pwmp.agent.ingest.RobotInput`; a backlog of single-sample messages as one
run), one ``pipeline.update`` per joined run
(:class:`pwmp.models.core.pipeline.Pipeline`), then the detector's events and the
residual telemetry as :class:`Output` (a key and its wire message,
:mod:`pwmp.agent.wire`), ready to encode and publish.

Example::

    worker = AgentWorker(cfg, [pipeline])          # one pipeline per cfg.robots
    msg = worker.message(0, "robots/r1/joint_samples", payload, received_at=now)
    outputs = worker.step([msg], now) + worker.due_residuals(now)
    for out in outputs:
        publish(out.key, out.payload(cfg.format))
"""

from __future__ import annotations

import dataclasses
import logging
from collections.abc import Callable, Iterable, Sequence
from typing import Any, NamedTuple

import numpy as np

from pwmp.agent import state as state_file
from pwmp.agent import wire
from pwmp.agent.config import AgentConfig, RobotConfig, with_model_joints
from pwmp.agent.counters import (AXIS_BASE, COMMANDS, IN_COUNTER, INPUTS, Counters,
                                 RobotCounters)
from pwmp.agent.ingest import merge_segments
from pwmp.agent.join import JoinParams
from pwmp.agent.ros2 import Diagnostics, make_input
from pwmp.models.core.errors import PwmpError
from pwmp.models.core.pipeline import AlarmCommands, Pipeline
from pwmp.models.core.plaindata import state_dict

log = logging.getLogger("pwmp.agent")

InputMessage = tuple[int, str, bytes, str, float]
"""``(robot index, kind, payload, encoding, received_at)``; kind is a value of
:data:`pwmp.agent.counters.INPUTS` (``"state"``, ``"torque"``, ``"sample"``) — for a
ROS 2 robot (``RobotConfig.ros2``), the message's key (its layout checks it)."""

#: rows per full-rate residual message (``detector.full_rate_residuals``)
FULL_RATE_ROWS = 250
GAP_PERIODS = 1.5
"""A step longer than this many sample periods of the robot's model is a gap."""


class NotAPipeline(PwmpError, TypeError):
    """A pipeline factory gave an object without the
    :class:`pwmp.models.core.pipeline.Pipeline` interface."""

    def __init__(self, robot: str, obj: Any):
        missing = [n for n in vars(Pipeline) if not n.startswith("_")
                   and not hasattr(obj, n)]
        super().__init__(f"robot {robot}: {type(obj).__name__} is not a pwmp Pipeline "
                         f"(pwmp.models.core.pipeline.Pipeline; missing "
                         f"{', '.join(missing)})")


class Output(NamedTuple):
    """One message to publish: on ``key`` (an alarm key, ``localisation`` or
    ``residuals`` of robot ``robot``), the wire ``message``; ``droppable`` outputs
    (rate-limited residuals) may be shed under output congestion. A ROS 2
    DiagnosticArray carries its CDR bytes in ``raw`` (``message`` empty)."""

    robot: int
    key: str
    message: dict
    droppable: bool = False
    raw: bytes | None = None

    def payload(self, fmt: str = "msgpack") -> bytes:
        """The bytes to publish (:func:`pwmp.agent.wire.encode`, or ``raw``)."""
        return self.raw if self.raw is not None else wire.encode(self.message, fmt)


def input_handler(idx: int, counters: Counters, put: Callable[[InputMessage], Any],
                  clock: Callable[[], float]) -> Callable[[str, Any], None]:
    """``handle(key, sample)`` for robot ``idx``'s input samples (a zenoh callback's
    body: a ``sample`` with ``payload`` and ``encoding``): counts the message by kind
    in ``counters`` and hands ``put`` its :data:`InputMessage` stamped ``clock()``
    (``put`` returning False — the inbox full — is counted as ``queue_overflow``; a
    ``joint_<other>`` key as ``in_unknown_key``)."""
    def handle(key: str, sample: Any) -> None:
        suffix = key[key.rfind("/") + 1:]
        kind = INPUTS.get(suffix)
        if kind is None:                  # joint_<something else>: not ours
            counters.incr("in_unknown_key")
            return
        counters.incr(IN_COUNTER[suffix])
        if put((idx, kind, bytes(sample.payload), str(sample.encoding),
                clock())) is False:
            counters.incr("queue_overflow")
    return handle


def ros2_input_handler(idx: int, counters: Counters,
                       put: Callable[[InputMessage], Any],
                       clock: Callable[[], float]) -> Callable[[str, Any], None]:
    """:func:`input_handler` of a ROS 2 robot: every JointState is one
    ``joint_samples`` row (counted ``in_sample``); the message carries its key in
    place of the kind (the layout's type and hash chunks are checked on decoding)."""
    def handle(key: str, sample: Any) -> None:
        counters.incr(IN_COUNTER["joint_samples"])
        if put((idx, key, bytes(sample.payload), str(sample.encoding),
                clock())) is False:
            counters.incr("queue_overflow")
    return handle


def sample_join(join: JoinParams, pipeline) -> JoinParams:
    """``join`` with ``max_gap`` capped at :data:`GAP_PERIODS` sample periods of the
    pipeline's model (when it has one): the feature stencils assume the model's fixed
    period, so one missing sample must reset the derivative buffers (a gap, counted)
    rather than feed them a wrong spacing — which spikes q̈, the residual, and raises
    false alarms. Pipelines without a model (test fixtures) keep ``join`` as it is."""
    model = getattr(pipeline, "model", None)     # optional: not part of Pipeline
    dt = getattr(getattr(model, "features", None), "dt", None)
    if dt is None or not dt > 0 or join.max_gap <= GAP_PERIODS * dt:
        return join
    return dataclasses.replace(join, max_gap=GAP_PERIODS * float(dt))


def state_body(state: Any) -> dict:
    """An axis state as its wire body (:func:`pwmp.models.core.plaindata.state_dict`,
    ``state`` named from ``condition``)."""
    body = state_dict(state)
    if "state" not in body and "condition" in body:
        body["state"] = body["condition"]   # pwmp.models.core.alarms.AxisAlarmState
    body["type"] = "state"
    return body


def warmup_estimate(pipeline):
    """The pipeline's warm-up estimate (:class:`pwmp.models.core.warmup.WarmupState`),
    None for a model that tracks none or a pipeline without the notion."""
    return getattr(pipeline, "warmup", None)


def warmup_snapshot(pipeline) -> dict | None:
    """The pipeline's warm-up estimate as a plain map, None without one
    (:meth:`pwmp.models.core.pipeline.RobotPipeline.warmup_snapshot`)."""
    take = getattr(pipeline, "warmup_snapshot", None)
    return None if take is None else take()


def resume_warmup(pipeline, snap, age_s: float = 0.0) -> float:
    """Continue the pipeline's warm-up estimate from ``snap`` taken ``age_s`` s ago;
    returns ŝ. Raises PwmpError with the reason when it cannot."""
    resume = getattr(pipeline, "resume_warmup", None)
    if resume is None:
        raise PwmpError("this pipeline tracks no warm-up")
    return resume(snap, age_s)


def carry_warmup(name: str, old, new) -> bool:
    """Give a reloaded pipeline ``new`` the warm-up estimate of ``old`` when both
    track the same one (a model recalibrated by ``pwmp calibrate`` does); logged
    either way, returns whether it was carried."""
    snap = warmup_snapshot(old)
    if snap is None or warmup_estimate(new) is None:
        return False
    try:
        value = resume_warmup(new, snap)
    except PwmpError as exc:
        log.warning("%s: warm-up estimate not carried over (%s); it starts afresh",
                    name, exc)
        return False
    log.info("%s: warm-up estimate carried over (%.4g)", name, value)
    return True


class Residuals:
    """The latest residual row of a robot not yet published (rate limit)."""

    __slots__ = ("last", "sent_at", "dirty")

    def __init__(self):
        self.last: tuple | None = None       # (t, M, eta, ratio)
        self.sent_at = -np.inf
        self.dirty = False


class RobotSlot:
    """One robot in the worker: its pipeline, its input, its counters and flags.

    Attributes
    ----------
    cfg : RobotConfig
    pipeline : Pipeline
    input : RobotInput or Ros2Input
        Decoder and joiner (their counts go into the status;
        :func:`pwmp.agent.ros2.make_input`).
    diagnostics : Diagnostics or None
        A ROS 2 robot's DiagnosticArray state (``ros2.diagnostics_key`` set).
    counters : RobotCounters
    residuals : Residuals
    force_reset : bool
        The link dropped: reset the pipeline's buffers before the next data.
    state_dirty : bool
        An alarm state changed since the last :meth:`AgentWorker.take_dirty`.
    last_t : float
        Latest sample time (operator commands' time).
    """

    def __init__(self, robot: RobotConfig, pipeline: Pipeline, cfg: AgentConfig):
        if not isinstance(pipeline, Pipeline):
            raise NotAPipeline(robot.name, pipeline)
        model = getattr(pipeline, "model", None)     # optional: not part of Pipeline
        names = getattr(model, "joint_names", None)
        if (robot.ros2 is not None and robot.ros2.joints and names
                and tuple(names) != tuple(robot.ros2.joints)):
            # the TOML maps JointState names to axes (a rename is legitimate), but an
            # order that differs from the model's swaps axes: never silently
            log.warning("%s: the configuration's joints [%s] are used in place of the "
                        "model's [%s] (axis order): axis k takes joint k of the "
                        "configuration", robot.name, ", ".join(robot.ros2.joints),
                        ", ".join(names))
        robot = with_model_joints(robot, names)
        self.cfg, self.pipeline = robot, pipeline
        self.n_axes = int(pipeline.n_axes)
        self.join = cfg.join
        self.input = make_input(robot.name, self.n_axes, robot.ros2,
                                sample_join(cfg.join, pipeline), cfg.limits)
        self.diagnostics = (Diagnostics(robot.name, self.n_axes, robot.ros2.joints)
                            if robot.ros2 is not None and robot.ros2.diagnostics_key
                            else None)
        self.counters = RobotCounters(self.n_axes)
        self.residuals = Residuals()
        self.force_reset = self.state_dirty = False
        self.last_t = 0.0
        self.watch(pipeline)

    def watch(self, pipeline: Pipeline) -> None:
        """The axes ``pipeline`` watches (an axis without polynomial is unmonitored:
        its out-of-domain count is reported null, as by ``pwmp detect``)."""
        self.unmonitored = set(pipeline.unmonitored_axes)
        self.watched = np.array([a not in self.unmonitored
                                 for a in range(AXIS_BASE, AXIS_BASE + self.n_axes)])

    def alarm_key(self, axis: int) -> str:
        return wire.axis_key(self.cfg.prefix, self.cfg.name, axis)


class AgentWorker:
    """Decode → join → pipeline → detector for every robot of ``cfg``.

    Parameters
    ----------
    cfg : AgentConfig
    pipelines : sequence of Pipeline
        One per robot of ``cfg.robots``, in that order.

    Attributes
    ----------
    robots : list of RobotSlot
    """

    def __init__(self, cfg: AgentConfig, pipelines: Sequence[Pipeline] = ()):
        self.cfg = cfg
        self.robots: list[RobotSlot] = []
        self._due: dict[int, None] = {}       # robots with unsent residuals
        for robot_cfg, pipeline in zip(cfg.robots, pipelines, strict=False):
            self.add(robot_cfg, pipeline)

    def add(self, robot: RobotConfig, pipeline: Pipeline) -> int:
        """Watch one more robot; returns its index."""
        self.robots.append(RobotSlot(robot, pipeline, self.cfg))
        return len(self.robots) - 1

    def index(self, name: str) -> int:
        """The index of the robot called ``name`` (KeyError if none)."""
        for i, r in enumerate(self.robots):
            if r.cfg.name == name:
                return i
        raise KeyError(name)

    @staticmethod
    def message(robot: int, key: str, payload: bytes, encoding: str = wire.MSGPACK,
                received_at: float = 0.0) -> InputMessage | None:
        """The input message of a sample on ``key`` (``…/joint_states``,
        ``…/joint_torques``, ``…/joint_samples``); None for another key."""
        kind = INPUTS.get(key[key.rfind("/") + 1:])
        return None if kind is None else (robot, kind, payload, encoding, received_at)

    # ------------------------------------------------------------------ input

    def link_lost(self) -> None:
        """The link dropped: every robot resets its buffers on its next data."""
        for robot in self.robots:
            robot.force_reset = True

    def step(self, messages: Iterable[InputMessage], now: float) -> list[Output]:
        """Work off ``messages`` (in arrival order, any robots) at time ``now``: one
        pipeline update per robot and joined run; returns the alarm and localisation
        events (and full-rate residuals) to publish, in order."""
        by_robot: dict[int, list] = {}
        for item in messages:
            by_robot.setdefault(item[0], []).append(item)
        out: list[Output] = []
        for idx, items in by_robot.items():
            robot = self.robots[idx]
            robot.counters.lag_last = now - items[-1][4]
            lag = now - items[0][4]           # the oldest message of the step
            if lag > robot.counters.lag_max:
                robot.counters.lag_max = lag
            for seg in merge_segments(robot.input.take([item[1:4] for item in items])):
                self._update(idx, robot, seg, out)
        return self.with_diagnostics(out)

    def with_diagnostics(self, outputs: list[Output]) -> list[Output]:
        """``outputs`` followed, for each ROS 2 robot with diagnostics among them, by
        its DiagnosticArray after them (:class:`pwmp.agent.ros2.Diagnostics`)."""
        changed: dict[int, None] = {}
        for out in outputs:
            diag = self.robots[out.robot].diagnostics
            if diag is None or out.raw is not None or out.droppable:
                continue
            if out.message.get("type") == "domain":
                continue
            if "axis" in out.message:
                diag.alarm(out.message)
            elif out.key.endswith("/localisation"):
                diag.localisation(out.message)
            else:
                continue
            changed[out.robot] = None
        return outputs + [Output(idx, self.robots[idx].cfg.ros2.diagnostics_key, {},
                                 raw=self.robots[idx].diagnostics.encode())
                          for idx in changed]

    def _update(self, idx: int, robot: RobotSlot, seg, out: list[Output]) -> None:
        c = robot.counters
        if seg.epoch and hasattr(robot.pipeline, "new_epoch"):
            robot.pipeline.new_epoch()      # time starts over (agent/join.py's rule)
        elif seg.reset or robot.force_reset:
            robot.pipeline.reset()
        if robot.force_reset:
            c.link_resets += 1
            robot.force_reset = False
        try:
            res = robot.pipeline.update(seg.t, seg.q, seg.tau, seg.qd)
        except Exception:
            c.pipeline_errors += 1
            log.exception("%s: pipeline.update failed", robot.cfg.name)
            robot.pipeline.reset()
            return
        c.processed += seg.t.shape[0]
        robot.last_t = float(seg.t[-1])
        in_domain = res.in_domain
        if in_domain is not None and np.size(in_domain):
            in_domain = np.asarray(in_domain, bool)
            if not in_domain.all():
                c.out_of_domain += np.sum(~in_domain & robot.watched, axis=0)
        if res.events:
            out.extend(self._event(idx, robot, e) for e in res.events)
            robot.state_dirty = True
        if not np.size(res.t):
            return
        if self.cfg.detector.full_rate_residuals:
            # in messages of at most FULL_RATE_ROWS rows: a coalesced batch can hold
            # thousands, and one large BLOCK message fragments over many batches
            t, M = np.asarray(res.t), np.asarray(res.M)
            eta, ratio = np.asarray(res.eta), np.asarray(res.ratio)
            key = robot.cfg.key("residuals")
            for i in range(0, t.shape[0], FULL_RATE_ROWS):
                j = slice(i, i + FULL_RATE_ROWS)
                out.append(Output(idx, key, wire.residual_message(t[j], M[j], eta,
                                                                  ratio[j])))
            return
        r = robot.residuals
        r.last = (float(res.t[-1]), np.asarray(res.M)[-1], np.asarray(res.eta),
                  np.asarray(res.ratio)[-1])
        r.dirty = True
        self._due[idx] = None

    def _event(self, idx: int, robot: RobotSlot, event: Any) -> Output:
        body = event.to_dict()
        if body.get("type") == "localisation":
            return Output(idx, robot.cfg.key("localisation"),
                          wire.localisation_message(body))
        axis = int(body["axis"])
        if body.get("type") == "domain":
            return Output(idx, wire.domain_key(robot.cfg.prefix, robot.cfg.name, axis),
                          wire.domain_message(axis, body))
        return Output(idx, robot.alarm_key(axis), wire.alarm_message(axis, body))

    def due_residuals(self, now: float) -> list[Output]:
        """The latest residual row of each robot with new rows whose last one went
        out at least ``detector.publish_period`` s before ``now`` (droppable)."""
        if not self._due:
            return []
        period, out = self.cfg.detector.publish_period, []
        for idx in list(self._due):          # the robots with new rows only
            robot = self.robots[idx]
            r = robot.residuals
            if r.dirty and now - r.sent_at >= period:
                out.append(Output(idx, robot.cfg.key("residuals"),
                                  wire.residual_message(*r.last), droppable=True))
                r.sent_at, r.dirty = now, False
                del self._due[idx]
        return out

    # ------------------------------------------------------------------ states

    def current_states(self, idx: int) -> list[Output]:
        """Every axis' current state on its alarm key (``"type": "state"``)."""
        robot = self.robots[idx]
        return self.with_diagnostics([
            Output(idx, robot.alarm_key(axis), wire.alarm_message(axis, state_body(s)))
            for axis, s in enumerate(robot.pipeline.states, AXIS_BASE)])

    def take_dirty(self) -> bool:
        """Whether an alarm state changed since the last call (and clear the flags)."""
        dirty = False
        for r in self.robots:
            dirty |= r.state_dirty
            r.state_dirty = False
        return dirty

    # ------------------------------------------------------------------ commands

    def command(self, idx: int, kind: str, axis: str | None
                ) -> tuple[list[int], list[Output]]:
        """An operator's ``ack`` or ``reset`` (``kind``) of the axes named by
        ``axis`` (:func:`pwmp.agent.wire.command_axes`) at :meth:`command_time`;
        returns those axes and the resulting "acked"/"reset" events. Raises ValueError
        (nothing changed) when the pipeline takes no alarm commands or ``axis`` is
        bad."""
        robot = self.robots[idx]
        if not isinstance(robot.pipeline, AlarmCommands):
            raise ValueError(f"this robot's pipeline has no alarm {kind}")
        apply = getattr(robot.pipeline, COMMANDS[kind])    # declared: AlarmCommands
        axes = wire.command_axes(axis, robot.n_axes)
        t = self.command_time(idx)
        events = [e for a in axes for e in apply(a, t)]
        if events:
            robot.state_dirty = True
        robot.counters.commands[kind] += 1
        return axes, self.with_diagnostics([self._event(idx, robot, e)
                                            for e in events])

    def command_time(self, idx: int) -> float:
        """The time an operator command is stamped with: the latest sample's, or —
        before any sample, e.g. acknowledging a restored alarm right after a restart —
        the latest time in the alarm states, so that it never precedes the alarm."""
        robot = self.robots[idx]
        times = [robot.last_t]
        for state in robot.pipeline.states:
            body = state_body(state)
            for name in ("since", "active_since"):
                v = body.get(name)
                if v is not None:
                    times.append(float(v))
        return max(times)

    # ------------------------------------------------------------------ reload

    def swap(self, idx: int, pipeline: Pipeline) -> dict:
        """Put ``pipeline`` in place of robot ``idx``'s (between two steps), carrying
        the alarm states and the warm-up estimate over (:func:`carry_warmup`);
        returns the reload reply."""
        robot = self.robots[idx]
        old_id = str(robot.pipeline.model_id)
        try:        # alarms the operator has not seen go away carry over
            state_file.restore_states(pipeline,
                                      state_file.capture_states(robot.pipeline))
        except Exception:
            log.warning("%s: alarm states not carried over", robot.cfg.name,
                        exc_info=True)
        carry_warmup(robot.cfg.name, robot.pipeline, pipeline)
        robot.pipeline = pipeline
        robot.watch(pipeline)
        robot.input.joiner.params = sample_join(robot.join, pipeline)
        robot.counters.reload.reloads += 1
        robot.force_reset = False     # the new pipeline starts empty anyway
        log.info("%s: model reloaded %s -> %s", robot.cfg.name, old_id,
                 pipeline.model_id)
        return {"v": wire.WIRE_SCHEMA, "ok": True, "previous": old_id,
                "model_id": str(pipeline.model_id)}

    def refuse_reload(self, idx: int, reason: str, detail: str) -> dict:
        """Keep robot ``idx``'s pipeline, count the reason; returns the reload reply."""
        robot = self.robots[idx]
        old_id = str(robot.pipeline.model_id)
        reload = robot.counters.reload
        reload.rejected[reason] += 1
        reload.last_error = f"{reason}: {detail}"
        log.error("%s: reload rejected (%s), keeping model %s: %s",
                  robot.cfg.name, reason, old_id, detail)
        return {"v": wire.WIRE_SCHEMA, "ok": False, "reason": reason,
                "detail": detail, "model_id": old_id}
