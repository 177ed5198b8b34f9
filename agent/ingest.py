"""One robot's input messages to joined segments: decode (:mod:`pwmp.agent.wire`) and join
(:mod:`pwmp.agent.join`).

Pure logic: no zenoh, no clock. The runtime's worker hands :meth:`RobotInput.take` the
messages of one robot it took in a step, in arrival order; the segments it returns go
through :func:`merge_segments` to the pipeline, one call per run of samples.

A backlog of single-sample msgpack messages — alternating states and torques, or all
``joint_samples`` — is decoded as one array (:func:`pwmp.agent.wire.decode_single_run`) and
joined as one run (:meth:`Joiner.add_pair_run`, :meth:`Joiner.add_sample_run`): the same
segments and counters as message by message (``tests/test_ingest_runs.py``), for a
fraction of the per-message cost. Anything else, or a run the join cannot vouch for,
goes message by message, where every violation is named and counted by reason.
"""

from __future__ import annotations

import dataclasses
import logging

import numpy as np

from pwmp.agent import wire
from pwmp.agent.join import Joiner, JoinParams, Segment
from pwmp.agent.wire import Limits, WireError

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
        Size limits of :mod:`pwmp.agent.wire`.

    Attributes
    ----------
    joiner : Joiner
        Its counters (joined, dropped by reason, gaps, …) go into the agent's status.
    rejected : dict
        Messages refused by the decoder, by :class:`pwmp.agent.wire.Reason` value.
    samples_in : dict
        Samples in the messages the decoder accepted, by kind (``status.samples``
        ``in_samples``; ``in`` counts messages).
    """

    def __init__(self, name: str, n_axes: int, join: JoinParams = JoinParams(),
                 limits: Limits = wire.DEFAULT_LIMITS):
        self.name, self.n_axes, self.limits = name, int(n_axes), limits
        self.joiner = Joiner(join)
        self.rejected: dict[str, int] = {}
        self.samples_in = {kind: 0 for kind in _DECODE}

    def take(self, messages: list[tuple[str, bytes, str]]) -> list[Segment]:
        """``(kind, payload, encoding)`` messages in arrival order (kind ``"state"``,
        ``"torque"`` or ``"sample"``) → the segments they complete.

        Cut into maximal runs (all ``joint_samples``, or states and torques strictly
        alternating), each taken as one run when the join has nothing pending; the
        messages in between — the partner of a sample left pending by the previous
        step, the neighbours of a lost or malformed message — go one by one. A run the
        decoder or the join refuses goes one by one as a whole (never retried)."""
        out: list[Segment] = []
        epochs = self.joiner.epochs
        i, n = 0, len(messages)
        while i < n:
            j = _run_end(messages, i) if not self.joiner.has_pending else i
            if j - i >= 2:
                segments = self._run(messages[i:j])
                if segments is None:
                    for message in messages[i:j]:
                        out.extend(self._one(*message))
                else:
                    out.extend(segments)
                i = j
                continue
            out.extend(self._one(*messages[i]))
            i += 1
        if self.joiner.epochs != epochs:
            log_epoch(self.name, self.joiner, self.joiner.epochs - epochs)
        return out

    def _run(self, messages: list) -> list[Segment] | None:
        """One run of :meth:`take` (as cut by :func:`_run_end`); None (nothing
        changed) when the decoder or the join cannot vouch for it."""
        kind = messages[0][0]
        decode = wire.decode_single_run
        if kind == "sample":
            batch = decode("sample", [m[1] for m in messages], self.n_axes,
                           limits=self.limits)
            out = None if batch is None else self.joiner.add_sample_run(batch)
            if out is not None:
                self.samples_in["sample"] += batch.t.shape[0]
            return out
        other = "torque" if kind == "state" else "state"
        heads = decode(kind, [m[1] for m in messages[0::2]], self.n_axes,
                       limits=self.limits)
        tails = heads and decode(other, [m[1] for m in messages[1::2]], self.n_axes,
                                 limits=self.limits)
        if tails is None:
            return None
        states, torques = (heads, tails) if kind == "state" else (tails, heads)
        out = self.joiner.add_pair_run(states, torques, torque_first=kind == "torque")
        if out is not None:
            self.samples_in["state"] += states.t.shape[0]
            self.samples_in["torque"] += torques.t.shape[0]
        return out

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
        except Exception:                # a decoder bug: this message, not the step
            self.rejected["decoder_error"] = self.rejected.get("decoder_error", 0) + 1
            log.exception("%s/%s: decoder error", self.name, kind)
            return []
        self.samples_in[kind] += batch.t.shape[0]
        return getattr(self.joiner, add)(batch)


def log_epoch(name: str, joiner: Joiner, new: int) -> None:
    """One WARNING line for the stream epochs a step started (the join's rule)."""
    e = joiner.last_epoch
    why = "time went back" if e["cause"] == "time" else "seq went back"
    log.warning("%s: stream restarted (%s on %s: t %.6g -> %.6g): epoch %d%s, buffers "
                "reset (%d pending sample(s) dropped as restart so far)", name, why,
                e["stream"],
                e["from_t"], e["to_t"], e["epoch"],
                f" ({new} new in this step)" if new > 1 else "",
                sum(r["restart"] for r in joiner.counts["dropped"].values()))


def _run_end(messages: list, i: int) -> int:
    """End (exclusive) of the maximal run starting at ``i``: msgpack messages that are
    all ``"sample"``, or ``state``/``torque`` strictly alternating (an even count)."""
    n = len(messages)
    kind, _, enc = messages[i]
    if "json" in enc:
        return i
    j = i + 1
    if kind == "sample":
        while j < n and messages[j][0] == "sample" and "json" not in messages[j][2]:
            j += 1
        return j
    other = "torque" if kind == "state" else "state"
    j = i
    while j + 1 < n and messages[j][0] == kind and messages[j + 1][0] == other \
            and "json" not in messages[j][2] and "json" not in messages[j + 1][2]:
        j += 2
    return j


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
