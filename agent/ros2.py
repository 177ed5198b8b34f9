"""ROS 2 input and output of the agent: ``sensor_msgs/msg/JointState`` in (CDR), alarms
and localisation out as ``diagnostic_msgs/msg/DiagnosticArray`` (CDR).

Pure logic like :mod:`pwmp.agent.ingest`: no zenoh, no clock. :class:`Ros2Input` has
:class:`~pwmp.agent.ingest.RobotInput`'s interface (``take(messages) -> segments``,
``joiner``, ``rejected``); where the runtime chooses the input format it builds one or
the other (:func:`make_input`). A JointState carries positions *and* efforts, so each
message is one ``joint_samples`` row for the join: the same accounting, join and epoch
rules as the native schema (``docs/wire.md``).

Two key layouts (:class:`Ros2Settings`), per robot:

- ``bridge`` (zenoh-bridge-ros2dds): ``<namespace>/<topic>``, the ROS topic without
  its leading ``/`` under the bridge's ``namespace`` (``r1/joint_states``);
- ``rmw_zenoh``: ``<domain>/<namespace>/<topic>/<type>/<hash>``, e.g.
  ``0/r1/joint_states/sensor_msgs::msg::dds_::JointState_/RIHS01_a13e…``. The agent
  subscribes with the type and hash chunks as wildcards, so that a publisher of
  another type or hash is *seen* and counted (``wrong_type``, ``wrong_type_hash``),
  never silently missed.

Refused messages are counted in ``rejected`` under the reasons of
:data:`pwmp.models.io.ros2msg.REASONS` (``malformed`` CDR, ``missing_field`` effort,
``unknown_joint``, ``missing_joint``, ``non_finite``, …), each logged with its detail.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from typing import Any, Sequence

import numpy as np

from pwmp.agent import wire
from pwmp.agent.ingest import log_epoch
from pwmp.agent.join import Joiner, JoinParams, Segment
from pwmp.agent.wire import Limits, SampleBatch
from pwmp.models.core.errors import PwmpError
from pwmp.models.io import ros2msg
from pwmp.models.io.ros2msg import JointMap, Ros2MessageError

log = logging.getLogger("pwmp.agent")

NATIVE, ROS2 = "native", "ros2-jointstate"
FORMATS = (NATIVE, ROS2)
LAYOUTS = ("bridge", "rmw_zenoh")
CDR = "application/cdr"
"""Zenoh encoding the agent gives the CDR payloads it publishes."""


class Ros2ConfigError(PwmpError):
    """A ``[robots.input]`` table (or CLI flags) that cannot be used."""

    def __init__(self, where: str, reason: str):
        super().__init__(f"{where}: {reason}")


@dataclass(frozen=True)
class Ros2Settings:
    """Where one robot's JointState arrive and its DiagnosticArray go.

    Parameters
    ----------
    joints : joint names in axis order (axis ``i + 1`` is ``joints[i]``).
    layout : ``"bridge"`` or ``"rmw_zenoh"``.
    namespace : the bridge's namespace (``bridge``) or the ROS namespace
        (``rmw_zenoh``) without slashes at the ends; ``""`` for none.
    topic : ROS topic of the joint states, relative to ``namespace``.
    domain : ROS domain id (the first key chunk of ``rmw_zenoh``).
    type_hash : ``rmw_zenoh`` only: ``"auto"`` (JointState's RIHS01, from rosbags),
        ``"any"`` (no check, e.g. Humble's ``TypeHashNotSupported``) or the literal.
    diagnostics : ROS topic of the DiagnosticArray output (``""``: none).
    """

    joints: tuple[str, ...]
    layout: str = "bridge"
    namespace: str = ""
    topic: str = "joint_states"
    domain: int = 0
    type_hash: str = "auto"
    diagnostics: str = "diagnostics"

    def _topic_key(self, topic: str) -> str:
        return "/".join(p for p in (self.namespace.strip("/"), topic.strip("/")) if p)

    def _rmw_key(self, topic: str, typename: str, hash_: str) -> str:
        return (f"{self.domain}/{self._topic_key(topic)}/"
                f"{ros2msg.dds_type_name(typename)}/{hash_}")

    @property
    def expected_hash(self) -> str | None:
        if self.type_hash == "any":
            return None
        return ros2msg.type_hash() if self.type_hash == "auto" else self.type_hash

    @property
    def input_key(self) -> str:
        """The key expression to subscribe to."""
        if self.layout == "bridge":
            return self._topic_key(self.topic)
        return f"{self.domain}/{self._topic_key(self.topic)}/*/*"

    @property
    def diagnostics_key(self) -> str | None:
        """The key to publish the DiagnosticArray on (None: disabled)."""
        if not self.diagnostics:
            return None
        if self.layout == "bridge":
            return self._topic_key(self.diagnostics)
        return self._rmw_key(self.diagnostics, ros2msg.DIAGNOSTIC_ARRAY,
                             ros2msg.type_hash(ros2msg.DIAGNOSTIC_ARRAY))

    def joint_state_key(self) -> str:
        """The key a JointState publisher of this layout uses (tests, replays)."""
        if self.layout == "bridge":
            return self.input_key
        return self._rmw_key(self.topic, ros2msg.JOINT_STATE,
                             self.expected_hash or ros2msg.type_hash())

    def check_key(self, key: str) -> None:
        """Refuse a key of another type (``wrong_type``) or hash
        (``wrong_type_hash``); the bridge layout carries neither."""
        if self.layout == "bridge":
            return
        parts = key.rsplit("/", 2)
        type_chunk, hash_chunk = (parts[1], parts[2]) if len(parts) == 3 else ("", "")
        if type_chunk != ros2msg.dds_type_name(ros2msg.JOINT_STATE):
            raise Ros2MessageError("wrong_type", f"key {key!r} carries {type_chunk!r}, "
                                   f"not {ros2msg.dds_type_name()}")
        expected = self.expected_hash
        if expected is not None and hash_chunk != expected:
            raise Ros2MessageError("wrong_type_hash", f"key {key!r}: type hash "
                                   f"{hash_chunk!r}, expected {expected!r}")


_INPUT_KEYS = {"format", "layout", "namespace", "topic", "domain", "type_hash",
               "diagnostics"}


def parse_input(table: dict | None, joints: Sequence[str] | None, robot: str,
                prefix: str = "robots", where: str = "robots.input"
                ) -> Ros2Settings | None:
    """A robot's ``[robots.input]`` table (and its ``joints`` list) -> settings.

    ``None`` (or ``format = "native"``) is the native schema: returns None. With
    ``format = "ros2-jointstate"``: ``joints`` is required; ``layout`` defaults to
    ``"bridge"``; ``namespace`` to ``<prefix>/<robot>`` for the bridge (the keys of
    ``deploy/zenoh-bridge-ros2dds.json5``, which the router's ACL already admits) and
    to ``<robot>`` for rmw_zenoh (the robot's ROS namespace); the rest to
    :class:`Ros2Settings`' defaults.

    Raises
    ------
    Ros2ConfigError
        Naming ``where`` and the key: unknown key, wrong type, unknown format or
        layout, no or repeated joint names.
    """
    table = dict(table or {})
    fmt = table.get("format", NATIVE)
    if fmt not in FORMATS:
        raise Ros2ConfigError(f"{where}.format", f"{fmt!r} is not one of "
                              f"{', '.join(FORMATS)}")
    unknown = sorted(set(table) - _INPUT_KEYS)
    if unknown:
        raise Ros2ConfigError(f"{where}.{unknown[0]}", "unknown key; keys are "
                              f"{', '.join(sorted(_INPUT_KEYS))}")
    if fmt == NATIVE:
        if set(table) - {"format"}:
            raise Ros2ConfigError(where, f"{sorted(set(table) - {'format'})} apply to "
                                  f"format = {ROS2!r} only")
        return None
    kwargs: dict[str, Any] = {}
    for key, types in (("layout", str), ("namespace", str), ("topic", str),
                       ("domain", int), ("type_hash", str), ("diagnostics", str)):
        if key in table:
            value = table[key]
            if not isinstance(value, types) or isinstance(value, bool):
                raise Ros2ConfigError(f"{where}.{key}", f"expected {types.__name__}, "
                                      f"got {type(value).__name__}")
            kwargs[key] = value
    if kwargs.get("layout", "bridge") not in LAYOUTS:
        raise Ros2ConfigError(f"{where}.layout", f"{kwargs['layout']!r} is not one "
                              f"of {', '.join(LAYOUTS)}")
    kwargs.setdefault("namespace", f"{prefix}/{robot}"
                      if kwargs.get("layout", "bridge") == "bridge" else robot)
    if not 0 <= kwargs.get("domain", 0) <= 232:
        raise Ros2ConfigError(f"{where}.domain", "a ROS domain id is 0..232")
    for key in ("namespace", "topic", "diagnostics"):
        if any(c in kwargs.get(key, "") for c in "*$?# "):
            raise Ros2ConfigError(f"{where}.{key}", "no key wildcards or spaces")
    if not joints or not all(isinstance(j, str) and j for j in joints):
        raise Ros2ConfigError(where, f"format = {ROS2!r} needs the robot's joint "
                              "names in axis order: joints = [\"…\", …]")
    try:
        JointMap(joints)
    except PwmpError as exc:
        raise Ros2ConfigError(where, str(exc)) from None
    return Ros2Settings(joints=tuple(joints), **kwargs)


# --------------------------------------------------------------------------- input


@dataclass
class _Rows:
    """Accepted rows not yet handed to the join (one run: same ``qd`` presence)."""

    t: list = field(default_factory=list)
    q: list = field(default_factory=list)
    tau: list = field(default_factory=list)
    qd: list | None = None


class Ros2Input:
    """Decode and join one robot's CDR JointState messages.

    Parameters
    ----------
    name : the robot (for log lines).
    n_axes : the model's axis count; must equal ``len(settings.joints)``.
    settings : :class:`Ros2Settings`.
    join : JoinParams
    limits : Limits (``max_payload_bytes`` is checked before decoding).

    Attributes
    ----------
    joiner : Joiner
    rejected : dict
        Messages refused, by reason.
    """

    def __init__(self, name: str, n_axes: int, settings: Ros2Settings,
                 join: JoinParams = JoinParams(), limits: Limits = wire.DEFAULT_LIMITS):
        if len(settings.joints) != int(n_axes):
            raise Ros2ConfigError(name, f"{len(settings.joints)} joint names for a "
                                  f"model of {n_axes} axes")
        self.name, self.n_axes, self.settings, self.limits = name, int(n_axes), \
            settings, limits
        self.joints = JointMap(settings.joints)
        self.joiner = Joiner(join)
        self.rejected: dict[str, int] = {}

    def _refuse(self, reason: str, detail: str) -> None:
        self.rejected[reason] = self.rejected.get(reason, 0) + 1
        log.debug("%s/ros2: %s: %s", self.name, reason, detail)

    def decode(self, key: str, payload: bytes) -> tuple[float, np.ndarray, np.ndarray,
                                                         np.ndarray | None]:
        """One message -> ``(t, q, tau, qd or None)`` in axis order; raises
        :class:`~pwmp.models.io.ros2msg.Ros2MessageError`."""
        self.settings.check_key(key)
        if len(payload) > self.limits.max_payload_bytes:
            raise Ros2MessageError("too_large", f"{len(payload)} bytes > "
                                   f"{self.limits.max_payload_bytes}")
        msg = ros2msg.decode_joint_state(payload)
        q, qd, tau = self.joints.arrange(msg)
        return msg.t, q, tau, qd

    def take(self, messages: list[tuple[str, bytes, str]]) -> list[Segment]:
        """``(key, payload, encoding)`` in arrival order -> completed segments.

        Consecutive accepted messages go to the join as one run
        (:meth:`Joiner.add_sample_run`), or one by one when it cannot vouch for the
        run: the same segments and counters either way."""
        out: list[Segment] = []
        epochs = self.joiner.epochs
        rows = _Rows()
        for key, payload, _encoding in messages:
            try:
                t, q, tau, qd = self.decode(key, payload)
            except Ros2MessageError as err:
                self._refuse(err.reason, err.detail)
                continue
            except Exception:            # a decoder bug: this message, not the step
                self._refuse("decoder_error", "see the log")
                log.exception("%s/ros2: decoder error", self.name)
                continue
            if rows.t and (qd is None) != (rows.qd is None):
                out.extend(self._flush(rows))
                rows = _Rows()
            if not rows.t and qd is not None:
                rows.qd = []
            rows.t.append(t)
            rows.q.append(q)
            rows.tau.append(tau)
            if qd is not None:
                rows.qd.append(qd)
        out.extend(self._flush(rows))
        if self.joiner.epochs != epochs:      # a restarted publisher (docs/wire.md)
            log_epoch(self.name, self.joiner, self.joiner.epochs - epochs)
        return out

    def _flush(self, rows: _Rows) -> list[Segment]:
        if not rows.t:
            return []
        batch = SampleBatch(t=np.asarray(rows.t, np.float64), q=np.vstack(rows.q),
                            tau=np.vstack(rows.tau),
                            qd=None if rows.qd is None else np.vstack(rows.qd))
        if batch.t.shape[0] > 1:
            segments = self.joiner.add_sample_run(batch)
            if segments is not None:
                return segments
        out: list[Segment] = []
        for i in range(batch.t.shape[0]):
            out.extend(self.joiner.add_samples(SampleBatch(
                t=batch.t[i:i + 1], q=batch.q[i:i + 1], tau=batch.tau[i:i + 1],
                qd=None if batch.qd is None else batch.qd[i:i + 1])))
        return out


def make_input(name: str, n_axes: int, settings: Ros2Settings | None,
               join: JoinParams = JoinParams(), limits: Limits = wire.DEFAULT_LIMITS):
    """The robot's input decoder: :class:`~pwmp.agent.ingest.RobotInput` for the
    native schema (``settings`` None), :class:`Ros2Input` otherwise."""
    if settings is None:
        from pwmp.agent.ingest import RobotInput

        return RobotInput(name, n_axes, join, limits)
    return Ros2Input(name, n_axes, settings, join, limits)


# --------------------------------------------------------------------------- output


class Diagnostics:
    """The latest state of every axis and the localisation of one robot, as the
    DiagnosticArray :func:`pwmp.models.io.ros2msg.diagnostic_array` builds.

    Feed it what goes out on the alarm and localisation keys
    (:meth:`alarm`, :meth:`localisation`); :meth:`encode` gives the CDR to publish
    on :attr:`Ros2Settings.diagnostics_key` after each change.
    """

    def __init__(self, robot: str, n_axes: int, names: Sequence[str] | None = None):
        self.robot, self.names = robot, None if names is None else tuple(names)
        self.axes: list[dict] = [{"state": "normal"} for _ in range(int(n_axes))]
        self.located: dict = {}
        self.t = 0.0

    def alarm(self, body: dict) -> None:
        """An alarm event or state message (``axis`` 1-based, ``state``, ``M``…)."""
        axis = int(body["axis"])
        if 1 <= axis <= len(self.axes):
            self.axes[axis - 1] = dict(body)
        self._time(body)

    def localisation(self, body: dict) -> None:
        self.located = dict(body)
        self._time(body)

    def _time(self, body: dict) -> None:
        t = body.get("t")
        if isinstance(t, (int, float)) and np.isfinite(t):
            self.t = max(self.t, float(t))

    def encode(self) -> bytes:
        """The DiagnosticArray (header stamp: the latest sample time seen)."""
        return ros2msg.diagnostic_array(int(round(self.t * 1e9)), self.robot,
                                        self.axes, self.located, self.names)
