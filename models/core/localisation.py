"""Localisation: which axis is faulty when the set of axes in alarm changes.

Pure: a function of the current ratios ρ_a = M_a / η_a and the alarm states, called by
:class:`pwmp.models.core.detector.Detector` at every change of the active set.
See ``docs/detection.md``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

from pwmp.models.core.alarms import AxisAlarmState, Condition, plain_float

__all__ = ["Localisation", "localise"]


@dataclass(frozen=True)
class Localisation:
    """Which axis is faulty, emitted whenever the set of axes in alarm changes.

    ``ranking`` holds every monitored axis as (axis, ρ) by decreasing ρ (NaN last;
    unmonitored axes are left out); ``faulty_axis`` is the axis in alarm with the
    largest ρ (None when none is); ``several`` flags two or more axes in alarm at once —
    a collision/contact or a common cause rather than one axis' drive.
    """

    t: float
    faulty_axis: int | None
    active: list[int]
    ranking: list[tuple[int, float]]
    several: bool
    model_id: str = ""
    sample: int = -1

    def to_dict(self) -> dict[str, Any]:
        return {"type": "localisation", "t": float(self.t),
                "faulty_axis": self.faulty_axis, "active": list(self.active),
                "ranking": [[a, plain_float(r)] for a, r in self.ranking],
                "several": self.several, "model_id": self.model_id,
                "sample": self.sample}


def localise(t: float, ratio: Sequence[float], states: Sequence[AxisAlarmState],
             model_id: str = "", sample: int = -1) -> Localisation:
    """Localisation rule (pure): one axis in alarm → it; several → the largest ρ, flagged.

    ``ratio[a]`` is the current ρ of axis a+1; an axis in alarm with NaN ρ (warm-up after
    a buffer reset) is ranked by its episode peak. Axes in UNMONITORED are not ranked.
    """
    def key(a: int) -> float:
        r = ratio[a]
        if not math.isnan(r):
            return float(r)
        p = states[a].peak_ratio
        return float(p) if p is not None else -math.inf

    n = len(states)
    watched = [a for a in range(n) if states[a].condition is not Condition.UNMONITORED]
    ranking = sorted(watched, key=lambda a: (math.isnan(ratio[a]), -_nan0(ratio[a]), a))
    active = [a + 1 for a in range(n) if states[a].in_alarm]
    faulty = None
    if active:
        faulty = max(active, key=lambda ax: (key(ax - 1), -ax))
    return Localisation(float(t), faulty, active,
                        [(a + 1, float(ratio[a])) for a in ranking],
                        len(active) >= 2, model_id, sample)


def _nan0(x: float) -> float:
    return 0.0 if math.isnan(x) else float(x)
