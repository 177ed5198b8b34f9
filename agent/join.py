"""Join ``joint_states`` and ``joint_torques`` into time-ordered samples.

Pure logic: no I/O and no clock. Time is the samples' own ``t``; a "bounded wait" is
measured on that time axis (a sample is given up once anything newer than
``t + max_wait`` has been seen), so the join is deterministic and testable sample by
sample, and replaying a recording joins exactly as the live bus did.

Matching rule (wire schema 1, ``docs/wire.md``): two samples pair when both carry
``seq`` and the ``seq`` are equal, or otherwise when ``|t_state - t_torque| <=
tolerance``. Both streams are time ordered, so a merge suffices: when the heads do
not pair, the earlier head can never pair any more (everything behind the other head
is later still) and is dropped as ``unmatched``. Pairing is greedy first-fit, which is
exact when ``tolerance`` is below half the sample period.

Every sample that is not emitted is counted under one reason of :data:`DROP_REASONS`.

Stream epochs (``docs/wire.md``): a message whose first sample goes back in time by more
than ``epoch_back`` against the previous sample of its stream, or whose ``seq`` goes back
while its time goes forward (a restarted counter), is a restarted producer, not a late
sample: the join starts a new epoch — what is pending is dropped as ``restart``, the order
state of every stream is forgotten, the next segment carries ``reset=True`` — and counts
it (``epochs``, ``last_epoch``). A smaller step back stays ``out_of_order``.
"""

from __future__ import annotations

import dataclasses
from collections import deque
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from pwmp.agent.wire import SampleBatch, StateBatch, TorqueBatch

STREAMS = ("state", "torque", "sample")
DROP_REASONS = ("unmatched", "timeout", "overflow", "late", "duplicate", "out_of_order",
                "restart")


@dataclass(frozen=True)
class JoinParams:
    """Parameters of :class:`Joiner`; times in seconds of the samples' clock.

    Parameters
    ----------
    tolerance : float
        Largest ``|t_state - t_torque|`` that pairs two samples without ``seq``.
    max_wait : float
        A pending sample is given up (``timeout``) once a sample newer than
        ``t + max_wait`` has arrived on either stream.
    max_pending : int
        Bound of each stream's pending buffer; the oldest is dropped (``overflow``).
    max_gap : float
        A time step larger than this between consecutive emitted samples starts a new
        segment with ``reset=True`` (the caller resets derivative buffers).
    use_seq : bool
        Pair on ``seq`` when both samples carry it.
    epoch_back : float
        A message whose first ``t`` is earlier than its stream's previous sample by
        more than this starts a new stream epoch (a restarted producer); a smaller step
        back is ``out_of_order``.
    """

    tolerance: float = 0.5e-3
    max_wait: float = 0.1
    max_pending: int = 4096
    max_gap: float = 0.1
    use_seq: bool = True
    epoch_back: float = 1.0

    def __post_init__(self):
        if not self.tolerance >= 0:
            raise ValueError(f"tolerance must be >= 0, got {self.tolerance!r}")
        if not self.max_wait > 0:
            raise ValueError(f"max_wait must be > 0, got {self.max_wait!r}")
        if not (isinstance(self.max_pending, int) and self.max_pending >= 1):
            raise ValueError(f"max_pending must be an int >= 1, got {self.max_pending!r}")
        if not self.max_gap > 0:
            raise ValueError(f"max_gap must be > 0, got {self.max_gap!r}")
        if not self.epoch_back > 0:
            raise ValueError(f"epoch_back must be > 0, got {self.epoch_back!r}")


@dataclass(frozen=True)
class Segment:
    """Joined samples without a gap: ``t`` (k,), ``q``, ``tau`` (k, N), ``qd`` (k, N)
    or None. ``reset`` is True when a gap larger than ``max_gap`` precedes it; ``epoch``
    when it is the first of a new stream epoch (its time starts over; ``reset`` too)."""

    t: np.ndarray
    q: np.ndarray
    tau: np.ndarray
    qd: np.ndarray | None
    reset: bool
    epoch: bool = False


