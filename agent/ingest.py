"""One robot's input messages to joined segments: decode (:mod:`agent.wire`) and join
(:mod:`agent.join`).

Pure logic: no zenoh, no clock. The runtime's worker hands :meth:`RobotInput.take` the
messages of one robot it took in a step, in arrival order; the segments it returns go
through :func:`merge_segments` to the pipeline, one call per run of samples.

A backlog of single-sample msgpack messages — alternating states and torques, or all
``joint_samples`` — is decoded as one array (:func:`agent.wire.decode_single_run`) and
joined as one run (:meth:`Joiner.add_pair_run`, :meth:`Joiner.add_sample_run`): the same
segments and counters as message by message (``tests/test_ingest_runs.py``), for a
fraction of the per-message cost. Anything else, or a run the join cannot vouch for,
goes message by message, where every violation is named and counted by reason.
"""

from __future__ import annotations

import dataclasses
import logging

import numpy as np

from agent import wire
from agent.join import Joiner, JoinParams, Segment
from agent.wire import Limits, WireError

log = logging.getLogger("pwmp.agent")

_DECODE = {"state": (wire.decode_joint_states, "add_states"),
           "torque": (wire.decode_joint_torques, "add_torques"),
           "sample": (wire.decode_joint_samples, "add_samples")}


class RobotInput:
    """Decode and join one robot's ``joint_states`` / ``joint_torques`` /
    ``joint_samples`` messages.

    Parameters
    ----------
    name : str
        The robot (for log lines).
    n_axes : int
        Vector length every message must carry (the model's).
    join : JoinParams
    limits : Limits
        Size limits of :mod:`agent.wire`.

    Attributes
    ----------
    joiner : Joiner
        Its counters (joined, dropped by reason, gaps, …) go into the agent's status.
    rejected : dict
        Messages refused by the decoder, by :class:`agent.wire.Reason` value.
    """

    def __init__(self, name: str, n_axes: int, join: JoinParams = JoinParams(),
                 limits: Limits = wire.DEFAULT_LIMITS):
        self.name, self.n_axes, self.limits = name, int(n_axes), limits
        self.joiner = Joiner(join)
        self.rejected: dict[str, int] = {}

    def take(self, messages: list[tuple[str, bytes, str]]) -> list[Segment]:
        """``(kind, payload, encoding)`` messages in arrival order (kind ``"state"``,
        ``"torque"`` or ``"sample"``) → the segments they complete."""
        segments = self._run(messages) if len(messages) > 1 else None
        if segments is not None:
            return segments
        segments = []
        for kind, payload, encoding in messages:
            segments.extend(self._one(kind, payload, encoding))
        return segments

    def _run(self, messages: list) -> list[Segment] | None:
        """The run path of :meth:`take`; None (nothing changed) when it does not
        apply."""
        if any("json" in enc for _, _, enc in messages):
            return None
        kinds = [m[0] for m in messages]
        decode = wire.decode_single_run
        if kinds[0] == "sample":
            if kinds.count("sample") != len(kinds):
                return None
            batch = decode("sample", [m[1] for m in messages], self.n_axes,
                           limits=self.limits)
            return None if batch is None else self.joiner.add_sample_run(batch)
        first = kinds[0]
        second = "torque" if first == "state" else "state"
        m = len(messages) - len(messages) % 2        # pairs; an odd last one on its own
        if kinds[0:m:2].count(first) != m // 2 or kinds[1:m:2].count(second) != m // 2:
            return None
        heads = decode(first, [x[1] for x in messages[0:m:2]], self.n_axes,
                       limits=self.limits)
        tails = heads and decode(second, [x[1] for x in messages[1:m:2]], self.n_axes,
                                 limits=self.limits)
        if tails is None:
            return None
        states, torques = (heads, tails) if first == "state" else (tails, heads)
        segments = self.joiner.add_pair_run(states, torques,
                                            torque_first=first == "torque")
        if segments is None:
            return None
        if m < len(messages):
            segments.extend(self._one(*messages[-1]))
        return segments

    def _one(self, kind: str, payload: bytes, encoding: str) -> list[Segment]:
        """Decode and join one message; a refused one is counted by reason."""
        decode, add = _DECODE[kind]
        enc = wire.JSON if "json" in encoding else wire.MSGPACK
        try:
            batch = decode(payload, self.n_axes, encoding=enc, limits=self.limits)
        except WireError as err:
            reason = err.reason.value
            self.rejected[reason] = self.rejected.get(reason, 0) + 1
            log.debug("%s/%s: %s", self.name, kind, err)
            return []
        return getattr(self.joiner, add)(batch)


def merge_segments(segments: list[Segment]) -> list[Segment]:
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
