"""Motions users run, as exact (q, q̇, q̈) of every axis on a time grid (vectorised).

Styles (:data:`STYLES`):

- ``pick-place``: a fixed cycle of waypoints drawn per robot (approach, pick, lift,
  approach, place, lift), repeated along the same path; the part is held from pick to
  place (the payload context of those rows), a dwell at pick and place.
- ``ptp``: point-to-point moves to random targets with random speed scales
  (0.2–1 of the limits) and random dwells.
- ``mixed``: point-to-point with slow segments (0.03–0.1 of the limits), fast moves
  to targets near the joint limits (0.9–1), and long dwells (2–8 s).
- ``excitation``: identification trajectories, a 5-harmonic Fourier series per axis
  (base 0.1 Hz) scaled into the joint range and the speed limit.

Moves are synchronised (every axis starts and stops together) with the minimum-jerk
profile s(u) = 10u³ − 15u⁴ + 6u⁵: peak speed 1.875·D/T and acceleration 5.774·D/T², so a
move lasts T = max over axes of max(1.875|D|/v, sqrt(5.774|D|/a)) / speed.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

STYLES = ("pick-place", "ptp", "mixed", "excitation")
_VK, _AK = 1.875, 5.7735


@dataclass(frozen=True, eq=False)
class Limits:
    """Per-axis motion range and limits used by the generators (arrays (n_axes,))."""

    lo: np.ndarray
    hi: np.ndarray
    v_max: np.ndarray
    a_max: np.ndarray


def _segments_motion(t, points, durations, dwells):
    """(q, q̇, q̈) through ``points`` (m+1, n_axes): move i lasts durations[i] and is
    followed by dwells[i]; after the last point the robot holds."""
    starts = np.concatenate([[0.0], np.cumsum(durations + dwells)[:-1]])
    k = np.clip(np.searchsorted(starts, t, side="right") - 1, 0, len(durations) - 1)
    T = durations[k]
    u = np.clip((t - starts[k]) / T, 0.0, 1.0)
    D = points[k + 1] - points[k]
    s = u**3 * (10 - 15 * u + 6 * u**2)
    sd = 30 * u**2 * (1 - u) ** 2 / T
    sdd = 60 * u * (1 - u) * (1 - 2 * u) / T**2
    moving = ((t - starts[k]) < T)[:, None]
    q = points[k] + D * s[:, None]
    return q, np.where(moving, D * sd[:, None], 0.0), np.where(moving, D * sdd[:, None], 0.0), k


def _duration(D, lim: Limits, speed):
    d = np.abs(D)
    return max(float(np.max(np.maximum(_VK * d / lim.v_max, np.sqrt(_AK * d / lim.a_max))))
               / speed, 0.05)


def _random_moves(rng, horizon, lim: Limits, speed_range, near_limits=0.0,
                  dwell=(0.0, 1.0)):
    span = lim.hi - lim.lo
    lo, hi = lim.lo + 0.05 * span, lim.hi - 0.05 * span
    pts = [rng.uniform(lo, hi)]
    dur, dw = [], []
    clock = 0.0
    while clock <= horizon:
        target = rng.uniform(lo, hi)
        if near_limits and rng.uniform() < near_limits:
            target = np.where(rng.uniform(size=target.size) < 0.5, lo + 0.02 * span,
                              hi - 0.02 * span)
        speed = rng.uniform(*speed_range)
        dur.append(_duration(target - pts[-1], lim, speed))
        dw.append(rng.uniform(*dwell))
        pts.append(target)
        clock += dur[-1] + dw[-1]
    return np.asarray(pts), np.asarray(dur), np.asarray(dw)


def pick_place_path(rng, lim: Limits) -> np.ndarray:
    """The robot's fixed cycle of 6 waypoints (drawn once per robot)."""
    span = lim.hi - lim.lo
    mid = 0.5 * (lim.lo + lim.hi)
    pick = mid + rng.uniform(-0.3, 0.3, span.size) * span
    place = mid + rng.uniform(-0.3, 0.3, span.size) * span
    lift = rng.uniform(0.04, 0.10, span.size) * span
    return np.array([pick + lift, pick, pick + lift, place + lift, place, place + lift])


