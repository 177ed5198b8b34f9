"""The alarm state machine of one axis, in the manner of ISA-18.2 / OPC UA Alarms &
Conditions: on-delay, deadband, off-delay, severity, acknowledgement, optional latching.

Pure functions of (state, ρ, t): :func:`next_state` for the process side, and
:func:`ack_state` / :func:`reset_state` for the operator's; :class:`AlarmEvent` is what a
transition publishes. :class:`pwmp.models.core.detector.Detector` drives one state per axis with
ρ = M/η of eq. (1). See ``docs/detection.md`` for the transition table.

Only the standard library (and ``pwmp.models.core.errors``) is imported.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from dataclasses import replace as _dc_replace
from enum import Enum, IntEnum
from typing import Any

from pwmp.models.core.errors import PwmpError, finite_float

__all__ = [
    "AlarmEvent",
    "AlarmParams",
    "AxisAlarmState",
    "BUSY",
    "Condition",
    "DetectorError",
    "Severity",
    "TIME_TOLERANCE",
    "UNMONITORED_STATE",
    "ack_state",
    "finite_number",
    "next_state",
    "plain_float",
    "reset_state",
    "severity_of",
    "transition_kinds",
]
INTERNAL = ("BUSY", "finite_number", "plain_float")
"""Helpers the detector shares but does not re-export."""


class DetectorError(PwmpError, ValueError):
    """Bad parameters or input for the detector."""


class Condition(Enum):
    """Condition state of one axis' alarm (the process side, with its timers)."""

    NORMAL = "normal"      #: ρ below 1, or returned to normal
    PENDING = "pending"    #: ρ ≥ 1, on-delay running
    ACTIVE = "active"      #: in alarm
    CLEARING = "clearing"  #: in alarm, ρ < clear_ratio, off-delay running
    UNMONITORED = "unmonitored"  #: no polynomial, no η: never alarms (fixed)


class Severity(IntEnum):
    """Severity from bands of ρ = M/η (the highest band reached during the episode)."""

    NONE = 0
    LOW = 1
    MEDIUM = 2
    HIGH = 3


_IN_ALARM = (Condition.ACTIVE, Condition.CLEARING)
BUSY = (Condition.PENDING, Condition.ACTIVE, Condition.CLEARING)  # what ρ can change

#: delays are compared with a 1 ns tolerance: times are float seconds converted from
#: integer nanoseconds, and 0.60 − 0.50 < 0.10 in binary floating point.
TIME_TOLERANCE = 1e-9


def finite_number(name: str, value: Any) -> float:
    """``float(value)``, refused (DetectorError naming ``name``) unless finite."""
    return finite_float(name, value, DetectorError)


@dataclass(frozen=True)
class AlarmParams:
    """Alarm parameters shared by the axes of a robot.

    Parameters
    ----------
    on_delay : float
        Seconds ρ must stay ≥ 1 (on every in-domain sample) before the alarm goes active;
        0 activates on the first such sample.
    off_delay : float
        Seconds ρ must stay < ``clear_ratio`` before an active alarm clears.
    clear_ratio : float
        Deadband: an active alarm clears only below ``clear_ratio·η`` (0 < · ≤ 1).
    severity_bands : (float, float)
        ρ from which severity is MEDIUM and HIGH; LOW from ρ = 1.
    latching : bool
        A latched alarm stays annunciated after return to normal until acknowledged and
        reset.
    domain_delay : float
        Seconds an axis' samples must stay out of (back in) its training domain before
        it is published not monitored (monitored again): :mod:`pwmp.models.core.domain`.
    """

    #: on 0 s, off 3 s, clear 0.95: one alarm interval per fault episode, chosen by
    #: measurement on the built-in SCARA and the zoo's development robots
    #: (docs/alarm_timing.md)
    on_delay: float = 0.0
    off_delay: float = 3.0
    clear_ratio: float = 0.95
    severity_bands: tuple[float, float] = (1.5, 3.0)
    latching: bool = False
    domain_delay: float = 0.5   # not measured: bounds the events of a grazing motion

    def __post_init__(self) -> None:
        on, off = finite_number("on_delay", self.on_delay), finite_number("off_delay", self.off_delay)
        cr = finite_number("clear_ratio", self.clear_ratio)
        dd = finite_number("domain_delay", self.domain_delay)
        if on < 0 or off < 0 or dd < 0:
            raise DetectorError(f"delays must be >= 0 s, got on={on}, off={off}, "
                                f"domain={dd}")
        if not 0.0 < cr <= 1.0:
            raise DetectorError(f"clear_ratio must be in (0, 1], got {cr}")
        try:
            b = tuple(finite_number("severity_bands", x) for x in self.severity_bands)
        except TypeError:
            raise DetectorError("severity_bands must be two numbers") from None
        if len(b) != 2 or not 1.0 <= b[0] <= b[1]:
            raise DetectorError(
                f"severity_bands must be (medium, high) with 1 <= medium <= high, got {b}"
            )
        object.__setattr__(self, "on_delay", on)
        object.__setattr__(self, "off_delay", off)
        object.__setattr__(self, "clear_ratio", cr)
        object.__setattr__(self, "severity_bands", b)
        object.__setattr__(self, "latching", bool(self.latching))
        object.__setattr__(self, "domain_delay", dd)

    def to_dict(self) -> dict[str, Any]:
        return {"on_delay": self.on_delay, "off_delay": self.off_delay,
                "clear_ratio": self.clear_ratio,
                "severity_bands": list(self.severity_bands), "latching": self.latching,
                "domain_delay": self.domain_delay}

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> AlarmParams:
        unknown = set(d) - {"on_delay", "off_delay", "clear_ratio", "severity_bands",
                            "latching", "domain_delay"}
        if unknown:
            raise DetectorError(f"unknown alarm parameters {sorted(unknown)}")
        d = dict(d)
        if "severity_bands" in d:
            d["severity_bands"] = tuple(d["severity_bands"])
        return cls(**d)


