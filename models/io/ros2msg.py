"""ROS 2 messages pwmp reads and writes: ``sensor_msgs/msg/JointState`` in,
``diagnostic_msgs/msg/DiagnosticArray`` out, CDR by the ``rosbags`` typestore.

Nothing here parses CDR by hand: :func:`typestore` is rosbags' pure-Python store of
the ROS 2 Jazzy message definitions, whose ``serialize_cdr`` / ``deserialize_cdr``
do the encoding and whose ``hash_rihs01`` gives the type hash rmw_zenoh puts in its
keys. Joints are matched to the model's axes **by name** (:class:`JointMap`), in any
order on the wire.

A message that cannot be used raises :class:`Ros2MessageError` with one ``reason``
(the counter name) and a detail; the callers count the reason (the agent) or turn it
into a :class:`~pwmp.models.core.errors.RecordingError` naming the message (files).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache
from typing import Any, Sequence

import numpy as np

from pwmp.models.core.errors import PwmpError

JOINT_STATE = "sensor_msgs/msg/JointState"
DIAGNOSTIC_ARRAY = "diagnostic_msgs/msg/DiagnosticArray"
DIAGNOSTIC_STATUS = "diagnostic_msgs/msg/DiagnosticStatus"

#: ``diagnostic_msgs/msg/DiagnosticStatus`` levels
OK, WARN, ERROR, STALE = 0, 1, 2, 3

#: rejection reasons of this module (beside the wire's ``malformed``,
#: ``non_finite``, ``missing_field``, ``wrong_axis_count``)
REASONS = ("malformed", "wrong_type", "wrong_type_hash", "missing_field",
           "wrong_axis_count", "non_finite", "unknown_joint", "missing_joint",
           "duplicate_joint", "too_large")


class Ros2MessageError(PwmpError):
    """A ROS 2 message pwmp cannot use; ``reason`` is one of :data:`REASONS`."""

    def __init__(self, reason: str, detail: str):
        self.reason, self.detail = reason, detail
        super().__init__(f"rejected ROS 2 message ({reason}): {detail}")


@lru_cache(maxsize=1)
def typestore():
    """The rosbags typestore of ROS 2 Jazzy (JointState and DiagnosticArray are the
    same in every distribution since Foxy, and so is their RIHS01 hash)."""
    from rosbags.typesys import Stores, get_typestore

    return get_typestore(Stores.ROS2_JAZZY)


@lru_cache(maxsize=None)
def type_hash(typename: str = JOINT_STATE) -> str:
    """``RIHS01_<sha256>`` of ``typename`` (the last chunk of an rmw_zenoh key)."""
    return typestore().hash_rihs01(typename)


@lru_cache(maxsize=None)
def message_definition(typename: str) -> str:
    """The concatenated ``.msg`` text of ``typename`` and its dependencies, as rosbag2
    and MCAP ``ros2msg`` schemas store it (what Foxglove decodes with)."""
    return typestore().generate_msgdef(typename, ros_version=2)[0]


def dds_type_name(typename: str = JOINT_STATE) -> str:
    """``sensor_msgs/msg/JointState`` -> ``sensor_msgs::msg::dds_::JointState_``
    (the type chunk of an rmw_zenoh key)."""
    pkg, kind, name = typename.split("/")
    return f"{pkg}::{kind}::dds_::{name}_"


# --------------------------------------------------------------------------- JointState


@dataclass(frozen=True)
class JointStateMsg:
    """A decoded JointState: ``stamp_ns`` (header stamp, integer ns), joint
    ``names`` and the ``position``, ``velocity``, ``effort`` arrays (each empty or as
    long as ``names``, as the message allows)."""

    stamp_ns: int
    names: tuple[str, ...]
    position: np.ndarray
    velocity: np.ndarray
    effort: np.ndarray

    @property
    def t(self) -> float:
        return self.stamp_ns * 1e-9


def decode_joint_state(payload: bytes | memoryview) -> JointStateMsg:
    """CDR bytes -> :class:`JointStateMsg`; truncated or trailing bytes are
    ``malformed``."""
    from rosbags.serde import SerdeError

    try:
        msg = typestore().deserialize_cdr(payload, JOINT_STATE)
    except (SerdeError, ValueError, IndexError, UnicodeDecodeError) as exc:
        raise Ros2MessageError("malformed", f"cannot decode CDR {JOINT_STATE}: "
                               f"{exc}") from None
    stamp = msg.header.stamp
    return JointStateMsg(int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec),
                         tuple(msg.name), np.asarray(msg.position, np.float64),
                         np.asarray(msg.velocity, np.float64),
                         np.asarray(msg.effort, np.float64))


def encode_joint_state(stamp_ns: int, names: Sequence[str],
                       position: Sequence[float], velocity: Sequence[float] = (),
                       effort: Sequence[float] = (), frame_id: str = "") -> bytes:
    """One JointState as CDR (little endian), by rosbags' serializer."""
    store = typestore()
    types = store.types
    sec, nanosec = divmod(int(stamp_ns), 1_000_000_000)
    header = types["std_msgs/msg/Header"](
        stamp=types["builtin_interfaces/msg/Time"](sec=sec, nanosec=nanosec),
        frame_id=frame_id)
    # the serializer views the buffer: contiguous float64, whatever came in
    msg = types[JOINT_STATE](header=header, name=list(names),
                             position=np.ascontiguousarray(position, np.float64),
                             velocity=np.ascontiguousarray(velocity, np.float64),
                             effort=np.ascontiguousarray(effort, np.float64))
    return bytes(store.serialize_cdr(msg, JOINT_STATE))


