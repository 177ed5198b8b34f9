"""Record every input and output key of a robot to MCAP (``pwmp record``).

One MCAP channel per zenoh key (``robots/r1/joint_states``, ``robots/r1/alarms/axis2``,
...), each with a schema: the payloads are the wire's msgpack (message encoding
``msgpack``) or JSON (``json``), described by a JSON Schema (schema encoding
``jsonschema``) of the wire contract (``docs/wire.md``). ``log_time`` and
``publish_time`` are the reception time as integer nanoseconds (wall clock), which is
what ``pwmp replay`` paces by. With ``transcode_json=True`` msgpack payloads are stored
as JSON, which Foxglove decodes natively.

With ``ros2=True`` the file is a ROS 2 MCAP (profile ``ros2``) that Foxglove and
``rosbags`` open: ``joint_states`` / ``joint_samples`` become
``sensor_msgs/msg/JointState`` on ``/<robot>/joint_states`` (``joint_torques``: effort
only, on ``/<robot>/joint_torques``), alarms and localisation one
``diagnostic_msgs/msg/DiagnosticArray`` per change on ``/<robot>/diagnostics``
(:class:`pwmp.agent.ros2.Diagnostics`), all CDR with ``ros2msg`` schemas; the other
keys (residuals, status) are kept as schemaless JSON channels.

Threads: the zenoh callback copies (key, bytes, encoding, time) into a bounded queue
(``put_nowait``, overflow counted); one writer thread owns the MCAP writer.
"""

from __future__ import annotations

import json
import logging
import queue
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Self

import zenoh

from pwmp.agent import wire

log = logging.getLogger("pwmp.record")

_NUM = {"type": "number"}
_VEC = {"type": "array", "items": _NUM}
_T = {"oneOf": [_NUM, _VEC], "description": "seconds on the robot's clock (a list "
      "in the batch form)"}
_MAYBE_BATCH = {"oneOf": [_VEC, {"type": "array", "items": _VEC}]}
_INT = {"oneOf": [{"type": "integer"}, {"type": "array", "items": {"type": "integer"}}]}

SCHEMAS: dict[str, dict] = {
    "joint_states": {"required": ["t", "q"], "properties": {
        "t": _T, "q": _MAYBE_BATCH, "qd": _MAYBE_BATCH, "seq": _INT, "segment": _INT}},
    "joint_torques": {"required": ["t", "tau"], "properties": {
        "t": _T, "tau": _MAYBE_BATCH, "seq": _INT, "segment": _INT}},
    "joint_samples": {"required": ["t", "q", "tau"], "properties": {
        "t": _T, "q": _MAYBE_BATCH, "tau": _MAYBE_BATCH, "qd": _MAYBE_BATCH,
        "seq": _INT, "segment": _INT}},
    "alarm": {"required": ["v", "axis", "type", "t", "state"], "properties": {
        "v": {"const": 1}, "axis": {"type": "integer", "minimum": 1},
        "type": {"enum": ["alarm", "state"]}, "t": _NUM,
        "kind": {"enum": ["active", "cleared", "acked", "reset", "severity"]},
        "state": {"type": "string"}, "M": {"type": ["number", "null"]},
        "eta": _NUM, "ratio": {"type": ["number", "null"]},
        "severity": {"type": "integer"}, "peak_ratio": {"type": ["number", "null"]}}},
    "localisation": {"required": ["v", "t", "faulty_axis", "active", "ranking"],
                     "properties": {
        "v": {"const": 1}, "t": _NUM, "faulty_axis": {"type": ["integer", "null"]},
        "active": {"type": "array", "items": {"type": "integer"}},
        "ranking": {"type": "array", "items": {"type": "object", "properties": {
            "axis": {"type": "integer"}, "ratio": {"type": ["number", "null"]}}}},
        "several": {"type": "boolean"}}},
    "residuals": {"required": ["v", "t", "M", "eta", "ratio"], "properties": {
        "v": {"const": 1}, "t": _T, "M": _MAYBE_BATCH, "eta": _VEC,
        "ratio": _MAYBE_BATCH}},
}


def schema_kind(key: str) -> str:
    """The schema of a key: its last chunk, ``alarm`` under ``alarms/``, else
    ``other`` (recorded with a permissive schema)."""
    parts = key.split("/")
    if len(parts) >= 2 and parts[-2] == "alarms":
        return "alarm"
    return parts[-1] if parts[-1] in SCHEMAS else "other"


