"""What a bridge knows of each robot: the agent's messages folded into plain state.

Pure: no zenoh, no clock. :class:`RobotView` takes the decoded payloads of
``docs/wire.md`` (alarm events and ``"type": "state"`` replies on
``<prefix>/<robot>/alarms/axisS``, ``localisation``, ``residuals``, ``agent/status``
and the liveliness of ``agent/alive``) and says what changed, so that the OPC UA and the
MQTT bridges present one and the same state. A payload that does not fit raises
:class:`ViewError` with a reason the caller counts.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from typing import Any

from pwmp.models.core.errors import PwmpError

#: conditions of the agent's state machine in which the alarm is active (Part 9
#: ActiveState True); see ``pwmp.models.core.alarms.Condition``
ACTIVE_CONDITIONS = ("active", "clearing")
CONDITIONS = ("normal", "pending", "active", "clearing", "unmonitored")


class ViewError(PwmpError):
    """A payload of the agent that the bridge cannot use; ``reason`` is counted."""

    def __init__(self, reason: str, detail: str):
        super().__init__(f"{reason}: {detail}")
        self.reason, self.detail = reason, detail


def _number(value: Any) -> float | None:
    """A finite float or None (the agent sends non-finite values as null)."""
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        return None
    return float(value) if math.isfinite(value) else None


@dataclass(frozen=True)
class AxisView:
    """One axis as the agent last reported it.

    ``condition`` is the agent's (normal, pending, active, clearing, unmonitored);
    ``acked``/``latched``/``severity`` (0-3)/``peak_ratio`` as in
    ``pwmp.models.core.alarms.AxisAlarmState``; ``M``/``eta``/``ratio`` the latest
    residual telemetry (or the alarm event's values); ``t`` the agent's time of the
    last transition, ``kind`` its kind (active, cleared, acked, reset, severity).
    """

    axis: int
    condition: str = "normal"
    acked: bool = True
    latched: bool = False
    severity: int = 0
    peak_ratio: float | None = None
    M: float | None = None
    eta: float | None = None
    ratio: float | None = None
    t: float | None = None
    kind: str | None = None

    @property
    def active(self) -> bool:
        return self.condition in ACTIVE_CONDITIONS

    @property
    def monitored(self) -> bool:
        return self.condition != "unmonitored"

    def to_dict(self) -> dict[str, Any]:
        return {"axis": self.axis, "condition": self.condition, "active": self.active,
                "acked": self.acked, "latched": self.latched, "severity": self.severity,
                "peak_ratio": self.peak_ratio, "M": self.M, "eta": self.eta,
                "ratio": self.ratio, "t": self.t, "kind": self.kind}


def _axis_of(body: dict, n_axes: int | None) -> int:
    axis = body.get("axis")
    if isinstance(axis, bool) or not isinstance(axis, int):
        raise ViewError("wrong_type", f"axis {axis!r} is not an integer")
    if axis < 1 or (n_axes is not None and axis > n_axes):
        raise ViewError("unknown_axis", f"axis {axis} outside 1..{n_axes or '?'}")
    return axis


def _flags(body: dict) -> dict[str, Any]:
    """The state fields a state reply and an alarm event share."""
    condition = body.get("condition", body.get("state"))
    if condition not in CONDITIONS:
        raise ViewError("wrong_type", f"state {condition!r} is not one of {CONDITIONS}")
    out: dict[str, Any] = {"condition": condition}
    for name in ("acked", "latched"):
        if isinstance(body.get(name), bool):
            out[name] = body[name]
    if isinstance(body.get("severity"), int) and not isinstance(body["severity"], bool):
        out["severity"] = int(body["severity"])
    if "peak_ratio" in body:
        out["peak_ratio"] = _number(body["peak_ratio"])
    return out


@dataclass
class RobotView:
    """The bridge's picture of one robot; every ``apply_*`` returns the changed axes.

    ``alive`` is None until the agent's liveliness token was seen or missed, then
    True/False; ``n_axes`` None until a status reply said it.
    """

    name: str
    alive: bool | None = None
    n_axes: int | None = None
    model_id: str | None = None
    faulty_axis: int | None = None
    active: tuple[int, ...] = ()
    several: bool = False
    axes: dict[int, AxisView] = field(default_factory=dict)
    status: dict | None = None

    def axis(self, axis: int) -> AxisView:
        return self.axes.get(axis) or AxisView(axis)

    def _set(self, view: AxisView) -> bool:
        old = self.axes.get(view.axis)
        self.axes[view.axis] = view
        return old != view

    def apply_alarm(self, body: dict) -> tuple[int, ...]:
        """An alarm event or a state reply on ``alarms/axisS``."""
        axis = _axis_of(body, self.n_axes)
        kind = body.get("type")
        if kind not in ("alarm", "state"):
            raise ViewError("wrong_type", f"alarm payload of type {kind!r}")
        changes = _flags(body)
        if kind == "alarm":
            changes["kind"] = body.get("kind")
            changes["t"] = _number(body.get("t"))
            for name in ("M", "eta", "ratio"):
                if name in body:
                    changes[name] = _number(body[name])
        return (axis,) if self._set(replace(self.axis(axis), **changes)) else ()

    def apply_status(self, body: dict) -> tuple[int, ...]:
        """An ``agent/status`` reply: axis count, model id and every axis' state."""
        axes = body.get("axes")
        if not isinstance(axes, list) or not axes:
            raise ViewError("missing_field", "status without axes")
        self.status, self.n_axes = body, len(axes)
        self.model_id = body.get("model_id") if isinstance(body.get("model_id"),
                                                           str) else None
        changed = []
        for entry in axes:
            if not isinstance(entry, dict):
                raise ViewError("wrong_type", "status axes entry is not a map")
            changed += self.apply_alarm({**entry, "type": "state"})
        for stale in [a for a in self.axes if a > self.n_axes]:
            del self.axes[stale]
        return tuple(changed)

    def apply_localisation(self, body: dict) -> bool:
        faulty = body.get("faulty_axis")
        if faulty is not None:
            faulty = _axis_of({"axis": faulty}, self.n_axes)
        active = body.get("active", [])
        if not isinstance(active, list):
            raise ViewError("wrong_type", "localisation active is not a list")
        new = (faulty, tuple(_axis_of({"axis": a}, self.n_axes) for a in active),
               body.get("several") is True)
        old = (self.faulty_axis, self.active, self.several)
        self.faulty_axis, self.active, self.several = new
        return old != new

    def apply_residuals(self, body: dict) -> tuple[int, ...]:
        """Latest M, η, ratio per axis (the last row of a batch)."""
        rows = {}
        for name in ("M", "eta", "ratio"):
            value = body.get(name)
            if not isinstance(value, list) or not value:
                raise ViewError("missing_field", f"residuals without {name}")
            if isinstance(value[0], list):
                value = value[-1]
            rows[name] = value
        n = len(rows["M"])
        if self.n_axes is not None and n != self.n_axes:
            raise ViewError("wrong_axis_count", f"{n} residuals for {self.n_axes} axes")
        changed = []
        for a in range(1, n + 1):
            vals = {k: _number(v[a - 1]) if a - 1 < len(v) else None
                    for k, v in rows.items()}
            if self._set(replace(self.axis(a), **vals)):
                changed.append(a)
        return tuple(changed)

    def set_alive(self, alive: bool) -> bool:
        old, self.alive = self.alive, alive
        return old != alive

    def to_dict(self) -> dict[str, Any]:
        return {"robot": self.name, "alive": self.alive, "model_id": self.model_id,
                "faulty_axis": self.faulty_axis, "active": list(self.active),
                "several": self.several,
                "axes": [self.axes[a].to_dict() for a in sorted(self.axes)]}