class _Entry(NamedTuple):
    t: float
    seq: int | None
    vec: np.ndarray
    qd: np.ndarray | None
    segment: int | None = None


class Joiner:
    """Streaming join of states and torques with bounded buffers.

    Each ``add_*`` call returns the segments that became complete; concatenated over
    calls they are strictly increasing in ``t``.
    """

    def __init__(self, params: JoinParams = JoinParams()):
        self.params = params
        self._pending = {"state": deque(), "torque": deque()}
        self._last: dict[str, tuple[float, int | None] | None] = dict.fromkeys(STREAMS)
        self._latest_t = -np.inf       # newest message's first sample time
        self._last_emit: float | None = None
        self._last_segment: int | None = None
        self._rows: list[tuple] = []    # (t, q, tau, qd) rows, or blocks (+ True)
        self._rows_reset = False
        self._rows_epoch = False
        self._rows_blocks = False
        self._done: list[Segment] = []
        self._dropped = {s: dict.fromkeys(DROP_REASONS, 0) for s in STREAMS}
        self._joined = 0
        self._direct = 0
        self._gaps = 0
        self._segments = 0
        self._epochs = 0
        self.last_epoch: dict | None = None
        """The latest new epoch: ``stream``, ``cause`` ("time" or "seq"), ``from_t``,
        ``to_t``, ``epoch`` (its number, from 1); None before any."""

    # ------------------------------------------------------------------ public

    def add_states(self, batch: StateBatch) -> list[Segment]:
        """Feed one decoded ``joint_states`` message."""
        self._check_epoch("state", batch)
        self._arrived(batch.t)
        if batch.t.shape[0] > 1 and (self._pair_whole("state", batch, batch.q)
                                     or self._append_whole("state", batch)):
            return self._collect()
        for i in range(batch.t.shape[0]):
            qd = None if batch.qd is None else batch.qd[i]
            self._add("state", _Entry(float(batch.t[i]), _seq(batch.seq, i),
                                      batch.q[i], qd, _seq(batch.segment, i)))
        return self._collect()

    def add_torques(self, batch: TorqueBatch) -> list[Segment]:
        """Feed one decoded ``joint_torques`` message."""
        self._check_epoch("torque", batch)
        self._arrived(batch.t)
        if batch.t.shape[0] > 1 and (self._pair_whole("torque", batch, batch.tau)
                                     or self._append_whole("torque", batch)):
            return self._collect()
        for i in range(batch.t.shape[0]):
            self._add("torque", _Entry(float(batch.t[i]), _seq(batch.seq, i),
                                       batch.tau[i], None, _seq(batch.segment, i)))
        return self._collect()

    def add_samples(self, batch: SampleBatch) -> list[Segment]:
        """Feed one ``joint_samples`` message (already joined by the producer)."""
        self._check_epoch("sample", batch)
        self._arrived(batch.t)
        if self._samples_whole(batch):
            return self._collect()
        for i in range(batch.t.shape[0]):
            t = float(batch.t[i])
            if not self._accept("sample", t, _seq(batch.seq, i)):
                continue
            qd = None if batch.qd is None else batch.qd[i]
            if self._emit(t, batch.q[i], batch.tau[i], qd, ("sample",),
                          _seq(batch.segment, i)):
                self._direct += 1
            self._expire()
        return self._collect()

    def add_sample_run(self, batch: SampleBatch) -> list[Segment] | None:
        """Feed k single-sample ``joint_samples`` messages at once (row i is message i).

        Returns what k :meth:`add_samples` calls would have returned, concatenated,
        when nothing is pending and every message would be accepted (new on the
        stream, strictly increasing in ``t`` and ``seq``); None, with nothing changed,
        otherwise (the caller then adds them one by one)."""
        if self.has_pending or not self._samples_whole(batch):
            return None
        self._latest_t = max(self._latest_t, float(batch.t[-1]))
        return self._collect()

    def add_pair_run(self, states: StateBatch, torques: TorqueBatch,
                     torque_first: bool = False) -> list[Segment] | None:
        """Feed k single-sample messages of each stream that arrived alternating,
        ``s0, τ0, s1, τ1, …`` (or ``τ0, s0, τ1, s1, …`` with ``torque_first``).

        Returns what the 2k :meth:`add_states` / :meth:`add_torques` calls would have
        returned, concatenated, when it can tell that each message pairs with the one
        just before it and nothing is refused, late or timed out: nothing pending, both
        streams new and strictly increasing, each pair equal in ``seq`` (or within
        ``tolerance`` without ``seq``), each message later than the pair emitted
        before it, and no first message of a pair older than the timeout horizon when
        its partner arrives. None, with nothing changed, otherwise (the caller then
        adds them one by one)."""
        if self.has_pending:
            return None
        ts, tt = states.t, torques.t
        k = ts.shape[0]
        if k == 0 or tt.shape[0] != k or not self._accepts_whole("state", states) \
                or not self._accepts_whole("torque", torques):
            return None
        ss, st = states.seq, torques.seq
        if k > 1:
            for x in (ts, tt, ss, st):
                if x is not None and not (x[1:] > x[:-1]).all():
                    return None
            if not (tt[1:] > ts[:-1]).all():         # late against the previous pair
                return None
        if self.params.use_seq and ss is not None and st is not None:
            if not np.array_equal(ss, st):
                return None
        elif not (np.abs(ts - tt) <= self.params.tolerance).all():
            return None
        first, second = (tt, ts) if torque_first else (ts, tt)
        arrivals = np.empty(2 * k)
        arrivals[0::2], arrivals[1::2] = first, second
        newest = np.maximum.accumulate(np.maximum(arrivals, self._latest_t))
        if (first < newest[1::2] - self.params.max_wait).any():   # would time out
            return None
        segment = states.segment if states.segment is not None else torques.segment
        self._emit_run(SampleBatch(t=ts, q=states.q, tau=torques.tau, qd=states.qd,
                                   segment=segment))
        self._joined += k
        self._last["state"] = (float(ts[-1]), None if ss is None else int(ss[-1]))
        self._last["torque"] = (float(tt[-1]), None if st is None else int(st[-1]))
        self._latest_t = float(newest[-1])
        return self._collect()

    @property
    def epochs(self) -> int:
        """New stream epochs started so far (restarted producers)."""
        return self._epochs

    def flush(self) -> list[Segment]:
        """Give up on every pending sample (counted as ``timeout``), e.g. at shutdown."""
        for stream, dq in self._pending.items():
            self._dropped[stream]["timeout"] += len(dq)
            dq.clear()
        return self._collect()

    @property
    def counts(self) -> dict:
        """Snapshot: ``joined`` pairs, ``direct`` joint_samples, ``gaps``, ``pending``
        per stream and ``dropped[stream][reason]``."""
        return {
            "joined": self._joined,
            "direct": self._direct,
            "gaps": self._gaps,
            "segments": self._segments,
            "epochs": self._epochs,
            "last_epoch": None if self.last_epoch is None else dict(self.last_epoch),
            "pending": {s: len(dq) for s, dq in self._pending.items()},
            "dropped": {s: dict(r) for s, r in self._dropped.items()},
        }

    @property
    def has_pending(self) -> bool:
        """A state or torque waits for its partner."""
        return bool(self._pending["state"] or self._pending["torque"])

    @property
    def dropped_total(self) -> int:
        return sum(sum(r.values()) for r in self._dropped.values())

    # ------------------------------------------------------------------ internals

    def _check_epoch(self, stream: str, batch) -> None:
        """The epoch rule, on a message's first sample (inside a message ``t`` and
        ``seq`` strictly increase, so a restart can only fall between messages)."""
        last = self._last[stream]
        if last is None or batch.t.shape[0] == 0:
            return
        t0 = float(batch.t[0])
        seq0 = None if batch.seq is None else int(batch.seq[0])
        if last[0] - t0 > self.params.epoch_back:
            cause = "time"
        elif seq0 is not None and last[1] is not None and seq0 < last[1] and t0 > last[0]:
            cause = "seq"
        else:
            return
        for s, dq in self._pending.items():
            self._dropped[s]["restart"] += len(dq)
            dq.clear()
        self._close_rows()                 # the old epoch's rows end their segment
        self._rows_reset = self._rows_epoch = True  # the new epoch's first segment
        self._last = dict.fromkeys(STREAMS)
        self._latest_t = -np.inf
        self._last_emit = self._last_segment = None
        self._epochs += 1
        self.last_epoch = {"stream": stream, "cause": cause, "from_t": last[0],
                           "to_t": t0, "epoch": self._epochs}

    def _accepts_whole(self, stream: str, batch) -> bool:
        """Would :meth:`_accept` take every sample of this (validated, strictly
        increasing) message? Then only its first sample needs checking."""
        t0 = float(batch.t[0])
        last = self._last[stream]
        if last is not None:
            if t0 <= last[0]:
                return False
            if batch.seq is not None and last[1] is not None \
                    and int(batch.seq[0]) <= last[1]:
                return False
        return self._last_emit is None or t0 > self._last_emit

    def _samples_whole(self, batch: SampleBatch) -> bool:
        """Fast path of :meth:`add_samples`: the message taken as blocks of rows.

        Taken when every sample would be accepted (the first is new on the stream and
        later than anything emitted, and the message is strictly increasing in ``t``
        and ``seq``): then the sample-by-sample path only splits the rows where a gap
        or a ``segment`` change starts a new segment, which is done here on the row
        times, with the same segments and counters. False (nothing changed) otherwise.
        """
        if not self._accepts_whole("sample", batch):
            return False
        ts = batch.t.tolist()
        k = len(ts)
        if k > 1:
            if not all(a < b for a, b in zip(ts, ts[1:])):
                return False
            if batch.seq is not None:
                seqs = batch.seq.tolist()
                if not all(a < b for a, b in zip(seqs, seqs[1:])):
                    return False
        self._emit_run(batch)
        self._direct += k
        self._last["sample"] = (ts[-1], None if batch.seq is None else int(batch.seq[-1]))
        return True

    def _emit_run(self, batch: SampleBatch) -> None:
        """Emit every row of ``batch`` (rows known to be accepted: strictly increasing
        and later than anything emitted) as blocks, split where :meth:`_emit` would
        split row by row: at a gap longer than ``max_gap`` or a ``segment`` change."""
        ts = batch.t.tolist()
        segs = batch.segment.tolist() if batch.segment is not None else [None] * len(ts)
        last, start = self._last_emit, 0
        for i, (t, seg) in enumerate(zip(ts, segs)):    # what _emit decides for each row
            if self._starts_segment(t, last, seg):
                self._append_block(batch, start, i)
                self._close_rows()
                self._rows_reset = True
                start = i
            last = t
        self._append_block(batch, start, len(ts))
        self._last_emit = ts[-1]

    def _append_block(self, batch: SampleBatch, a: int, b: int) -> None:
        """Rows ``a:b`` of a message as one block of the open segment."""
        if a >= b:
            return
        qd = None if batch.qd is None else batch.qd[a:b]
        if self._rows and (self._rows[-1][3] is None) != (qd is None):
            self._close_rows()  # one segment has qd for every row or for none
        self._rows.append((batch.t[a:b], batch.q[a:b], batch.tau[a:b], qd, True))
        self._rows_blocks = True

    def _append_whole(self, stream: str, batch) -> bool:
        """Fast path of a message of k >= 2 rows: queue it whole when the other stream
        has nothing pending (no pairing can happen now): the same entries and counters
        as one by one (``tests/test_fast_paths.py``). One-row messages take the
        definition (:meth:`_add`), which costs less there
        (``benchmarks/fast_path_benchmark.py``)."""
        other = "torque" if stream == "state" else "state"
        if self._pending[other] or not self._accepts_whole(stream, batch):
            return False
        k = batch.t.shape[0]
        ts = batch.t.tolist()
        seqs = batch.seq.tolist() if batch.seq is not None else [None] * k
        segs = batch.segment.tolist() if batch.segment is not None else [None] * k
        vecs = list(batch.q if stream == "state" else batch.tau)
        qds = list(batch.qd) if stream == "state" and batch.qd is not None else [None] * k
        dq = self._pending[stream]
        dq.extend(map(_Entry, ts, seqs, vecs, qds, segs))
        while len(dq) > self.params.max_pending:
            dq.popleft()
            self._dropped[stream]["overflow"] += 1
        self._last[stream] = (ts[-1], seqs[-1])
        return True

    def _pair_whole(self, stream: str, batch, vecs: np.ndarray) -> bool:
        """Fast path of a message of k >= 2 rows: pair it whole with the other stream's
        pending head (one-row messages take the definition, as for
        :meth:`_append_whole`).

        Taken only when the sample-by-sample path would pair every sample of the
        message with the next pending one of the other stream, in order, with nothing
        refused — the common case of a producer sending states and torques of the same
        rows — so both paths give the same segments and counters. False (nothing
        changed) otherwise.
        """
        other = "torque" if stream == "state" else "state"
        mine, theirs = self._pending[stream], self._pending[other]
        k = batch.t.shape[0]
        if mine or len(theirs) < k:
            return False
        if not self._accepts_whole(stream, batch):
            return False
        head = [theirs[i] for i in range(k)] if k < 64 else list(theirs)[:k]
        ts = batch.t.tolist()
        if self.params.use_seq and batch.seq is not None \
                and all(e.seq is not None for e in head):
            if [e.seq for e in head] != batch.seq.tolist():
                return False
        elif any(e.seq is not None for e in head) and batch.seq is not None \
                and self.params.use_seq:
            return False
        else:
            # time pairing: every pair within tolerance, and each sample strictly
            # closer than the next pending partner (what the merge would decide)
            tol = self.params.tolerance
            if not all(abs(e.t - t) <= tol for e, t in zip(head, ts)):
                return False
        segs = batch.segment.tolist() if batch.segment is not None else [None] * k
        for i, e in enumerate(head):
            theirs.popleft()
            seg = segs[i]
            if stream == "torque":
                segment = e.segment if e.segment is not None else seg
                ok = self._emit(e.t, e.vec, vecs[i], e.qd, ("state", "torque"), segment)
            else:
                qd = None if batch.qd is None else batch.qd[i]
                segment = seg if seg is not None else e.segment
                ok = self._emit(ts[i], vecs[i], e.vec, qd, ("state", "torque"), segment)
            if ok:
                self._joined += 1
        self._last[stream] = (float(batch.t[-1]),
                              None if batch.seq is None else int(batch.seq[-1]))
        return True

    def _accept(self, stream: str, t: float, seq: int | None) -> bool:
        """Per-stream order check and the 'late' check; counts what it refuses."""
        last = self._last[stream]
        if last is not None:
            last_t, last_seq = last
            both_seq = seq is not None and last_seq is not None
            if t == last_t or (both_seq and seq == last_seq):
                self._dropped[stream]["duplicate"] += 1
                return False
            if t < last_t or (both_seq and seq < last_seq):
                self._dropped[stream]["out_of_order"] += 1
                return False
        if self._last_emit is not None and t <= self._last_emit:
            # its time has already been joined past: the partner cannot come any more
            self._last[stream] = (t, seq)
            self._dropped[stream]["late"] += 1
            return False
        self._last[stream] = (t, seq)
        return True

    def _add(self, stream: str, entry: _Entry) -> None:
        if not self._accept(stream, entry.t, entry.seq):
            return
        dq = self._pending[stream]
        dq.append(entry)
        if len(dq) > self.params.max_pending:
            dq.popleft()
            self._dropped[stream]["overflow"] += 1
        self._match()

    def _match(self) -> None:
        states, torques = self._pending["state"], self._pending["torque"]
        tol, use_seq = self.params.tolerance, self.params.use_seq
        while states and torques:
            a, b = states[0], torques[0]
            if use_seq and a.seq is not None and b.seq is not None:
                order = (a.seq > b.seq) - (a.seq < b.seq)
            else:
                d = a.t - b.t
                order = 0 if abs(d) <= tol else (1 if d > 0 else -1)
            if order == 0:
                states.popleft()
                torques.popleft()
                segment = a.segment if a.segment is not None else b.segment
                if self._emit(a.t, a.vec, b.vec, a.qd, ("state", "torque"), segment):
                    self._joined += 1
            elif order < 0:
                states.popleft()
                self._dropped["state"]["unmatched"] += 1
            else:
                torques.popleft()
                self._dropped["torque"]["unmatched"] += 1

    def _arrived(self, t: np.ndarray) -> None:
        """A message arrived: its *first* sample moves the timeout horizon, so that a
        batch longer than ``max_wait`` does not time its own samples out before the
        other stream's batch for the same span arrives."""
        if t.shape[0]:
            self._latest_t = max(self._latest_t, float(t[0]))
        self._expire()

    def _expire(self) -> None:
        horizon = self._latest_t - self.params.max_wait
        for stream, dq in self._pending.items():
            while dq and dq[0].t < horizon:
                dq.popleft()
                self._dropped[stream]["timeout"] += 1

    def _emit(self, t: float, q, tau, qd, streams: tuple[str, ...],
              segment: int | None = None) -> bool:
        if self._last_emit is not None and t <= self._last_emit:
            # only when joint_samples and pairs interleave
            for stream in streams:
                self._dropped[stream]["late"] += 1
            return False
        if self._starts_segment(t, self._last_emit, segment):
            self._close_rows()
            self._rows_reset = True
        if self._rows and (self._rows[-1][3] is None) != (qd is None):
            self._close_rows()  # one segment has qd for every row or for none
        self._rows.append((t, q, tau, qd))
        self._last_emit = t
        return True

    def _starts_segment(self, t: float, last: float | None, segment: int | None) -> bool:
        """The cut rule: does a row at ``t``, emitted after one at ``last``, start a new
        segment (a reset)? Yes after a gap longer than ``max_gap`` (counted in
        ``gaps``), or when the producer's ``segment`` changes (counted in
        ``segments``): the data are discontinuous (a new trajectory of a replayed
        recording), a reset as for a gap, without a time jump. Remembers ``segment``."""
        new = False
        if last is not None:
            if t - last > self.params.max_gap:
                self._gaps += 1
                new = True
            elif segment is not None and self._last_segment is not None \
                    and segment != self._last_segment:
                self._segments += 1
                new = True
        if segment is not None:
            self._last_segment = segment
        return new

    def _close_rows(self) -> None:
        rows = self._rows
        if not rows:
            return
        if not self._rows_blocks:           # rows only (the pairing paths)
            t, q, tau, qd = zip(*rows)
            seg = Segment(t=np.array(t), q=np.array(q), tau=np.array(tau),
                          qd=None if qd[0] is None else np.array(qd),
                          reset=self._rows_reset)
        elif len(rows) == 1:                # one block of one message
            t, q, tau, qd, _ = rows[0]
            seg = Segment(t=t, q=q, tau=tau, qd=qd, reset=self._rows_reset)
        else:
            blocks = [r[:4] if len(r) == 5 else
                      (np.array([r[0]]), r[1][None, :], r[2][None, :],
                       None if r[3] is None else r[3][None, :]) for r in rows]
            t, q, tau, qd = zip(*blocks)
            seg = Segment(t=np.concatenate(t), q=np.concatenate(q),
                          tau=np.concatenate(tau),
                          qd=None if qd[0] is None else np.concatenate(qd),
                          reset=self._rows_reset)
        if self._rows_epoch:
            seg = dataclasses.replace(seg, epoch=True)
        self._done.append(seg)
        self._rows, self._rows_reset, self._rows_blocks = [], False, False
        self._rows_epoch = False

    def _collect(self) -> list[Segment]:
        self._close_rows()
        done, self._done = self._done, []
        return done


def _seq(seq: np.ndarray | None, i: int) -> int | None:
    return None if seq is None else int(seq[i])
