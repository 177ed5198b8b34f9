"""Localisation: which axis is faulty when the set of axes in alarm changes.

An axis is judged by the change of its ratio ρ_a = M_a / η_a against its own recent
baseline, not by ρ alone: an axis that has been chattering (ρ often far above 1) would
otherwise capture the localisation of a fault that starts on another axis. The baseline
(:class:`RatioBaseline`) is the largest ρ_a of the last ``n_blocks`` completed blocks of
``block_s`` seconds (a windowed maximum, O(1) amortised per sample, updated one sample
or one batch at a time, identical either way); the change score of eq. (1)'s ratio is

    c_a = ρ_a / max(1, peak_a),

so an axis whose recent history stayed below η is scored by ρ_a itself (the rule of
eq. (1)), and a chattering axis only by how far it exceeds its own recent peaks. An axis
in alarm *moves* when c_a ≥ 1. :func:`localise` is pure; the detector calls it at every
change of the active set. See ``docs/detection.md``.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from pwmp.models.core.alarms import (
    AxisAlarmState,
    Condition,
    DetectorError,
    plain_float,
)

__all__ = [
    "BASELINE_BLOCKS",
    "BASELINE_BLOCK_S",
    "Localisation",
    "RatioBaseline",
    "change_scores",
    "localise",
]

#: length (s) of one block of the per-axis ratio baseline
BASELINE_BLOCK_S = 1.0
#: completed blocks the baseline remembers (its horizon is their span, 60 s)
BASELINE_BLOCKS = 60


@dataclass(frozen=True)
class Localisation:
    """Which axis is faulty, emitted whenever the set of axes in alarm changes.

    ``ranking`` holds every monitored axis as (axis, ρ) by decreasing change score
    c_a = ρ_a / max(1, recent peak of ρ_a) (then decreasing ρ; NaN last; unmonitored
    axes are left out) — the order of ρ itself unless an axis was above η in the
    baseline's horizon; ``faulty_axis`` is the axis in alarm with the largest change
    (None when none is); ``several`` flags two or more axes in alarm that *moved*
    (c_a ≥ 1) at once — a collision/contact or a common cause rather than one axis'
    drive. An axis that was already chattering at the same level does not count.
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


def change_scores(ratio: Sequence[float], peak: Sequence[float] | None) -> list[float]:
    """c_a = ρ_a / max(1, peak_a) (NaN ρ stays NaN; a NaN or missing peak counts as 1)."""
    if peak is None:
        return [float(r) for r in ratio]
    return [float(r) / max(1.0, p) for r, p in zip(ratio, peak)]


def localise(t: float, ratio: Sequence[float], states: Sequence[AxisAlarmState],
             model_id: str = "", sample: int = -1,
             peak: Sequence[float] | None = None) -> Localisation:
    """Localisation rule (pure): the axis in alarm whose ratio changed most.

    Parameters
    ----------
    t : float
    ratio : sequence of float, shape (n_axes,)
        Current ρ per axis; an axis in alarm with NaN ρ (warm-up after a buffer reset)
        is scored by its episode peak.
    states : sequence of AxisAlarmState
        Axes in UNMONITORED are not ranked.
    peak : sequence of float, optional
        Each axis' recent baseline (:meth:`RatioBaseline.peak`); None: no history
        (every score is ρ itself).

    One axis in alarm → it; several → the largest change score c_a (ties: larger ρ,
    then lower axis), ``several`` when two or more of them moved (c_a ≥ 1).
    """
    score = change_scores(ratio, peak)

    def key(a: int) -> tuple[float, float]:
        if not math.isnan(score[a]):
            return float(score[a]), float(ratio[a])
        p = states[a].peak_ratio
        if p is None:
            return -math.inf, -math.inf
        return change_scores([p], None if peak is None else [peak[a]])[0], float(p)

    n = len(states)
    watched = [a for a in range(n) if states[a].condition is not Condition.UNMONITORED]
    ranking = sorted(watched, key=lambda a: (math.isnan(ratio[a]), -_nan0(score[a]),
                                             -_nan0(ratio[a]), a))
    active = [a + 1 for a in range(n) if states[a].in_alarm]
    faulty = None
    if active:
        faulty = max(active, key=lambda ax: (*key(ax - 1), -ax))
    moved = [ax for ax in active if key(ax - 1)[0] >= 1.0]
    return Localisation(float(t), faulty, active,
                        [(a + 1, float(ratio[a])) for a in ranking],
                        len(moved) >= 2, model_id, sample)


