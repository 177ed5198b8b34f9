"""The drives' warm-up: a slow friction drift shared by the joints, tracked online.

Over a shift the joints' friction drifts with temperature, slowly (minutes) and, up to
a profile per axis, together. With F_a(x) axis a's own friction features in the model's
library (viscous and smooth-sign columns) and c_a a direction fitted on the training
trajectories (:mod:`pwmp.models.fit.warmup`), the torque is

    τ_a/y_scale_a ≈ P_a(x) + s(t)·g_a(x),   g_a(x) = F_a(x)·c_a,

one coordinate s(t) for every axis. It is estimated by least squares with the forgetting
factor λ = exp(−dt/τ_w) on the signed residuals r_a (weights w_a = 1/var r_a, from the
fit), from a prior worth ``prior_s`` seconds of rows at s = 0:

    N_i = λ·N_{i−1} + Σ_a w_a·g_a,i²,   b_i = λ·b_{i−1} + Σ_a w_a·g_a,i·r_a,i,
    ŝ_i = b_{i−1} / N_{i−1},

N_0 = (``prior_s``/dt)·``gg_mean``, b_0 = 0. Row i is corrected with the estimate
before its own update, held to the range of warm-up the fit trajectories spanned
[``lo``, ``hi``] (as the payload's mass is held to its trained range): every signed
error y_a − P_aj of the row loses clip(ŝ_i, lo, hi)·g_a (τ_a corrected by that much
times y_scale_a), then the errors are formed as without it
(:func:`pwmp.models.core.model.warmup_shift`). So a friction change beyond any warm-up
seen in training stays in the residual.
A fault on one axis moves ŝ only through its weight among all axes and its share of
the last τ_w seconds; ``benchmarks/warmup_tracking_benchmark.py`` measures what it
keeps. :class:`WarmupState` holds N and b: O(1) memory, updated one row at a time
(the same floating-point operations in a batch and row by row). numpy only.
"""

from __future__ import annotations

import hashlib
import json
import math
from dataclasses import dataclass
from functools import cached_property

import numpy as np

from pwmp.models.core.errors import PwmpError
from pwmp.models.core.library import slot_products

__all__ = ["WARMUP_PRIOR_S", "WARMUP_TIME_CONSTANT_S", "WarmupState", "WarmupTracker",
           "estimate_keywords", "new_estimate", "term_columns"]

#: τ_w, s: the forgetting time of the estimate (a drive warms over minutes)
WARMUP_TIME_CONSTANT_S = 300.0
#: the prior's weight, in seconds of data at s = 0 (a new estimate moves after it)
WARMUP_PRIOR_S = 10.0