@dataclass(frozen=True)
class AxisAlarmState:
    """Alarm state of one axis (immutable; :func:`next_state` returns a new one).

    Attributes
    ----------
    condition : Condition
        UNMONITORED for an axis the detector does not watch (no polynomial); such a
        state never changes.
    acked : bool
        ``False`` from activation until :func:`ack_state` (survives return to normal:
        "RTN unacknowledged").
    latched : bool
        Set on return to normal when ``params.latching``; cleared by :func:`reset_state`.
    severity : Severity
        Highest band of ρ reached in the current episode (kept while latched).
    since : float or None
        Start time of the running on-delay (PENDING) or off-delay (CLEARING).
    active_since : float or None
        Time of the last activation.
    peak_ratio : float or None
        Highest ρ of the last episode.
    """

    condition: Condition = Condition.NORMAL
    acked: bool = True
    latched: bool = False
    severity: Severity = Severity.NONE
    since: float | None = None
    active_since: float | None = None
    peak_ratio: float | None = None

    @property
    def in_alarm(self) -> bool:
        """Condition active (ACTIVE or CLEARING)."""
        return self.condition in _IN_ALARM

    @property
    def annunciated(self) -> bool:
        """Shown to the operator: in alarm, latched, or returned but unacknowledged."""
        return self.in_alarm or self.latched or not self.acked


#: the state of every axis without polynomial
UNMONITORED_STATE = AxisAlarmState(condition=Condition.UNMONITORED)


def _replace(state: Any, **changes: Any) -> Any:
    """``dataclasses.replace`` for :class:`AxisAlarmState` without its per-call field
    introspection (the state machine makes one per sample while an alarm's peak rises)."""
    if type(state) is not AxisAlarmState:
        return _dc_replace(state, **changes)
    new = object.__new__(AxisAlarmState)
    d = new.__dict__
    d.update(state.__dict__)
    d.update(changes)
    return new


def severity_of(ratio: float, params: AlarmParams) -> Severity:
    """Severity band of ρ = M/η: LOW from 1, MEDIUM and HIGH from ``params.severity_bands``."""
    med, high = params.severity_bands
    if ratio >= high:
        return Severity.HIGH
    if ratio >= med:
        return Severity.MEDIUM
    if ratio >= 1.0:
        return Severity.LOW
    return Severity.NONE


def _activate(state: AxisAlarmState, ratio: float, t: float,
              params: AlarmParams) -> AxisAlarmState:
    return _replace(state, condition=Condition.ACTIVE, acked=False, since=None,
                   active_since=t, severity=severity_of(ratio, params),
                   peak_ratio=ratio)


def _track(state: AxisAlarmState, ratio: float, params: AlarmParams) -> AxisAlarmState:
    sev = max(state.severity, severity_of(ratio, params))
    peak = ratio if state.peak_ratio is None else max(state.peak_ratio, ratio)
    if sev == state.severity and peak == state.peak_ratio:
        return state
    return _replace(state, severity=Severity(sev), peak_ratio=peak)


def _clear(state: AxisAlarmState, params: AlarmParams) -> AxisAlarmState:
    if params.latching:
        return _replace(state, condition=Condition.NORMAL, since=None, latched=True)
    return _replace(state, condition=Condition.NORMAL, since=None,
                   severity=Severity.NONE)


