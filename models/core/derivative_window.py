"""The derivative stencil's half width h chosen from the recording itself.

The Savitzky–Golay second derivative of order p = 3 over s = −h..h (taps c, unit
sample period) has, on a position q sampled every dt with white noise of std σ_q
(encoder quantisation, sensor noise),

    noise variance   σ_q² · Σ c_s² / dt⁴,
    bias             q⁗ · dt² · Σ c_s s⁴ / 24    (exact up to cubics; odd terms cancel),

so the mean squared error of q̈ is ``MSE(h) = σ_q² Σc²/dt⁴ + E[q⁗²] (dt² Σc s⁴/24)²``:
a short stencil lets the quantisation through, a long one smooths the motion away.
Both unknowns come from q:

- σ_q from the fourth difference, whose noise variance is 70 σ_q² and whose signal
  (q⁗ dt⁴) is negligible at robot sample rates: σ_q² = mean (Δ⁴q)² / 70;
- E[q⁗²] from a wide order-4 least-squares stencil (half width ``WIDE_HALF_S``), its
  own noise variance subtracted.

Each axis has its MSE curve; the recording's h minimises the sum over axes of
MSE_a(h) / min_h MSE_a(h) (every axis' loss relative to its own best), over
h = ⌈p/2⌉ … ``max_half_s``/dt. Derivatives never cross a trajectory. When the
recording has measured velocities, q̈ is the first derivative of q̇ (``FeatureSpec``)
and the same rule runs on q̇ (``derivative=1``: bias from q̇'s fifth derivative). The rule and its
check against the simulators' exact q̈ are in docs/modelling.md §3.
"""

from __future__ import annotations

import math

import numpy as np
from pwmp.models.core.errors import PwmpError
from pwmp.models.core.features import (
    apply_stencil,
    min_half_width,
    savgol_taps,
)
from pwmp.models.core.recording import trajectory_slices

#: half width (s) of the order-4 stencil that estimates q⁗
WIDE_HALF_S = 0.08
#: longest half width (s) the rule may choose (the features' lag is h samples)
MAX_HALF_S = 0.1


def _per_trajectory(q: np.ndarray, trajectory: np.ndarray):
    """The rows of each run of one trajectory id (derivatives never cross a change)."""
    for sl in trajectory_slices(trajectory):
        yield q[sl]


def noise_std(q: np.ndarray, trajectory: np.ndarray) -> np.ndarray:
    """σ_q per axis from the fourth difference (variance 70 σ_q² for white noise)."""
    d4 = [np.diff(part, 4, axis=0) for part in _per_trajectory(q, trajectory)
          if part.shape[0] > 4]
    if not d4:
        raise PwmpError("too few samples per trajectory to estimate the position noise")
    d4 = np.vstack(d4)
    return np.sqrt(np.mean(d4 * d4, axis=0) / 70.0)


def _bias_order(derivative: int, polyorder: int) -> int:
    """The first power m > polyorder whose moment Σ c s^m of the centred
    ``derivative``-th stencil does not cancel (same parity as the derivative)."""
    m = polyorder + 1
    return m if (m - derivative) % 2 == 0 else m + 1


def mse_curves(x: np.ndarray, trajectory: np.ndarray, dt: float, polyorder: int = 3,
               max_half_s: float = MAX_HALF_S, derivative: int = 2
               ) -> tuple[np.ndarray, np.ndarray]:
    """(half widths h, MSE per h and axis (len(h), n_axes)) of the ``derivative``-th
    Savitzky–Golay derivative of ``x``: q̈ from positions (2, the rule above) or from
    measured velocities (1). In general the bias is x^(m) dt^(m−d) Σc s^m / m! with m
    the first non-cancelling power (4 for q̈ of q, 5 for q̈ of q̇ at order 3)."""
    if not (dt > 0 and np.isfinite(dt)):
        raise PwmpError(f"sample period must be positive, got {dt}")
    x = np.asarray(x, dtype=float)
    trajectory = np.asarray(trajectory)
    sigma = noise_std(x, trajectory)
    m = _bias_order(derivative, polyorder)
    wide = max(-(-m // 2), round(WIDE_HALF_S / dt))
    cm = savgol_taps(wide, m, m)
    parts = [apply_stencil(p, cm) for p in _per_trajectory(x, trajectory)
             if p.shape[0] > 2 * wide]
    if not parts:
        raise PwmpError(f"trajectories shorter than {2 * wide + 1} samples: cannot "
                        f"estimate the motion's derivative of order {m}")
    xm = np.vstack(parts) / dt ** m
    xm_ms = np.maximum(np.mean(xm * xm, axis=0)
                       - sigma ** 2 * np.sum(cm ** 2) / dt ** (2 * m), 0.0)
    lo = min_half_width(polyorder)
    hs = np.arange(lo, max(lo, round(max_half_s / dt)) + 1)
    out = np.empty((hs.size, x.shape[1]))
    for i, h in enumerate(hs):
        c = savgol_taps(int(h), polyorder, derivative)
        s = np.arange(-h, h + 1, dtype=float)
        bias = dt ** (m - derivative) * float(np.sum(c * s ** m)) / math.factorial(m)
        out[i] = (sigma ** 2 * float(np.sum(c * c)) / dt ** (2 * derivative)
                  + xm_ms * bias ** 2)
    return hs, out


def auto_half_width(x: np.ndarray, trajectory: np.ndarray, dt: float,
                    polyorder: int = 3, max_half_s: float = MAX_HALF_S,
                    derivative: int = 2) -> int:
    """h minimising Σ_axes MSE_a(h) / min MSE_a (:func:`mse_curves`) for q̈ as the
    ``derivative``-th derivative of ``x`` (positions: 2; measured velocities: 1)."""
    hs, mse = mse_curves(x, trajectory, dt, polyorder, max_half_s, derivative)
    best = mse.min(axis=0)
    rel = mse[:, best > 0] / best[best > 0]
    if rel.shape[1] == 0:       # noise-free and cubic: any stencil is exact
        return int(hs[0])
    return int(hs[np.argmin(rel.sum(axis=1))])