def _nan0(x: float) -> float:
    return 0.0 if math.isnan(x) else float(x)


class RatioBaseline:
    """Per-axis recent peak of ρ: the windowed maximum of completed blocks.

    Time is cut into blocks ``[b·block_s, (b+1)·block_s)``; per axis the largest finite
    ρ of each block is kept for the last ``n_blocks`` blocks (bounded memory). At time
    t, :meth:`peak` is the largest of the blocks that *ended* before t's block and
    started within ``n_blocks`` blocks of it — so the ρ that raises an alarm is never
    part of the baseline it is judged against. A maximum is exact in any order, so
    feeding samples one at a time (:meth:`observe1`) or in batches (:meth:`observe`)
    gives the same peaks.

    Parameters
    ----------
    n_axes : int
    block_s : float
    n_blocks : int
    """

    def __init__(self, n_axes: int, block_s: float = BASELINE_BLOCK_S,
                 n_blocks: int = BASELINE_BLOCKS):
        if not (isinstance(block_s, int | float) and math.isfinite(block_s)
                and block_s > 0):
            raise DetectorError(f"baseline block_s must be > 0, got {block_s!r}")
        if isinstance(n_blocks, bool) or not isinstance(n_blocks, int) or n_blocks < 1:
            raise DetectorError(f"baseline n_blocks must be a positive integer, got "
                                f"{n_blocks!r}")
        self.n_axes = int(n_axes)
        self.block_s = float(block_s)
        self.n_blocks = n_blocks
        # completed blocks (index, per-axis max list); a batch may add more than
        # n_blocks of them, pruned at the next call
        self._done: deque[tuple[int, list[float]]] = deque()
        self._cur_idx: int | None = None
        self._cur: list[float] = [math.nan] * self.n_axes

    def _block(self, t: float) -> int:
        return math.floor(t / self.block_s)

    def _close(self, new_idx: int) -> None:
        if self._cur_idx is not None and any(not math.isnan(v) for v in self._cur):
            self._done.append((self._cur_idx, self._cur))
        self._cur_idx, self._cur = new_idx, [math.nan] * self.n_axes

    def _prune(self, b: int) -> None:
        """Forget the blocks no time from block ``b`` on can see."""
        while self._done and self._done[0][0] < b - self.n_blocks:
            self._done.popleft()

    def observe1(self, t: float, ratio: Sequence[float]) -> None:
        """One sample: ``ratio`` per axis, NaN where it does not count (out of domain)."""
        b = self._block(t)
        if b != self._cur_idx:
            self._close(b)
            self._prune(b)
        self._cur = _fmax(self._cur, ratio)

    def observe(self, t: np.ndarray, ratio: np.ndarray) -> None:
        """k samples (time order): ``t`` (k,), ``ratio`` (k, n_axes), NaN not counted."""
        if t.shape[0] == 0:
            return
        blocks = np.floor(t / self.block_s).astype(np.int64)
        self._prune(int(blocks[0]))  # rows of this batch may still see older blocks
        starts = np.flatnonzero(np.r_[True, blocks[1:] != blocks[:-1]])
        with np.errstate(invalid="ignore"):
            maxima = np.fmax.reduceat(ratio, starts, axis=0).tolist()
        for s, row in zip(starts.tolist(), maxima):
            b = int(blocks[s])
            if b == self._cur_idx:
                row = _fmax(self._cur, row)
            else:
                self._close(b)
            self._cur = row

    def peak(self, t: float) -> list[float]:
        """Per axis, the largest ρ of the completed blocks within the horizon of t
        (NaN when none)."""
        b = self._block(t)
        lo = b - self.n_blocks
        out = [math.nan] * self.n_axes
        for idx, row in self._done:
            if lo <= idx < b:
                out = _fmax(out, row)
        if self._cur_idx is not None and lo <= self._cur_idx < b:
            out = _fmax(out, self._cur)
        return out


def _fmax(a: Sequence[float], b: Sequence[float]) -> list[float]:
    """Elementwise maximum ignoring NaN (``np.fmax`` in Python floats)."""
    return [y if y > x or math.isnan(x) else x for x, y in zip(a, b)]