def json_schema(kind: str) -> bytes:
    body = SCHEMAS.get(kind, {})
    doc = {"$schema": "https://json-schema.org/draft/2020-12/schema",
           "title": f"pwmp.{kind}",
           "description": f"pwmp wire schema {wire.WIRE_SCHEMA}: {kind} "
                          "(docs/wire.md); payloads are msgpack or JSON as the "
                          "channel's message encoding says",
           "type": "object", **body}
    return json.dumps(doc, sort_keys=True).encode()


@dataclass
class RecordStats:
    messages: int = 0
    channels: int = 0
    overflow: int = 0
    bytes: int = 0

    def summary(self, path) -> str:
        return (f"recorded {self.messages} messages on {self.channels} channel(s) "
                f"({self.bytes} payload bytes) to {path}"
                + (f"; {self.overflow} dropped (queue full)" if self.overflow else ""))


class Recorder:
    """Subscribe to ``<prefix>/<robot>/**`` and write MCAP until :meth:`stop`.

    Usage::

        with Recorder("run.mcap", "r1").start(session) as rec:
            stop_event.wait(duration)
        print(rec.stats.summary(rec.path))
    """

    def __init__(self, path: str | Path, robot: str, prefix: str = "robots", *,
                 transcode_json: bool = False, queue_size: int = 65536,
                 ros2: bool = False, joints: tuple[str, ...] | None = None):
        self.path = Path(path)
        self.key = f"{prefix}/{robot}/**"
        self.transcode_json = transcode_json or ros2
        self.ros2 = _Ros2Channels(robot, joints) if ros2 else None
        self.stats = RecordStats()
        self._q: queue.Queue = queue.Queue(maxsize=queue_size)
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._sub = None
        self._lock = threading.Lock()

    def open(self) -> Recorder:
        """Create the file and start the writer thread (no zenoh yet)."""
        from mcap.writer import Writer

        self._file = self.path.open("wb")
        self._writer = Writer(self._file)
        self._writer.start(profile="ros2" if self.ros2 else "", library="pwmp record")
        self._schemas: dict[str, int] = {}
        self._channels: dict[tuple[str, str], int] = {}
        self._seq = 0
        self._thread = threading.Thread(target=self._run, name="pwmp-record",
                                        daemon=True)
        self._thread.start()
        return self

    def start(self, session: zenoh.Session) -> Recorder:
        """:meth:`open`, then :meth:`attach` to ``session``."""
        return self.open().attach(session)

    def attach(self, session: zenoh.Session) -> Recorder:
        """Subscribe to the robot's keys on ``session`` (after :meth:`open`)."""
        self._sub = session.declare_subscriber(self.key, self._callback)
        return self

    def put(self, key: str, payload: bytes, encoding: str = wire.MSGPACK,
            t_ns: int | None = None) -> None:
        """Queue one message for writing (what the subscriber callback does)."""
        item = (key, payload, encoding, time.time_ns() if t_ns is None else t_ns)
        try:
            self._q.put_nowait(item)
        except queue.Full:
            with self._lock:
                self.stats.overflow += 1

    def _callback(self, sample: zenoh.Sample) -> None:
        self.put(str(sample.key_expr), bytes(sample.payload), str(sample.encoding))

    def _run(self) -> None:
        while not (self._stop.is_set() and self._q.empty()):
            try:
                item = self._q.get(timeout=0.05)
            except queue.Empty:
                continue
            try:
                self._write(*item)
            except Exception:  # one bad message must not end the recording
                log.exception("cannot record a message on %s", item[0])

    def _write(self, key: str, payload: bytes, encoding: str, t_ns: int) -> None:
        if self.ros2 is not None:
            messages = self.ros2.convert(key, payload, encoding)
            if messages is not None:
                for topic, typename, data in messages:
                    self._add(self._ros2_channel(topic, typename), t_ns, data)
                return
        is_json = "json" in encoding
        if self.transcode_json and not is_json:
            try:
                payload = wire.encode(wire.decode_output(payload, wire.MSGPACK), "json")
                encoding, is_json = wire.JSON, True
            except Exception:  # not decodable: keep the bytes as they came
                log.debug("cannot transcode %s", key, exc_info=True)
        ch = self._channels.get((key, encoding))
        if ch is None and self.ros2 is not None:    # a ROS 2 file: schemaless JSON
            ch = self._channels[(key, encoding)] = self._writer.register_channel(
                topic=key, message_encoding="json" if is_json else "msgpack",
                schema_id=0, metadata={"zenoh_encoding": encoding,
                                       "wire_schema": str(wire.WIRE_SCHEMA)})
            self.stats.channels += 1
        if ch is None:
            kind = schema_kind(key)
            sid = self._schemas.get(kind)
            if sid is None:
                sid = self._schemas[kind] = self._writer.register_schema(
                    name=f"pwmp.{kind}", encoding="jsonschema", data=json_schema(kind))
            ch = self._channels[(key, encoding)] = self._writer.register_channel(
                topic=key, message_encoding="json" if is_json else "msgpack",
                schema_id=sid, metadata={"zenoh_encoding": encoding,
                                         "wire_schema": str(wire.WIRE_SCHEMA)})
            self.stats.channels += 1
        self._add(ch, t_ns, payload)

    def _add(self, ch: int, t_ns: int, payload: bytes) -> None:
        self._writer.add_message(channel_id=ch, log_time=t_ns, data=payload,
                                 publish_time=t_ns, sequence=self._seq)
        self._seq += 1
        self.stats.messages += 1
        self.stats.bytes += len(payload)

    def _ros2_channel(self, topic: str, typename: str) -> int:
        from pwmp.models.io.ros2msg import message_definition

        ch = self._channels.get((topic, "cdr"))
        if ch is None:
            sid = self._schemas.get(typename)
            if sid is None:
                sid = self._schemas[typename] = self._writer.register_schema(
                    name=typename, encoding="ros2msg",
                    data=message_definition(typename).encode())
            ch = self._channels[(topic, "cdr")] = self._writer.register_channel(
                topic=topic, message_encoding="cdr", schema_id=sid,
                metadata={"offered_qos_profiles": ""})
            self.stats.channels += 1
        return ch

    def stop(self, timeout: float = 10.0) -> RecordStats:
        """Undeclare the subscriber, write what is queued, finish the file."""
        if self._sub is not None:
            try:
                self._sub.undeclare()
            except Exception:  # session already closed
                log.debug("undeclare failed", exc_info=True)
            self._sub = None
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout)
            if self._thread.is_alive():
                log.error("record writer did not finish within %.1f s", timeout)
            else:
                self._writer.finish()
                self._file.close()
            self._thread = None
        return self.stats

    def __enter__(self) -> Self:
        return self

    def __exit__(self, *exc) -> None:
        self.stop()