@dataclass(frozen=True)
class WarmupTracker:
    """The fitted part of the module's estimate, per modelled axis in the model's order:
    ``terms`` (library term indices of F_a), ``directions`` (c_a, one per term),
    ``weights`` (w_a); ``gg_mean`` = mean over the fit rows of Σ_a w_a g_a², the time
    constant τ_w (s), the prior's length (s) and the range [``lo``, ``hi``] the
    correction's coordinate is held to."""

    terms: tuple[tuple[int, ...], ...]
    directions: tuple[tuple[float, ...], ...]
    weights: tuple[float, ...]
    gg_mean: float
    time_constant_s: float = WARMUP_TIME_CONSTANT_S
    prior_s: float = WARMUP_PRIOR_S
    lo: float = -math.inf
    hi: float = math.inf

    def __post_init__(self):
        terms = tuple(tuple(int(t) for t in ts) for ts in self.terms)
        dirs = tuple(tuple(float(c) for c in cs) for cs in self.directions)
        w = tuple(float(v) for v in self.weights)
        if not (len(terms) == len(dirs) == len(w)) or not terms:
            raise PwmpError("warm-up: terms, directions and weights need one entry per "
                            "axis")
        if any(len(t) != len(c) for t, c in zip(terms, dirs)):
            raise PwmpError("warm-up: one direction coefficient per term")
        if not all(math.isfinite(c) for cs in dirs for c in cs) \
                or not all(math.isfinite(v) and v >= 0 for v in w):
            raise PwmpError("warm-up: directions must be finite and weights >= 0")
        for name in ("gg_mean", "time_constant_s"):
            v = float(getattr(self, name))
            if not (math.isfinite(v) and v > 0):
                raise PwmpError(f"warm-up: {name} must be positive (got {v})")
        if not (math.isfinite(float(self.prior_s)) and self.prior_s >= 0):
            raise PwmpError(f"warm-up: prior_s must be >= 0 (got {self.prior_s})")
        if not float(self.lo) <= 0.0 <= float(self.hi):
            raise PwmpError(f"warm-up: [{self.lo}, {self.hi}] must hold 0 (the fit's "
                            "mean warm-up)")
        object.__setattr__(self, "terms", terms)
        object.__setattr__(self, "directions", dirs)
        object.__setattr__(self, "weights", w)

    def gains(self, library, Xs: np.ndarray, G1: np.ndarray | None = None) -> np.ndarray:
        """g (n, A) of every modelled axis on normalised rows ``Xs`` (finite), from the
        library's base with its ones column ``G1`` when the caller has it (one base for
        every axis, not one per axis: :func:`term_columns`)."""
        if G1 is None:
            G1 = library.base_ones(Xs)
        out = np.zeros((G1.shape[0], len(self.terms)))
        for k, (ts, cs) in enumerate(zip(self.terms, self.directions)):
            if ts:
                out[:, k] = term_columns(library, G1, ts) @ np.asarray(cs)
        return out

    def held(self, s: np.ndarray) -> np.ndarray:
        """The estimates ``s`` held to [``lo``, ``hi``]: the coordinate each row's
        correction uses."""
        return np.clip(s, self.lo, self.hi)

    def state(self, dt: float) -> WarmupState:
        """A new estimate (s = 0 with the prior) for samples every ``dt`` s."""
        if not (math.isfinite(dt) and dt > 0):
            raise PwmpError(f"warm-up: sample period must be positive, got {dt}")
        lam = math.exp(-dt / self.time_constant_s)
        return WarmupState(lam, self.gg_mean * self.prior_s / dt)

    def digest(self) -> str:
        """A short hash of the fitted part: two models whose estimates mean the same
        coordinate (a recalibrated η, a new id) share it."""
        return self._digest

    @cached_property
    def _digest(self) -> str:
        text = json.dumps(self.to_dict(), sort_keys=True, allow_nan=True)
        return hashlib.sha256(text.encode()).hexdigest()[:16]

    def snapshot(self, state: WarmupState) -> dict | None:
        """``state`` as a plain map with this tracker's :meth:`digest` (what the agent
        saves and carries over a model reload); None when N or b is not finite (an
        absurd torque overflowed the sums): nothing worth keeping, nor writable."""
        N, b = float(state.N), float(state.b)
        if not (math.isfinite(N) and math.isfinite(b)):
            return None
        return {"tracker": self.digest(), "N": N, "b": b, "n_rows": int(state.n_rows)}

    def resume(self, snap: dict, dt: float, age_s: float = 0.0) -> WarmupState:
        """The estimate of :meth:`snapshot` ``snap`` after ``age_s`` seconds without
        rows, forgotten over the gap as the recursion forgets, towards a new
        estimate's prior N_0: with f = exp(−age/τ_w), N = f·N_s + (1 − f)·N_0 and
        b = f·b_s. So a restart of a few seconds keeps ŝ, one of hours starts afresh
        (the drives cooled); an unknown age (NaN, inf) starts afresh. ``n_rows`` is
        the saved count. Raises PwmpError naming why ``snap`` does not fit."""
        if not isinstance(snap, dict):
            raise PwmpError("warm-up estimate: not a map")
        if snap.get("tracker") != self.digest():
            raise PwmpError("warm-up estimate of another fit (its tracker differs)")
        try:
            N, b, n = float(snap["N"]), float(snap["b"]), snap["n_rows"]
            age = float(age_s)
        except (KeyError, TypeError, ValueError, OverflowError) as exc:
            raise PwmpError(f"warm-up estimate: bad field ({exc})") from None
        if not (math.isfinite(N) and N >= 0 and math.isfinite(b)) \
                or isinstance(n, bool) or not isinstance(n, int) or n < 0:
            raise PwmpError("warm-up estimate: N must be >= 0, b finite and "
                            "n_rows a count")
        out = self.state(dt)
        # an unknown age (NaN) or an infinite one forgets everything
        f = math.exp(-max(age, 0.0) / self.time_constant_s) if math.isfinite(age) else 0.0
        out.N, out.b, out.n_rows = f * N + (1.0 - f) * out.N, f * b, n
        return out

    def to_dict(self) -> dict:
        return {"terms": [list(t) for t in self.terms],
                "directions": [list(c) for c in self.directions],
                "weights": list(self.weights), "gg_mean": float(self.gg_mean),
                "time_constant_s": float(self.time_constant_s),
                "prior_s": float(self.prior_s), "lo": float(self.lo), "hi": float(self.hi)}

    @classmethod
    def from_dict(cls, d: dict) -> WarmupTracker:
        try:
            return cls(tuple(tuple(t) for t in d["terms"]),
                       tuple(tuple(c) for c in d["directions"]),
                       tuple(d["weights"]), float(d["gg_mean"]),
                       float(d["time_constant_s"]), float(d["prior_s"]),
                       float(d["lo"]), float(d["hi"]))
        except (KeyError, TypeError, ValueError) as exc:
            raise PwmpError(f"warm-up: {exc}") from None


