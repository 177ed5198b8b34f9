"""The ``agent/status`` reply as typed pieces (``docs/wire.md``).

Each section of the reply is a frozen dataclass whose :meth:`to_dict` gives that
section's JSON, keys in wire order (its field names, in order, unless the wire names
differ); :class:`AgentStatus` assembles them. The bus shell
(:mod:`pwmp.agent.runtime`) fills them from its counters and the worker's
(:class:`pwmp.agent.counters.RobotCounters`); pure data, no zenoh.
"""

from __future__ import annotations

from dataclasses import dataclass, fields

from pwmp.agent import wire
from pwmp.agent.counters import AXIS_BASE, INPUTS, RobotCounters
from pwmp.agent.worker import AgentWorker, warmup_estimate


class _Section:
    """A status section whose keys are its field names, in field order."""

    def to_dict(self) -> dict:
        return {f.name: getattr(self, f.name) for f in fields(self)}


@dataclass(frozen=True)
class SampleStatus(_Section):
    """``status.samples``: every input message accounted for."""

    received: dict[str, int]        # "in": messages by kind (state, torque, sample)
    in_samples: dict[str, int]      # samples in the messages the decoder accepted
    unknown_key: int
    unknown_robot: int
    joined: int
    direct: int
    processed: int
    rejected: dict[str, int]
    dropped: dict
    pending: dict
    gaps: int
    segments: int
    epochs: int                     # restarted streams (agent/join.py's epoch rule)
    last_epoch: dict | None
    queue_overflow: int
    out_of_domain: list[int | None]
    pipeline_errors: int
    link_resets: int

    def to_dict(self) -> dict:
        d = super().to_dict()
        return {"in": d.pop("received"), **d}


@dataclass(frozen=True)
class QueueStatus(_Section):
    """``status.queue``: the input box."""

    depth: int
    capacity: int
    max_depth: int


@dataclass(frozen=True)
class OutputStatus(_Section):
    """``status.output``: the publisher thread's queue and what it sent."""

    depth: int
    capacity: int
    sent: int
    residuals_shed: int
    overflow: int
    errors: int


@dataclass(frozen=True)
class LinkStatus(_Section):
    """``status.link``: the link to the router (``down_s`` includes a running
    outage)."""

    drops: int
    reconnects: int
    down_s: float
    up: bool


@dataclass(frozen=True)
class ErrorStatus(_Section):
    """``status.errors``: agent-wide failures, counted."""

    worker: int
    shared_input: int
    query_overflow: int
    reload_overflow: int


@dataclass(frozen=True)
class StateFileStatus(_Section):
    """``status.state_file``: persisted alarm states (:mod:`pwmp.agent.persist`)."""

    path: str | None
    restored_axes: int
    saves: int
    errors: list[str]
    #: the warm-up estimate was resumed from the file at start
    restored_warmup: bool = False


@dataclass(frozen=True)
class DomainStatus(_Section):
    """``status.domain``: the axes out of their training domain now (not monitored,
    :mod:`pwmp.models.core.domain`) and per axis the samples spent so since the model
    was loaded (null on an axis without polynomial, or a pipeline without domain)."""

    not_monitored: list[int]
    not_monitored_samples: list[int | None]

    @classmethod
    def of(cls, pipeline, unmonitored) -> DomainStatus:
        n = getattr(pipeline, "n_not_monitored", None)
        counts = ([None] * int(pipeline.n_axes) if n is None else
                  [None if a in unmonitored else int(c)
                   for a, c in enumerate(n, AXIS_BASE)])
        return cls([int(a) for a in getattr(pipeline, "not_monitored_axes", ())],
                   counts)


@dataclass(frozen=True)
class WarmupStatus(_Section):
    """``status.warmup`` of a model that tracks the drives' warm-up
    (:mod:`pwmp.models.core.warmup`): the estimate ŝ (the fit's coordinate units, 0 =
    the fit trajectories' mean warmth) and the samples it has seen since the model was
    loaded."""

    estimate: float
    samples: int

    @classmethod
    def of(cls, pipeline) -> WarmupStatus | None:
        state = warmup_estimate(pipeline)
        return None if state is None else cls(float(state.value), int(state.n_rows))


