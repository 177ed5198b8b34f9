"""Replay a recording on the agent's input keys, exactly as a live robot would send it.

Two sources, one publisher:

- a CSV recording (:mod:`pwmp.models.core.recording`): row ``r`` goes out at ``t = r · dt`` — the
  concatenated timeline of ``pwmp detect`` (:func:`pwmp.models.core.pipeline.detect_recording`),
  so the agent's alarm times map back to rows with ``round(t / dt)``. ``seq`` is the row
  and ``segment`` the trajectory's ordinal: a new trajectory resets the agent's
  derivative and metric buffers as ``pwmp detect`` does at each trajectory start;
- an MCAP file written by ``pwmp record`` (:mod:`pwmp.agent.record`): the recorded input
  payloads are republished byte for byte, paced by their ``log_time``.

Either way the messages travel the same path live data does (zenoh → the agent's
subscribers → wire decode → join → pipeline); nothing is injected behind the bus.

Pacing is real time × ``speed`` against a monotonic clock; ``speed = 0`` sends as fast
as zenoh accepts. Publishers are reliable with congestion control ``BLOCK``, so a slow
link slows the replay down instead of losing samples.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path

import msgpack
import numpy as np
import zenoh

from pwmp.agent import wire
from pwmp.agent.counters import INPUTS
from pwmp.agent.delivery import AgentCounts, Delivery, query_counts, settle
from pwmp.models.core.errors import PwmpError

log = logging.getLogger("pwmp.replay")

INPUT_SUFFIXES = tuple(INPUTS)  # the input keys (agent.counters.INPUTS)


class ReplayError(PwmpError):
    """A recording that cannot be replayed, or a bus nobody listens to."""


@dataclass(frozen=True)
class Message:
    """One input message: ``<prefix>/<robot>/<suffix>`` with its payload.

    ``at`` is its send time in seconds after the first message (before ``speed``);
    ``robot``/``prefix`` are the recorded ones (MCAP) or None (use the replayer's);
    ``samples`` counts the rows it carries (for the summary); ``t`` is the robot time of
    its last sample when it differs from ``at`` (an MCAP recorded at another speed).
    """

    suffix: str
    payload: bytes
    encoding: str
    at: float
    samples: int
    robot: str | None = None
    prefix: str | None = None
    t: float | None = None


# --------------------------------------------------------------------------- sources


def recording_dt(rec) -> float:
    """Sample period of a recording: :func:`pwmp.models.core.recording.median_dt` (the period
    ``pwmp inject`` uses for its concatenated timeline)."""
    from pwmp.models.core.recording import median_dt

    return median_dt(rec)


def recording_messages(rec, *, batch: int = 1, combined: bool = False,
                       dt: float | None = None, loop_index: int = 0
                       ) -> Iterator[Message]:
    """Messages of a :class:`pwmp.models.core.recording.Recording` on the ``t = row · dt`` timeline.

    Parameters
    ----------
    rec : Recording
    batch : int
        Rows per message (the wire's batch form when > 1); a batch never spans two
        trajectories.
    combined : bool
        One ``joint_samples`` message instead of ``joint_states`` + ``joint_torques``.
    dt : float, optional
        Sample period; default :func:`recording_dt`.
    loop_index : int
        For ``--loop``: pass ``i`` lets rows continue at ``i · n_rows`` (times,
        ``seq`` and ``segment`` keep increasing, so the agent accepts the repetition).
    """
    if batch < 1:
        raise ReplayError(f"batch must be >= 1, got {batch}")
    dt = recording_dt(rec) if dt is None else float(dt)
    n = rec.n_samples
    row0 = loop_index * n
    segments = rec.segments()
    seg0 = loop_index * len(segments)
    pack = msgpack.Packer(use_bin_type=True).pack
    for j, sl in enumerate(segments):
        segment = seg0 + j
        for a in range(sl.start, sl.stop, batch):
            b = min(a + batch, sl.stop)
            rows = np.arange(a, b) + row0
            t = rows * dt
            at = float(t[-1])          # a batch leaves once its last row exists
            single = batch == 1
            tt = float(t[0]) if single else t.tolist()
            seq = int(rows[0]) if single else rows.tolist()
            sg = segment if single else [segment] * (b - a)

            def vec(x, a=a, b=b, single=single):
                return x[a].tolist() if single else x[a:b].tolist()
            states = {"t": tt, "q": vec(rec.q), "seq": seq, "segment": sg}
            if rec.qd is not None:
                states["qd"] = vec(rec.qd)
            if combined:
                states["tau"] = vec(rec.tau)
                yield Message("joint_samples", pack(states), wire.MSGPACK, at, b - a)
                continue
            torques = {"t": tt, "tau": vec(rec.tau), "seq": seq, "segment": sg}
            yield Message("joint_states", pack(states), wire.MSGPACK, at, b - a)
            yield Message("joint_torques", pack(torques), wire.MSGPACK, at, 0)


def mcap_messages(path: str | Path, *, loop_index: int = 0,
                  span: tuple[float, int, int] | None = None) -> Iterator[Message]:
    """Input messages of an MCAP file written by ``pwmp record``, in ``log_time`` order.

    Output channels (alarms, residuals, ...) are skipped. With ``loop_index > 0`` the
    payloads' ``t``, ``seq`` and ``segment`` are shifted by ``loop_index ·`` ``span``
    (``(seconds, seq, segments)`` of one pass, see :func:`mcap_span`).
    """
    from mcap.reader import make_reader

    try:
        yield from _mcap_messages(path, make_reader, loop_index, span)
    except ReplayError:
        raise
    except Exception as exc:  # noqa: BLE001 - mcap raises many types on damaged files
        # (InvalidMagic, EndOfFile, struct.error, OSError from a seek, ...)
        raise ReplayError(f"{path}: not a readable MCAP file "
                          f"({type(exc).__name__}: {exc})") from None


def _mcap_messages(path, make_reader, loop_index, span) -> Iterator[Message]:
    with open(path, "rb") as f:
        reader = make_reader(f)
        t0 = None
        for _schema, channel, message in reader.iter_messages(log_time_order=True):
            parts = channel.topic.split("/")
            if len(parts) < 3 or parts[-1] not in INPUT_SUFFIXES:
                continue
            t0 = message.log_time if t0 is None else t0
            encoding = channel.metadata.get("zenoh_encoding") or (
                wire.JSON if channel.message_encoding == "json" else wire.MSGPACK)
            payload = bytes(message.data)
            at = (message.log_time - t0) * 1e-9
            if loop_index and span is not None:
                payload = _shift(payload, encoding, *(loop_index * np.array(span)))
                at += loop_index * span[0]
            n, t_last = _count(payload, encoding)
            yield Message(parts[-1], payload, encoding, at,
                          n if parts[-1] != "joint_torques" else 0,
                          robot=parts[-2], prefix="/".join(parts[:-2]), t=t_last)


def mcap_span(path: str | Path) -> tuple[float, int, int]:
    """``(seconds, seq, segments)`` to add per ``--loop`` pass of an MCAP replay: just
    past the largest ``t``, ``seq`` and ``segment`` found in its input payloads."""
    t_max, seq_max, seg_max = 0.0, -1, -1
    for m in mcap_messages(path):
        obj = wire.decode_output(m.payload, m.encoding)
        t_max = max(t_max, float(np.max(obj.get("t", 0.0))))
        if obj.get("seq") is not None:
            seq_max = max(seq_max, int(np.max(obj["seq"])))
        if obj.get("segment") is not None:
            seg_max = max(seg_max, int(np.max(obj["segment"])))
    return t_max + 1.0, seq_max + 1, seg_max + 1


def _shift(payload: bytes, encoding: str, dt: float, dseq: float, dseg: float) -> bytes:
    obj = wire.decode_output(payload, encoding)
    for name, d in (("t", dt), ("seq", int(dseq)), ("segment", int(dseg))):
        v = obj.get(name)
        if v is None:
            continue
        obj[name] = [x + d for x in v] if isinstance(v, list) else v + d
    return wire.encode(obj, "json" if encoding == wire.JSON else "msgpack")


def _count(payload: bytes, encoding: str) -> tuple[int, float | None]:
    """(samples, robot time of the last one) of an input payload; (0, None) if broken."""
    try:
        t = wire.decode_output(payload, encoding).get("t")
        if isinstance(t, list):
            return len(t), (float(t[-1]) if t else None)
        return 1, (None if t is None else float(t))
    except (ValueError, TypeError, msgpack.ExtraData, msgpack.FormatError,
            msgpack.StackError):  # a recorded malformed message is replayed as it was
        return 0, None


# --------------------------------------------------------------------------- publisher


@dataclass
class ReplayStats:
    messages: int = 0
    samples: int = 0
    passes: int = 0
    wall_s: float = 0.0
    span_s: float = 0.0                 # robot time covered (first to last sample)
    stopped: bool = False
    _t0: float | None = None

    def add(self, m: Message) -> None:
        """Count one published message."""
        self.messages += 1
        self.samples += m.samples
        t = m.at if m.t is None else m.t
        self._t0 = t if self._t0 is None else min(self._t0, t)
        self.span_s = max(self.span_s, t - self._t0)

    def summary(self) -> str:
        rate = self.samples / self.wall_s if self.wall_s > 0 else float("inf")
        return (f"replayed {self.samples} samples in {self.messages} messages "
                f"({self.passes} pass(es), {self.span_s:.2f} s of robot time) in "
                f"{self.wall_s:.2f} s: {rate:.0f} samples/s"
                + (" (stopped)" if self.stopped else ""))


class Replayer:
    """Publishes :class:`Message` streams on ``<prefix>/<robot>/<suffix>``.

    Parameters
    ----------
    session : zenoh.Session
    robot, prefix : str or None
        Override the recorded robot/prefix (None keeps an MCAP's, and is required for
        CSV sources).
    speed : float
        Real time × ``speed``; 0 = as fast as possible.
    wait_subscribers : float or None
        Before the first message on each key, wait up to this many seconds for a
        matching subscriber (the agent), else :class:`ReplayError`; None skips the
        check.
    stop : threading.Event, optional
        Set it to end the replay early (checked between messages and while pacing).
    check_timeout : float or None
        Read each robot's agent status before its first message and, in :meth:`verify`,
        after the last (:mod:`pwmp.agent.delivery`), waiting up to this many seconds per
        query; None sends without accounting.
    """

    def __init__(self, session: zenoh.Session, robot: str | None = None,
                 prefix: str | None = None, *, speed: float = 1.0,
                 wait_subscribers: float | None = 10.0,
                 stop: threading.Event | None = None,
                 check_timeout: float | None = None,
                 clock: Callable[[], float] = time.monotonic):
        if not speed >= 0:
            raise ReplayError(f"speed must be >= 0, got {speed}")
        self.session, self.robot, self.prefix = session, robot, prefix
        self.speed, self.wait_subscribers = float(speed), wait_subscribers
        self.stop = stop or threading.Event()
        self._clock = clock
        self._pubs: dict[str, zenoh.Publisher] = {}
        self.check_timeout = check_timeout
        self.deliveries: dict[str, Delivery] = {}
        self._baseline: dict[str, AgentCounts | None] = {}

    def key(self, m: Message) -> str:
        robot = self.robot or m.robot
        prefix = self.prefix or m.prefix or "robots"
        if robot is None:
            raise ReplayError("no robot name: give --robot")
        return f"{prefix}/{robot}/{m.suffix}"

    def _publisher(self, key: str) -> zenoh.Publisher:
        pub = self._pubs.get(key)
        if pub is None:
            pub = self._pubs[key] = self.session.declare_publisher(
                key, congestion_control=zenoh.CongestionControl.BLOCK,
                reliability=zenoh.Reliability.RELIABLE, priority=zenoh.Priority.DATA)
            if self.wait_subscribers is not None and not wait_matching(
                    pub, self.wait_subscribers):
                raise ReplayError(f"no subscriber on {key} within "
                                  f"{self.wait_subscribers:g} s (is the agent running "
                                  "and connected to the same router?)")
            base = key.rsplit("/", 1)[0]
            if base not in self.deliveries:
                self.deliveries[base] = Delivery(base)
                if self.check_timeout is not None:
                    self._baseline[base] = query_counts(self.session, base,
                                                        self.check_timeout)
        return pub

    def verify(self, timeout: float = 10.0) -> list[Delivery]:
        """Each robot's balance after the replay (before :meth:`close` of the session):
        sent against what its agent counted, polled up to ``timeout`` seconds."""
        settle(self.deliveries, self._baseline,
               lambda base: query_counts(self.session, base, self.check_timeout or 5.0),
               timeout=timeout)
        return list(self.deliveries.values())

    def run(self, passes: Iterable[Iterable[Message]]) -> ReplayStats:
        """Publish every message of every pass (each an iterable of messages)."""
        stats = ReplayStats()
        start = None
        try:
            for messages in passes:
                for m in messages:
                    key = self.key(m)
                    pub = self._publisher(key)
                    if start is None:
                        start = self._clock()
                    if self.speed > 0:
                        delay = start + m.at / self.speed - self._clock()
                        if delay > 0 and self.stop.wait(delay):
                            stats.stopped = True
                    if self.stop.is_set():
                        stats.stopped = True
                        return stats
                    pub.put(m.payload, encoding=zenoh.Encoding(m.encoding))
                    d = self.deliveries[key.rsplit("/", 1)[0]]
                    d.sent[INPUTS.get(m.suffix, m.suffix)] += 1
                    d.samples += m.samples
                    stats.add(m)
                stats.passes += 1
            return stats
        finally:
            stats.wall_s = self._clock() - start if start is not None else 0.0
            self.close()

    def close(self) -> None:
        for pub in self._pubs.values():
            try:
                pub.undeclare()
            except Exception:  # session already closed
                log.debug("undeclare failed", exc_info=True)
        self._pubs.clear()


def wait_matching(publisher: zenoh.Publisher, timeout: float) -> bool:
    """True once ``publisher`` has a matching subscriber (event from a listener),
    False after ``timeout`` seconds."""
    ev = threading.Event()
    listener = publisher.declare_matching_listener(
        lambda status: ev.set() if status.matching else None)
    try:
        return ev.is_set() or publisher.matching_status.matching or ev.wait(timeout)
    finally:
        listener.undeclare()


def source_passes(data: str | Path, *, loop: bool = False, batch: int = 1,
                  combined: bool = False, dt: float | None = None,
                  max_passes: int | None = None, recording=None
                  ) -> tuple[Iterator, str]:
    """``(passes, kind)`` for a CSV(.gz) recording or an MCAP file; ``loop`` repeats
    forever (or ``max_passes`` times). ``recording``, a loaded
    :class:`~pwmp.models.core.recording.Recording` (a rosbag2 folder or vendor log read
    by :func:`pwmp.models.io.load.load_any`), is replayed like a CSV instead of
    ``data``."""
    path = Path(data)
    n = max_passes if max_passes is not None else (None if loop else 1)
    if recording is not None:
        return _recording_passes(recording, n, batch, combined, dt), "csv"
    if not path.is_file():
        raise ReplayError(f"{path}: file not found")
    if path.suffix == ".mcap":
        if batch != 1 or combined:
            raise ReplayError("--batch/--combined apply to CSV recordings; an MCAP is "
                              "replayed as it was recorded")
        span = mcap_span(path) if (loop or (n or 0) > 1) else None

        def gen():
            i = 0
            while n is None or i < n:
                yield mcap_messages(path, loop_index=i, span=span)
                i += 1
        return gen(), "mcap"
    from pwmp.models.core.recording import load_recording

    return _recording_passes(load_recording(path), n, batch, combined, dt), "csv"


def _recording_passes(rec, n: int | None, batch: int, combined: bool,
                      dt: float | None) -> Iterator:
    i = 0
    while n is None or i < n:
        yield recording_messages(rec, batch=batch, combined=combined, dt=dt,
                                 loop_index=i)
        i += 1