def term_columns(library, G1: np.ndarray, terms) -> np.ndarray:
    """The library's terms ``terms`` (n, t) from its base with the ones column ``G1``
    (:func:`~pwmp.models.core.library.slot_products`), without computing the base again
    (a rigid-body base is the regressor, the costly part)."""
    return slot_products(G1, library.slots_[np.asarray(terms, dtype=np.int64)])


def new_estimate(model) -> WarmupState | None:
    """A new warm-up estimate for ``model``; None for a model without a warm-up, or a
    stand-in that has none (an oracle, a peer)."""
    warm = getattr(model, "warmup", None)
    return None if warm is None else warm.state(model.features.dt)


def estimate_keywords(state: WarmupState | None) -> dict:
    """The error methods' keyword for the estimate ``state``: none without one, so a
    model whose errors take no estimate (an oracle, a peer) is called as before."""
    return {} if state is None else {"warmup": state}


class WarmupState:
    """N, b of the module's recursion with the forgetting factor ``lam``; ``value`` is ŝ."""

    __slots__ = ("N", "b", "lam", "n_rows")

    def __init__(self, lam: float, prior: float):
        self.lam, self.N, self.b, self.n_rows = float(lam), float(prior), 0.0, 0

    @property
    def value(self) -> float:
        return self.b / self.N if self.N > 0 else 0.0

    def copy(self) -> WarmupState:
        out = WarmupState(self.lam, 0.0)
        out.N, out.b, out.n_rows = self.N, self.b, self.n_rows
        return out

    def track(self, g: np.ndarray, r: np.ndarray, w) -> np.ndarray:
        """ŝ (n,) before each row's own update, then the update, from the gains ``g``
        and signed residuals ``r`` (n, A; a NaN residual leaves its axis out of that
        row) with the axis weights ``w``."""
        ok = np.isfinite(r) & np.isfinite(g)
        wg = np.where(ok, g, 0.0) * np.asarray(w, dtype=float)
        gg = (wg * np.where(ok, g, 0.0)).sum(axis=1).tolist()
        gr = (wg * np.where(ok, r, 0.0)).sum(axis=1).tolist()
        lam, N, b = self.lam, self.N, self.b
        out = [0.0] * len(gg)
        for i, (x, y) in enumerate(zip(gg, gr)):   # row by row: batch ≡ stream
            out[i] = b / N if N > 0 else 0.0
            N = lam * N + x
            b = lam * b + y
        self.N, self.b = N, b
        self.n_rows += len(gg)
        return np.asarray(out)
