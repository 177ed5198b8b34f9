"""OPC UA Part 9 (Alarms & Conditions) states of the agent's alarms, and shelving.

Pure: times are passed in. :func:`part9_state` maps one axis of the agent
(``pwmp.models.core.alarms``, ISA-18.2 style) to the Part 9 fields of an
AlarmConditionType instance; :class:`Shelving` is Part 9's ShelvedStateMachineType
(§5.8.17: Unshelved, TimedShelved, OneShotShelved; TimedShelve, OneShotShelve,
Unshelve), which is the bridge's own: the agent has no shelving, and shelving only
changes what the operator is shown, never the alarm. :class:`EventIds` issues the
unique EventIds and tells which ones an Acknowledge may name.

Status codes are named as in Part 4/Part 9 (``ua.StatusCodes`` attribute names) so
this module needs no asyncua.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass

from pwmp.agent.bridges.view import AxisView, RobotView
from pwmp.models.core.errors import PwmpError

#: the agent's severity (pwmp.models.core.alarms.Severity 0..3) -> Part 9 Severity (1..1000)
SEVERITY = {0: 100, 1: 300, 2: 600, 3: 900}
UNSHELVED, TIMED, ONE_SHOT = "Unshelved", "TimedShelved", "OneShotShelved"


class ConditionError(PwmpError):
    """A condition method refused; ``code`` is the Part 9 status code's name."""

    def __init__(self, code: str, reason: str):
        super().__init__(f"{code}: {reason}")
        self.code, self.reason = code, reason


@dataclass(frozen=True)
class Shelving:
    """Part 9 shelved state of one condition (immutable).

    ``until`` is the time (seconds, the caller's monotonic clock) at which a timed
    or one-shot shelving ends; ``max_time`` is MaxTimeShelved in seconds (a one-shot
    shelving ends after it too, Part 9 §5.8.17).
    """

    state: str = UNSHELVED
    until: float | None = None
    max_time: float = 3600.0

    @property
    def shelved(self) -> bool:
        return self.state != UNSHELVED

    def unshelve_time_ms(self, now: float) -> float:
        """UnshelveTime (Duration, ms): time left, 0 when unshelved."""
        return 0.0 if self.until is None else max(self.until - now, 0.0) * 1000.0

    def timed_shelve(self, duration_ms: float, now: float) -> Shelving:
        if self.state == TIMED:
            raise ConditionError("BadConditionAlreadyShelved", "already timed-shelved")
        seconds = float(duration_ms) / 1000.0
        if not 0.0 < seconds <= self.max_time:
            raise ConditionError("BadShelvingTimeOutOfRange",
                                 f"ShelvingTime {duration_ms:g} ms outside "
                                 f"(0, {self.max_time * 1000:g}] ms (MaxTimeShelved)")
        return Shelving(TIMED, now + seconds, self.max_time)

    def one_shot_shelve(self, now: float) -> Shelving:
        if self.state == ONE_SHOT:
            raise ConditionError("BadConditionAlreadyShelved", "already one-shot shelved")
        return Shelving(ONE_SHOT, now + self.max_time, self.max_time)

    def unshelve(self) -> Shelving:
        if self.state == UNSHELVED:
            raise ConditionError("BadConditionNotShelved", "not shelved")
        return Shelving(UNSHELVED, None, self.max_time)

    def expire(self, now: float) -> Shelving:
        """Unshelved once ``until`` has passed (the timed-shelve timer)."""
        if self.until is not None and now >= self.until:
            return Shelving(UNSHELVED, None, self.max_time)
        return self

    def on_inactive(self) -> Shelving:
        """A one-shot shelving ends when the alarm returns to inactive."""
        return Shelving(UNSHELVED, None, self.max_time) if self.state == ONE_SHOT else self


class EventIds:
    """Unique EventIds ``b"<nonce>:<robot>:<axis>:<n>"`` and the acknowledgeable ones.

    ``nonce`` tells bridge runs apart (the caller passes e.g. its start time in ns;
    nothing random). An Acknowledge may name any event of the condition issued since
    it last became active (at most ``keep``); anything else is BadEventIdUnknown.
    """

    def __init__(self, nonce: int, keep: int = 64):
        self.nonce, self._n = int(nonce), 0
        self._since_active: dict[tuple[str, int], deque] = {}
        self.keep = keep

    def issue(self, robot: str, axis: int, activated: bool) -> bytes:
        self._n += 1
        eid = f"{self.nonce}:{robot}:{axis}:{self._n}".encode()
        ids = self._since_active.setdefault((robot, axis), deque(maxlen=self.keep))
        if activated:
            ids.clear()
        ids.append(eid)
        return eid

    def check(self, robot: str, axis: int, event_id: bytes) -> None:
        if bytes(event_id) not in self._since_active.get((robot, axis), ()):
            raise ConditionError("BadEventIdUnknown",
                                 f"EventId {bytes(event_id)!r} is not an event of "
                                 f"{robot} axis {axis} since it became active")


@dataclass(frozen=True)
class Part9State:
    """The Part 9 fields of one condition; ``quality`` a status code name."""

    active: bool
    acked: bool
    latched: bool
    retain: bool
    severity: int
    message: str
    quality: str
    shelved_state: str
    enabled: bool


def message(robot: str, view: AxisView, faulty_axis: int | None) -> str:
    """The condition's Message: state, ratio M/η (peak), M, η and the localised axis."""
    if not view.monitored:
        return (f"{robot} axis {view.axis}: not monitored (no polynomial, or not in the "
                "model)")
    state = "in alarm" if view.active else ("returned to normal, latched" if view.latched
                                            else "normal")

    def num(x):
        return "n/a" if x is None else f"{x:.4g}"
    where = f"localised axis {faulty_axis}" if faulty_axis is not None else "no axis localised"
    return (f"{robot} axis {view.axis} {state}: M/eta {num(view.ratio)} "
            f"(peak {num(view.peak_ratio)}), M {num(view.M)}, eta {num(view.eta)}; {where}")


def part9_state(robot: RobotView, axis: int, shelving: Shelving,
                enabled: bool = True) -> Part9State:
    """Part 9 state of ``axis`` of ``robot`` (docs/scada.md has the mapping table).

    ActiveState = the agent's condition active or clearing; AckedState = acked;
    LatchedState = latched (AlarmConditionType, Part 9 1.05 §5.8.2); Retain while any of
    the three asks for the operator; Quality BadNoCommunication while the agent's
    liveliness token is gone (BadWaitingForInitialData before it was seen), so a
    vanished agent never looks like a healthy "normal". EnabledState = ``enabled`` (not
    Disable()d by an operator) and the axis monitored; a disabled condition is not
    retained (Part 9 §5.5.4: a refresh leaves it out).
    """
    view = robot.axis(axis)
    quality = {True: "Good", False: "BadNoCommunication",
               None: "BadWaitingForInitialData"}[robot.alive]
    return Part9State(
        active=view.active, acked=view.acked, latched=view.latched,
        retain=enabled and bool(view.active or not view.acked or view.latched),
        severity=SEVERITY.get(view.severity, SEVERITY[3]),
        message=message(robot.name, view, robot.faulty_axis), quality=quality,
        shelved_state=shelving.state, enabled=enabled and view.monitored)
