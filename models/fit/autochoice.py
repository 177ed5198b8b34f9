"""The decision of ``pwmp fit --auto``: which measured candidate to keep, a (th, degree)
pair, or under a continuous payload range (where th and degree do not shape the fit) a
number of payload directions.

:mod:`pwmp.models.fit.autotune` measures every candidate (detection rate of the injected
faults of eqs. (30)-(32), false alarms per hour on held-out healthy trajectories with η of
eq. (2)); this module only decides, as a pure function of those figures:

1. a candidate that leaves an axis without polynomial (or could not be scored) is out;
2. a candidate whose measured false-alarm rate exceeds ``max_fa_per_hour`` is out;
3. among the rest, the highest detection rate wins (ties: fewer false alarms, then fewer
   coefficients);
4. when no candidate detects any injected fault, or none that detects meets the
   false-alarm constraint, there is no choice: :class:`AutoRefused` says why in one line
   and what to change (more healthy data, th per axis, the constraint itself).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

from pwmp.models.core.errors import PwmpError

__all__ = ["MAX_FA_PER_HOUR", "AutoRefused", "choose", "label", "rule_text"]

#: default false-alarm constraint of ``--auto`` (alarm onsets per hour of healthy data)
MAX_FA_PER_HOUR = 1.0


class AutoRefused(PwmpError):
    """``--auto`` found no candidate worth keeping; the message says what to change."""


def rule_text(max_fa_per_hour: float) -> str:
    return (f"candidates with at most {max_fa_per_hour:g} false alarms per hour on the "
            "held-out healthy trajectories (η of eq. (2) at the requested FA level); "
            "among them the highest detection rate of the injected faults; ties -> "
            "fewer false alarms, then fewer coefficients; no detection at all or no "
            "candidate under the constraint -> refused")


def _axes(values: Sequence[int]) -> str:
    return ", ".join(str(a) for a in values)


def label(c: Any) -> str:
    """What a candidate is: "th 0.3 degree 3", or "payload directions 2" for a
    candidate of a continuous payload range (``directions`` set)."""
    k = getattr(c, "directions", None)
    return f"payload directions {k}" if k is not None else f"th {c.th:g} degree {c.degree}"


def _th_shapes(cands: Sequence[Any]) -> bool:
    """Does th shape these candidates' fits (not under a continuous payload range)?"""
    return all(getattr(c, "directions", None) is None for c in cands)


def choose(cands: Sequence[Any], max_fa_per_hour: float = MAX_FA_PER_HOUR,
           calibration_seconds: float = math.nan) -> Any:
    """The candidate to keep (see the module docstring), or :class:`AutoRefused`.

    Parameters
    ----------
    cands : sequence of pwmp.models.fit.autotune.Candidate
        Measured candidates (``excluded`` set on those that could not be scored).
    max_fa_per_hour : float
        The false-alarm constraint (onsets per hour of held-out healthy data).
    calibration_seconds : float
        Length of the healthy data η was calibrated on, quoted in the refusal.
    """
    if not (isinstance(max_fa_per_hour, int | float) and max_fa_per_hour >= 0):
        raise PwmpError(f"the false-alarm constraint must be >= 0 per hour, got "
                        f"{max_fa_per_hour!r}")
    scored = [c for c in cands if c.excluded is None]
    if not scored:
        raise AutoRefused(
            f"no {'(th, degree)' if _th_shapes(cands) else 'payload direction count'} "
            "of the grid gives a polynomial on every axis ("
            + "; ".join(f"{label(c)}: {c.excluded}" for c in cands) + "); "
            + ("raise --auto-th, give the noisy axes their own th (--th per axis, "
               "without --auto) or record more healthy data" if _th_shapes(cands)
               else "record more healthy data"))
    cal = (f" (η rests on {calibration_seconds:.0f} s of calibration trajectories)"
           if math.isfinite(calibration_seconds) else "")
    detecting = [c for c in scored if c.detection_rate > 0]
    if not detecting:
        if all(c.n_episodes == 0 for c in scored):
            raise AutoRefused(
                "no injected fault could show on the fault-test trajectories (no axis "
                "excited there): record more, and more varied, healthy motion")
        never = sorted(set.intersection(*(
            {a + 1 for a, (h, n) in enumerate(zip(c.detected_per_axis,
                                                  c.episodes_per_axis)) if n and not h}
            for c in scored)))
        raise AutoRefused(
            f"no candidate of {len(scored)} detects any of the injected faults "
            f"(0 of {max(c.n_episodes for c in scored)} episodes): record more healthy "
            f"data{cal}"
            + (f", or fit without --auto with a th per axis (--th a,b,...) lower on the "
               f"axes that never detect ({_axes(never) or 'none singled out'}) if their "
               "M95 allows it" if _th_shapes(scored) else
               f" (the axes that never detect: {_axes(never) or 'none singled out'})"))
    ok = [c for c in detecting if c.false_alarms_per_hour <= max_fa_per_hour]
    if not ok:
        best = min(detecting, key=lambda c: c.false_alarms_per_hour)
        per_axis = best.false_alarm_onsets_per_axis
        noisy = [a + 1 for a in sorted(range(len(per_axis)), key=lambda a: -per_axis[a])
                 if per_axis[a] > 0]
        raise AutoRefused(
            f"no detecting candidate meets the false-alarm constraint of "
            f"{max_fa_per_hour:g} per hour (the lowest, {label(best)}, raises "
            f"{best.false_alarms_per_hour:.3g} per hour, onsets on axes "
            f"{_axes(noisy) or '-'}): record more healthy data{cal}, "
            + ("give those axes a larger th (--th per axis, without --auto), "
               if _th_shapes(detecting) else "")
            + "or relax the constraint (--auto-max-fa)")
    return min(ok, key=lambda c: (-round(c.detection_rate, 9),
                                  c.false_alarms_per_hour, c.n_coeffs))