def next_state(state: AxisAlarmState, ratio: float, t: float,
               params: AlarmParams) -> AxisAlarmState:
    """Alarm transition table of one axis for one sample (pure).

    Input classes of ρ = M/η: NaN (no information: warm-up or out of domain), high
    (ρ ≥ 1, eq. 1 fires), deadband (``clear_ratio ≤ ρ < 1``), low (ρ < clear_ratio).

    =========  ==========================  ============================  ====================
    state      high                        deadband                      low
    =========  ==========================  ============================  ====================
    NORMAL     ACTIVE if on_delay = 0,     NORMAL                        NORMAL
               else PENDING(since=t)
    PENDING    ACTIVE if t−since ≥ on_d.   NORMAL                        NORMAL
    ACTIVE     ACTIVE (severity ↑)         ACTIVE                        cleared if off_d. = 0
                                                                         else CLEARING(t)
    CLEARING   ACTIVE                      ACTIVE                        cleared if t−since ≥
                                                                         off_delay
    =========  ==========================  ============================  ====================

    Delays are compared as ``t − since ≥ delay − TIME_TOLERANCE`` (1 ns).
    NaN leaves the state unchanged, and so does any ρ in UNMONITORED. "ACTIVE" on entry
    sets ``acked=False``, ``active_since=t`` and the severity of ρ; while in alarm
    severity and peak only rise.
    "cleared" is NORMAL with ``latched=params.latching`` (severity kept when latched,
    NONE otherwise); ``acked`` is untouched. ``latched`` does not block re-activation.
    Returns ``state`` itself when nothing changes.
    """
    c = state.condition
    if math.isnan(ratio) or c is Condition.UNMONITORED:
        return state
    high = ratio >= 1.0
    if c is Condition.NORMAL:
        if not high:
            return state
        if params.on_delay <= 0.0:
            return _activate(state, ratio, t, params)
        return _replace(state, condition=Condition.PENDING, since=t)
    if c is Condition.PENDING:
        if not high:
            return _replace(state, condition=Condition.NORMAL, since=None)
        if t - state.since >= params.on_delay - TIME_TOLERANCE:
            return _activate(state, ratio, t, params)
        return state
    low = ratio < params.clear_ratio
    tracked = _track(state, ratio, params)
    if c is Condition.ACTIVE:
        if not low:
            return tracked
        if params.off_delay <= 0.0:
            return _clear(tracked, params)
        return _replace(tracked, condition=Condition.CLEARING, since=t)
    # CLEARING
    if not low:
        return _replace(tracked, condition=Condition.ACTIVE, since=None)
    if t - state.since >= params.off_delay - TIME_TOLERANCE:
        return _clear(tracked, params)
    return tracked


def ack_state(state: AxisAlarmState) -> AxisAlarmState:
    """Operator acknowledgement: ``acked=True`` (no-op when already acknowledged)."""
    return state if state.acked else _replace(state, acked=True)


def reset_state(state: AxisAlarmState) -> AxisAlarmState:
    """Operator reset of a latched alarm.

    Only a latched, acknowledged alarm whose condition has returned (NORMAL or PENDING)
    is reset (``latched=False``, severity NONE); otherwise the state is returned unchanged
    — acknowledge first, and an alarm in alarm cannot be reset.
    """
    if state.latched and state.acked and not state.in_alarm:
        return _replace(state, latched=False, severity=Severity.NONE)
    return state


def transition_kinds(old: AxisAlarmState, new: AxisAlarmState) -> list[str]:
    """Event kinds a :func:`next_state` transition produces: "active", "cleared", "severity"."""
    if not old.in_alarm and new.condition is Condition.ACTIVE:
        return ["active"]
    if old.in_alarm and not new.in_alarm:
        return ["cleared"]
    if old.in_alarm and new.in_alarm and new.severity > old.severity:
        return ["severity"]
    return []


def plain_float(x: float | None) -> float | None:
    """``float(x)``, or None for None/NaN (JSON-safe)."""
    return None if x is None or math.isnan(x) else float(x)


@dataclass(frozen=True)
class AlarmEvent:
    """One alarm event of one axis.

    ``kind`` is "active", "cleared", "acked", "reset" or "severity"; ``state`` the
    condition after the event; ``sample`` the 0-based index of the sample in the
    detector's stream (the last sample seen, for "acked"/"reset").
    """

    axis: int
    t: float
    kind: str
    state: str
    M: float
    eta: float
    ratio: float
    severity: int
    model_id: str
    acked: bool = False
    latched: bool = False
    peak_ratio: float | None = None
    sample: int = -1

    def to_dict(self) -> dict[str, Any]:
        """Plain types; NaN becomes ``None`` (JSON-safe)."""
        return {"type": "alarm", "axis": self.axis, "t": float(self.t),
                "kind": self.kind, "state": self.state, "M": plain_float(self.M),
                "eta": float(self.eta), "ratio": plain_float(self.ratio),
                "severity": int(self.severity),
                "severity_name": Severity(self.severity).name.lower(),
                "model_id": self.model_id, "acked": self.acked,
                "latched": self.latched, "peak_ratio": plain_float(self.peak_ratio),
                "sample": self.sample}