class JointMap:
    """Joint names -> the model's axes (axis ``i + 1`` is ``names[i]``).

    :meth:`arrange` puts a message's columns in axis order, whatever their order on
    the wire; a joint the model does not have (``unknown_joint``), one it lacks
    (``missing_joint``) or a name given twice (``duplicate_joint``) refuses the
    message. The permutation of the last name order is cached (drivers repeat it).
    """

    def __init__(self, names: Sequence[str]):
        names = tuple(str(n) for n in names)
        if not names:
            raise PwmpError("a joint map needs at least one joint name")
        if len(set(names)) != len(names):
            dup = next(n for n in names if names.count(n) > 1)
            raise PwmpError(f"joint {dup!r} is named twice in the joint list")
        self.names = names
        self._index = {n: i for i, n in enumerate(names)}
        self._last: tuple[tuple[str, ...], np.ndarray] | None = None

    @property
    def n_axes(self) -> int:
        return len(self.names)

    def order(self, names: tuple[str, ...]) -> np.ndarray:
        """``perm`` with ``wire_values[perm]`` in axis order."""
        if self._last is not None and self._last[0] == names:
            return self._last[1]
        if len(set(names)) != len(names):
            dup = next(n for n in names if names.count(n) > 1)
            raise Ros2MessageError("duplicate_joint", f"joint {dup!r} appears twice")
        unknown = [n for n in names if n not in self._index]
        if unknown:
            raise Ros2MessageError("unknown_joint", f"joint(s) {unknown} are not among "
                                   f"the model's {list(self.names)}")
        missing = [n for n in self.names if n not in names]
        if missing:
            raise Ros2MessageError("missing_joint", f"joint(s) {missing} absent "
                                   f"(message names {list(names)})")
        where = {n: i for i, n in enumerate(names)}
        perm = np.array([where[n] for n in self.names], dtype=np.intp)
        self._last = (names, perm)
        return perm

    def arrange(self, msg: JointStateMsg, *, need_effort: bool = True
                ) -> tuple[np.ndarray, np.ndarray | None, np.ndarray | None]:
        """``(q, qd or None, tau or None)`` in axis order (each (N,)).

        ``position`` is required, ``effort`` too unless ``need_effort`` is False;
        ``velocity`` is used when present. Non-finite values are ``non_finite``."""
        n = len(msg.names)
        for field in ("position", "velocity", "effort"):
            size = getattr(msg, field).shape[0]
            if size not in (0, n):
                raise Ros2MessageError("wrong_axis_count", f"{size} {field} values "
                                       f"for {n} joint names")
        if msg.position.shape[0] == 0:
            raise Ros2MessageError("missing_field", "no position values")
        if need_effort and msg.effort.shape[0] == 0:
            raise Ros2MessageError("missing_field", "no effort values (torques)")
        perm = self.order(msg.names)
        q = msg.position[perm]
        qd = msg.velocity[perm] if msg.velocity.shape[0] else None
        tau = msg.effort[perm] if msg.effort.shape[0] else None
        if not np.isfinite(np.concatenate((msg.position, msg.velocity,
                                           msg.effort))).all():   # one pass; then who
            for name, a in (("position", q), ("velocity", qd), ("effort", tau)):
                if a is not None and not np.isfinite(a).all():
                    j = int(np.flatnonzero(~np.isfinite(a))[0])
                    raise Ros2MessageError("non_finite", f"{name} of joint "
                                           f"{self.names[j]!r} is {float(a[j])!r}")
        return q, qd, tau