def motion(style: str, rng, t, lim: Limits, path=None):
    """Exact (q, q̇, q̈) of ``style`` on the grid ``t`` and a held-part mask (n,).

    ``path`` (6, n_axes) is the robot's pick-and-place cycle (``pick-place`` only); the
    mask is True where the part is held (from the pick dwell to the place dwell).
    """
    horizon = float(t[-1]) if t.size else 0.0
    n_ax = lim.lo.size
    held = np.zeros(t.size, dtype=bool)
    if style == "excitation":
        w = 2 * np.pi * 0.1 * np.arange(1, 6)
        a = rng.standard_normal((5, n_ax)) / np.arange(1, 6)[:, None]
        b = rng.standard_normal((5, n_ax)) / np.arange(1, 6)[:, None]
        ph = np.outer(t, w)
        q = np.sin(ph) @ (a / w[:, None]) - np.cos(ph) @ (b / w[:, None])
        qd = np.cos(ph) @ a + np.sin(ph) @ b
        qdd = -np.sin(ph) @ (a * w[:, None]) + np.cos(ph) @ (b * w[:, None])
        amp = np.max(np.abs(q), axis=0) + 1e-12
        c = np.minimum(0.4 * (lim.hi - lim.lo) / amp,
                       0.8 * lim.v_max / (np.max(np.abs(qd), axis=0) + 1e-12))
        c = np.minimum(c, 0.8 * lim.a_max / (np.max(np.abs(qdd), axis=0) + 1e-12))
        mid = 0.5 * (lim.lo + lim.hi)
        return mid + c * q, c * qd, c * qdd, held
    if style == "pick-place":
        speed = rng.uniform(0.4, 1.0)
        cyc = np.asarray(path, dtype=float)
        one = sum(_duration(cyc[(i + 1) % 6] - cyc[i], lim, speed) for i in range(6))
        n_cyc = int(np.ceil(horizon / max(one, 1e-3))) + 1
        pts = np.vstack([np.tile(cyc, (n_cyc, 1)), cyc[:1]])
        dur = np.array([_duration(pts[i + 1] - pts[i], lim, speed)
                        for i in range(len(pts) - 1)])
        dw = np.zeros(len(dur))
        dw[0::6] = rng.uniform(0.3, 0.8, dw[0::6].size)   # at pick (after move 0)
        dw[3::6] = rng.uniform(0.3, 0.8, dw[3::6].size)   # at place (after move 3)
        q, qd, qdd, k = _segments_motion(t, pts, dur, dw)
        starts = np.concatenate([[0.0], np.cumsum(dur + dw)[:-1]])
        in_seg = k % 6
        arrived = (t - starts[k]) >= dur[k]
        # grasped at the end of the pick dwell, released on arrival at the place
        held = (in_seg == 1) | (in_seg == 2) | ((in_seg == 3) & ~arrived)
        return q, qd, qdd, held
    if style == "ptp":
        pts, dur, dw = _random_moves(rng, horizon, lim, (0.2, 1.0), dwell=(0.0, 1.0))
    elif style == "mixed":
        pts, dur, dw = _random_moves(rng, horizon, lim, (0.03, 1.0), near_limits=0.3,
                                     dwell=(0.0, 2.0))
        slow = rng.uniform(size=dur.size) < 0.25
        dur = np.where(slow, dur * rng.uniform(10, 30, dur.size), dur)
        long = rng.uniform(size=dw.size) < 0.2
        dw = np.where(long, rng.uniform(2.0, 8.0, dw.size), dw)
    else:
        raise ValueError(f"unknown motion style {style!r}; expected one of "
                         f"{', '.join(STYLES)}")
    q, qd, qdd, _ = _segments_motion(t, pts, dur, dw)
    return q, qd, qdd, held