@dataclass(frozen=True)
class AgentStatus:
    """One robot's ``agent/status`` reply."""

    robot: str
    model_id: str
    uptime_s: float
    samples: SampleStatus
    lag_last: float
    lag_max: float
    queue: QueueStatus
    output: OutputStatus
    link: LinkStatus
    errors: ErrorStatus
    counters: RobotCounters         # commands and model reloads
    state_file: StateFileStatus
    axes: list[dict]
    domain: DomainStatus | None = None
    warmup: WarmupStatus | None = None

    def to_dict(self) -> dict:
        c = self.counters
        return {
            "v": wire.WIRE_SCHEMA,
            "robot": self.robot,
            "model_id": self.model_id,
            "uptime_s": self.uptime_s,
            "samples": self.samples.to_dict(),
            "lag_s": {"last": self.lag_last, "max": self.lag_max},
            "queue": self.queue.to_dict(),
            "output": self.output.to_dict(),
            "link": self.link.to_dict(),
            "errors": self.errors.to_dict(),
            "commands": {**c.commands, "rejected": c.commands_rejected},
            "model": {"reloads": c.reload.reloads,
                      "reload_rejected": dict(c.reload.rejected),
                      "last_reload_error": c.reload.last_error},
            "state_file": self.state_file.to_dict(),
            "axes": list(self.axes),
            **({} if self.domain is None else {"domain": self.domain.to_dict()}),
            **({} if self.warmup is None else {"warmup": self.warmup.to_dict()}),
        }


@dataclass(frozen=True)
class BusFigures:
    """What the bus shell knows of a robot for its status: snapshots of the
    callbacks' counters (the robot's and the agent's,
    :class:`pwmp.agent.counters.Counters`), its queues, link and state file. :meth:`idle` is a shell that never ran."""

    robot_in: dict[str, int]
    agent: dict[str, int]
    uptime_s: float
    queue: QueueStatus
    output_depth: int
    output_capacity: int
    link: LinkStatus
    state_file: str | None
    state_saves: int
    state_errors: list[str]

    @classmethod
    def idle(cls, queue_size: int = 0, output_queue_size: int = 0) -> BusFigures:
        return cls({}, {}, 0.0, QueueStatus(0, queue_size, 0), 0, output_queue_size,
                   LinkStatus(0, 0, 0.0, True), None, 0, [])


def robot_status(worker: AgentWorker, idx: int, bus: BusFigures) -> AgentStatus:
    """Robot ``idx``'s ``agent/status`` reply from the worker's counters and the
    shell's figures."""
    slot, a = worker.robots[idx], bus.agent
    return AgentStatus(
        robot=slot.cfg.name, model_id=str(slot.pipeline.model_id),
        uptime_s=bus.uptime_s,
        samples=sample_status(bus.robot_in, a, slot.input.joiner.counts,
                              slot.input.rejected, slot.counters, slot.unmonitored,
                              getattr(slot.input, "samples_in", {})),
        lag_last=slot.counters.lag_last, lag_max=slot.counters.lag_max,
        queue=bus.queue,
        output=OutputStatus(bus.output_depth, bus.output_capacity,
                            a.get("outputs_sent", 0), a.get("residuals_shed", 0),
                            a.get("output_overflow", 0), a.get("output_errors", 0)),
        link=bus.link,
        errors=ErrorStatus(a.get("worker_errors", 0), a.get("shared_input_errors", 0),
                           a.get("query_overflow", 0), a.get("reload_overflow", 0)),
        counters=slot.counters,
        state_file=StateFileStatus(bus.state_file, slot.counters.restored_axes,
                                   bus.state_saves, bus.state_errors[-5:],
                                   slot.counters.restored_warmup),
        axes=[o.message for o in worker.current_states(idx)],
        domain=DomainStatus.of(slot.pipeline, slot.unmonitored),
        warmup=WarmupStatus.of(slot.pipeline))


def sample_status(robot_in: dict[str, int], agent_in: dict[str, int], joins: dict,
                  rejected: dict[str, int], counters: RobotCounters,
                  unmonitored, samples_in: dict[str, int] | None = None) -> SampleStatus:
    """``status.samples`` from the callbacks' counter snapshots (robot and agent), the
    joiner's counts and the decoder's rejections, and the worker's counters."""
    return SampleStatus(
        received={k: robot_in.get(f"in_{k}", 0) for k in INPUTS.values()},
        in_samples={k: (samples_in or {}).get(k, 0) for k in INPUTS.values()},
        unknown_key=robot_in.get("in_unknown_key", 0),
        unknown_robot=agent_in.get("in_unknown_robot", 0),
        joined=joins["joined"], direct=joins["direct"], processed=counters.processed,
        rejected=dict(rejected), dropped=joins["dropped"], pending=joins["pending"],
        gaps=joins["gaps"], segments=joins["segments"], epochs=joins["epochs"],
        last_epoch=joins["last_epoch"],
        queue_overflow=robot_in.get("queue_overflow", 0),
        out_of_domain=[None if a in unmonitored else int(n) for a, n
                       in enumerate(counters.out_of_domain, AXIS_BASE)],
        pipeline_errors=counters.pipeline_errors, link_resets=counters.link_resets)