# ------------------------------------------------------------------------ diagnostics

#: alarm condition (``pwmp.models.core.alarms.Condition`` value) -> status level
LEVELS = {"normal": OK, "pending": WARN, "active": ERROR, "clearing": ERROR,
          "unmonitored": STALE}


def _text(x: Any) -> str:
    if x is None:
        return ""
    if isinstance(x, float):
        return repr(x) if math.isfinite(x) else ""
    return str(x)


def diagnostic_array(stamp_ns: int, robot: str, axes: Sequence[dict],
                     localisation: dict | None = None,
                     names: Sequence[str] | None = None) -> bytes:
    """``diagnostic_msgs/msg/DiagnosticArray`` CDR: one status per axis.

    ``axes[i]`` is axis ``i + 1``'s current state as on its alarm key (``state``,
    ``M``, ``eta``, ``ratio``, …); its level is :data:`LEVELS` of ``state`` (OK,
    WARN while the on-delay runs, ERROR in alarm, STALE when unmonitored). Each status
    is named ``pwmp/<robot>/axis<S>`` (``hardware_id`` the robot), with message the
    state, and key-values ``state``, ``M``, ``eta``, ``ratio`` (M/η of eq. (1)),
    ``joint`` (when ``names``) and, from ``localisation``, ``faulty_axis`` and
    ``active`` (empty when none).
    """
    store = typestore()
    types = store.types
    KeyValue = types["diagnostic_msgs/msg/KeyValue"]
    Status = types[DIAGNOSTIC_STATUS]
    loc = localisation or {}
    faulty = _text(loc.get("faulty_axis"))
    active = ",".join(str(a) for a in loc.get("active") or ())
    statuses = []
    for i, body in enumerate(axes):
        state = str(body.get("state", "normal"))
        values = [("state", state), ("M", _text(body.get("M"))),
                  ("eta", _text(body.get("eta"))), ("ratio", _text(body.get("ratio"))),
                  ("faulty_axis", faulty), ("active", active)]
        if names is not None and i < len(names):
            values.insert(0, ("joint", str(names[i])))
        statuses.append(Status(
            level=LEVELS.get(state, ERROR), name=f"pwmp/{robot}/axis{i + 1}",
            message=state + (" (localised here)" if faulty == str(i + 1) else ""),
            hardware_id=robot,
            values=[KeyValue(key=k, value=v) for k, v in values]))
    sec, nanosec = divmod(int(stamp_ns), 1_000_000_000)
    header = types["std_msgs/msg/Header"](
        stamp=types["builtin_interfaces/msg/Time"](sec=sec, nanosec=nanosec),
        frame_id="")
    msg = types[DIAGNOSTIC_ARRAY](header=header, status=statuses)
    return bytes(store.serialize_cdr(msg, DIAGNOSTIC_ARRAY))


def decode_diagnostic_array(payload: bytes) -> list[dict]:
    """DiagnosticArray CDR -> ``[{"level", "name", "message", "hardware_id",
    "values": {key: value}}]`` (for clients and tests)."""
    msg = typestore().deserialize_cdr(payload, DIAGNOSTIC_ARRAY)
    return [{"level": int(s.level), "name": s.name, "message": s.message,
             "hardware_id": s.hardware_id,
             "values": {kv.key: kv.value for kv in s.values}} for s in msg.status]