class _Ros2Channels:
    """Wire payloads -> ``(topic, type, CDR)`` of a ROS 2 MCAP (``ros2=True``).

    Joint names are ``joints`` or ``axis1..axisN``; the header stamp is the sample's
    ``t`` (s -> integer ns). Keys without a ROS 2 form give None (kept as JSON)."""

    def __init__(self, robot: str, joints: tuple[str, ...] | None):
        self.robot, self.joints = robot, joints
        self.diagnostics = None

    def _names(self, n: int) -> list[str]:
        if self.joints is not None and len(self.joints) == n:
            return list(self.joints)
        return [f"axis{k}" for k in range(1, n + 1)]

    def convert(self, key: str, payload: bytes, encoding: str) -> list | None:
        from pwmp.agent.ros2 import Diagnostics
        from pwmp.models.io import ros2msg

        kind = schema_kind(key)
        enc = wire.JSON if "json" in encoding else wire.MSGPACK
        if kind in ("joint_states", "joint_torques", "joint_samples"):
            decode = {"joint_states": wire.decode_joint_states,
                      "joint_torques": wire.decode_joint_torques,
                      "joint_samples": wire.decode_joint_samples}[kind]
            try:
                batch = decode(payload, None, encoding=enc)
            except wire.WireError:
                return None                      # kept as it came, like any other
            q = getattr(batch, "q", None)
            tau = getattr(batch, "tau", None)
            n = (q if q is not None else tau).shape[1]
            names = self._names(n)
            topic = f"/{self.robot}/" + ("joint_torques" if kind == "joint_torques"
                                         else "joint_states")
            out = []
            for i, t in enumerate(batch.t):
                out.append((topic, ros2msg.JOINT_STATE, ros2msg.encode_joint_state(
                    int(round(float(t) * 1e9)), names,
                    () if q is None else q[i],
                    () if getattr(batch, "qd", None) is None else batch.qd[i],
                    () if tau is None else tau[i])))
            return out
        if kind not in ("alarm", "localisation"):
            return None
        try:
            body = wire.decode_output(payload, enc)
        except Exception:
            return None
        if not isinstance(body, dict):
            return None
        if self.diagnostics is None:
            n = len(self.joints) if self.joints else 0
            self.diagnostics = Diagnostics(self.robot, n, self.joints)
        diag = self.diagnostics
        if kind == "alarm":
            axis = body.get("axis")
            if not isinstance(axis, int) or axis < 1:
                return None
            while len(diag.axes) < axis:         # axes appear as they report
                diag.axes.append({"state": "normal"})
            diag.alarm(body)
        else:
            diag.localisation(body)
        return [(f"/{self.robot}/diagnostics", ros2msg.DIAGNOSTIC_ARRAY, diag.encode())]
