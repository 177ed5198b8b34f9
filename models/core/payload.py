"""A continuous payload range: the hidden context as one payload mass shared by every axis.

A payload (or a tool) held by the last link changes its inertial parameters by
Δθ_n = m·u, a mass m along one direction u (a point of fixed centre of mass scales its
first moments and inertia with m), and enters every axis' torque τ_i = Y_i θ at once.
Mode ``"clustered"`` with ``context_terms="continuous"`` stores, per axis a, two
polynomials: P_a0 (payload 0) and P_a1 (one kilogram more), so that

    P_a(x; m) = P_a0(x) + m·(P_a1(x) − P_a0(x)),    0 ≤ m ≤ m_max.

Each row estimates its own m from all axes at once, by the weighted least squares of
the two-polynomial residuals, clipped to the trained range:

    m̂ = clip(Σ_a w_a r_a g_a / Σ_a w_a g_a², m_lo, m_hi),   r_a = y_a − P_a0, g_a = P_a1 − P_a0,

and the residual of axis a is e_a = |r_a − m̂·g_a|, the role of eq. (5)'s min over
the polynomials. One mass for every axis: a fault on one axis moves m̂ only by that
axis' share of the weights Σ_a w_a g_a², where the min of eq. (5) lets each axis pick
its own polynomial. The weights w_a = 1/σ_a² are the axes' healthy residual variances.
Rows out of an axis' domain leave that axis out of m̂ (NaN, as in eq. 5); a row with
no axis left has m̂ NaN. Stateless: every row is estimated on its own (the streaming
agent needs no buffer for it).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from pwmp.models.core.errors import PwmpError

__all__ = ["PayloadRange"]


@dataclass(frozen=True)
class PayloadRange:
    """The trained payload range [``lo``, ``hi``] (kg) and each axis' weight 1/σ_a²
    (``weights``, in the model's axis order), of a model whose axes hold the two
    polynomials P_a0, P_a1 of the module docstring."""

    lo: float
    hi: float
    weights: tuple[float, ...]

    def __post_init__(self):
        w = np.asarray(self.weights, dtype=float)
        if not (np.isfinite(self.lo) and np.isfinite(self.hi) and self.lo <= self.hi):
            raise PwmpError(f"payload range [{self.lo}, {self.hi}] kg is not a range")
        if w.ndim != 1 or w.size == 0 or not np.all(np.isfinite(w)) or np.any(w <= 0):
            raise PwmpError("payload range weights must be positive, one per axis")

    def mass(self, r: np.ndarray, g: np.ndarray) -> np.ndarray:
        """m̂ per row of the residuals at payload 0 ``r`` and the per-kilogram changes
        ``g`` (both (n, A), NaN on an axis out of its domain): the module's formula."""
        ok = np.isfinite(r) & np.isfinite(g)
        rg = np.zeros(r.shape[0])
        gg = np.zeros(r.shape[0])
        # axis by axis, in a fixed order: one row and a batch give the same bits
        for a, w in enumerate(self.weights):
            rg += np.where(ok[:, a], r[:, a] * g[:, a], 0.0) * w
            gg += np.where(ok[:, a], g[:, a] * g[:, a], 0.0) * w
        with np.errstate(divide="ignore", invalid="ignore"):
            m = np.where(gg > 0, rg / gg, self.lo)
        m = np.clip(m, self.lo, self.hi)
        m[~ok.any(axis=1)] = np.nan
        return m

    def errors(self, d0: np.ndarray, d1: np.ndarray) -> np.ndarray:
        """e_a = |r_a − m̂·g_a| (n, A) from the signed residuals of both polynomials,
        ``d0`` = y − P_0 and ``d1`` = y − P_1 (n, A) (so r = d0 and g = d0 − d1)."""
        g = d0 - d1
        m = self.mass(d0, g)
        return np.abs(d0 - m[:, None] * g)

    def to_dict(self) -> dict:
        return {"lo": float(self.lo), "hi": float(self.hi),
                "weights": [float(w) for w in self.weights]}

    @classmethod
    def from_dict(cls, d: dict) -> PayloadRange:
        try:
            return cls(float(d["lo"]), float(d["hi"]),
                       tuple(float(w) for w in d["weights"]))
        except (KeyError, TypeError, ValueError) as exc:
            raise PwmpError(f"payload range: {exc}") from None
