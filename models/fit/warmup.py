"""Fit the warm-up direction of :mod:`pwmp.models.core.warmup` and decide whether to track it.

After the polynomials (and the payload range, its load friction), the signed residual
r_a of every fit row holds what the drift of each joint's friction left: the
polynomials took its mean over the fit trajectories. With F_a(x) the axis' own friction
features and one coordinate s_k per fit trajectory, r_a ≈ s_k·F_a c_a is fitted by
alternating least squares (:func:`warmup_direction`, on each trajectory's Gram and
moments of F_a: one pass over the rows), starting from the leading principal direction
of the trajectories' own friction changes, every axis weighed by w_a = 1/var r_a, and
without the trajectories whose coordinate is an outlier (:func:`trimmed_direction`).
The kept trajectories' coordinates, widened by a tenth of their span, bound the
correction online. The direction is kept only if tracking it (the estimate's steady
state on each calibration trajectory, :meth:`~pwmp.models.core.model.PwmpModel.steady`,
as η is calibrated) lowers the weighted squared residual of the calibration
trajectories, held out of the fit, by at least ``min_gain``; the model's
``metadata["warmup"]`` says what was measured and why it is or is not tracked.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from pwmp.models.core.warmup import (WARMUP_PRIOR_S, WARMUP_TIME_CONSTANT_S, WarmupTracker,
                                     term_columns)

__all__ = ["WARMUP_MIN_GAIN", "describe_warmup", "direction_statistics", "fit_warmup",
           "friction_terms", "trimmed_direction", "warmup_direction", "warmup_summary"]

#: the least share of the calibration trajectories' weighted squared residual that
#: tracking must remove to be kept
WARMUP_MIN_GAIN = 0.02
#: fit trajectories the direction needs (each gives one coordinate s_k)
WARMUP_MIN_TRAJECTORIES = 3
#: the range the correction is held to: the fit trajectories' coordinates, widened by
#: this share of their span on each side
RANGE_MARGIN = 0.1
#: a trajectory whose coordinate lies more than this many (normal-scaled) MADs from the
#: median is left out of the direction (:func:`trimmed_direction`)
WARMUP_TRIM_Z = 6.0


def friction_terms(model) -> list[np.ndarray] | None:
    """Per modelled axis, the library term indices of its own friction features (F_a);
    None when the library does not name them (only the rigid-body library does)."""
    lib = model.library
    if not hasattr(lib, "context_directions"):
        return None
    out = []
    for a in model.axes:
        terms = np.asarray(lib.axis_terms(a.axis), dtype=np.int64)
        out.append(terms[lib.context_directions(a.axis, terms)[1]])
    return out


def direction_statistics(F: list[np.ndarray], r: np.ndarray, traj: np.ndarray):
    """(trajectory ids, their row counts, per axis the Grams F_ka'F_ka (K, f_a, f_a)
    and the moments F_ka' r_ka (K, f_a) of every trajectory k): all the alternating
    least squares of :func:`warmup_direction` needs (s_k is constant on a trajectory),
    one pass over the rows."""
    ids, counts = np.unique(traj, return_counts=True)
    sl = [traj == k for k in ids]
    G = [np.stack([Fa[m].T @ Fa[m] for m in sl]) for Fa in F]
    h = [np.stack([Fa[m].T @ r[m, a] for m in sl]) for a, Fa in enumerate(F)]
    return ids, counts, G, h


def _solve(A: np.ndarray, b: np.ndarray) -> np.ndarray:
    return np.linalg.lstsq(A, b, rcond=None)[0]


def warmup_direction(F: list[np.ndarray], r: np.ndarray, traj: np.ndarray,
                     w: np.ndarray, n_iter: int = 30):
    """(c: per axis (f_a,), s: {trajectory: coordinate}) of r_a ≈ s_k·F_a c_a (ALS,
    axes weighed by ``w``), s centred on the trajectories."""
    return _direction(direction_statistics(F, r, traj), w, n_iter)


def _direction(stats, w: np.ndarray, n_iter: int = 30, keep=None):
    """:func:`warmup_direction` from its :func:`direction_statistics`, on the
    trajectory ids ``keep`` only (all when None)."""
    ids, counts, G, h = stats
    use = np.ones(ids.size, dtype=bool) if keep is None else np.isin(ids, keep)
    ids = ids[use]
    G, h = [g[use] for g in G], [x[use] for x in h]
    # each trajectory's own least-squares friction change, all axes, measured as the
    # torque it makes (R_a: the Cholesky factor of the pooled Gram of F_a, per row), so
    # that a change the features barely see cannot lead the principal direction
    rows = float(counts[use].sum())
    R = [np.linalg.cholesky(g.sum(axis=0) / rows + 1e-12 * np.eye(g.shape[1])).T
         for g in G]
    D = np.array([np.concatenate([R[a] @ _solve(G[a][k], h[a][k]) * np.sqrt(w[a])
                                  for a in range(len(G))]) for k in range(ids.size)])
    D -= D.mean(axis=0)
    vec = np.linalg.svd(D, full_matrices=False)[2][0]
    cuts = np.cumsum([0] + [g.shape[1] for g in G])
    c = [np.linalg.solve(R[a], vec[cuts[a]:cuts[a + 1]]) / np.sqrt(w[a])
         for a in range(len(G))]
    s = np.zeros(ids.size)
    for _ in range(n_iter):
        num = sum(w[a] * (h[a] @ c[a]) for a in range(len(G)))              # (K,)
        den = sum(w[a] * np.einsum("kij,i,j->k", G[a], c[a], c[a]) for a in range(len(G)))
        s = num / np.maximum(den, 1e-300)
        c = [_solve(np.einsum("k,kij->ij", s * s, G[a]), s @ h[a]) for a in range(len(G))]
    return c, dict(zip(ids.tolist(), (s - s.mean()).tolist()))


def trimmed_direction(F, r, traj, w, z: float = WARMUP_TRIM_Z, rounds: int = 3):
    """:func:`warmup_direction` without the trajectories whose coordinate is an outlier
    (|s_k − median| > ``z`` MADs of the others: one trajectory's own residual, not a
    drift the trajectories share), refitted until none is left out anew; returns
    (c, s of the kept trajectories, ids left out)."""
    stats = direction_statistics(F, r, traj)
    out: list[int] = []

    def fit():
        return _direction(stats, w, keep=[int(k) for k in stats[0] if int(k) not in out])
    for _ in range(rounds):
        c, s = fit()
        v = np.array(list(s.values()))
        med = np.median(v)
        mad = np.median(np.abs(v - med))
        new = [int(k) for k, x in s.items() if mad > 0 and abs(x - med) > z * 1.4826 * mad]
        if not new or len(s) - len(new) < WARMUP_MIN_TRAJECTORIES:
            return c, s, sorted(out)
        out += new
    c, s = fit()   # without the last round's outliers too
    return c, s, sorted(out)


def warmup_summary(metadata: dict) -> dict | None:
    """``metadata["warmup"]`` without the per-trajectory coordinates (what ``pwmp info``
    and the zoo report); None when the fit recorded none."""
    report = metadata.get("warmup")
    return None if report is None else {k: v for k, v in report.items()
                                        if k != "fit_coordinates"}


def describe_warmup(report: dict) -> str:
    """One line of ``metadata["warmup"]`` for ``pwmp fit`` and ``pwmp info``."""
    if report.get("tracked"):
        return (f"tracked online (time constant {report['time_constant_s']:g} s; removes "
                f"{100 * report['gain']:.0f} % of the calibration trajectories' residual)")
    return f"not tracked: {report.get('reason', '')}"


def _weighted_sse(r: np.ndarray, w: np.ndarray) -> float:
    ok = np.isfinite(r)
    return float((np.where(ok, r, 0.0) ** 2 * w).sum())


def fit_warmup(model, X: np.ndarray, tau: np.ndarray, traj: np.ndarray,
               cal: tuple[np.ndarray, np.ndarray, np.ndarray] | None,
               time_constant_s: float = WARMUP_TIME_CONSTANT_S,
               prior_s: float = WARMUP_PRIOR_S,
               min_gain: float = WARMUP_MIN_GAIN) -> tuple[WarmupTracker | None, dict]:
    """(the tracker or None, the report for ``metadata["warmup"]``) of a payload-range
    ``model`` from its fit rows (X, τ, trajectory ids) and the calibration rows ``cal``
    = (X, τ, trajectory ids) (the module docstring)."""
    report = {"time_constant_s": float(time_constant_s), "min_gain": float(min_gain)}
    terms = friction_terms(model)
    ids = np.unique(traj)
    why = ("the library names no friction features (a URDF's rigid-body library does)"
           if terms is None else
           f"{ids.size} fit trajectories (the direction needs {WARMUP_MIN_TRAJECTORIES})"
           if ids.size < WARMUP_MIN_TRAJECTORIES else
           "no calibration trajectories held out of the fit to measure it on"
           if cal is None else None)
    if why is not None:
        return None, {**report, "tracked": False, "reason": why}
    r = model.signed_residuals(X, tau)
    ok = np.isfinite(r).all(axis=1)
    lib = model.library
    G1 = lib.base_ones(model.normalise(X[ok]))   # one base for every axis' F_a
    F = [term_columns(lib, G1, t) for t in terms]
    var = np.var(r[ok], axis=0)
    w = np.where(var > 0, 1.0 / np.where(var > 0, var, 1.0), 0.0)
    c, s_fit, trimmed = trimmed_direction(F, r[ok], traj[ok], w)
    report["trimmed_trajectories"] = trimmed
    g = np.column_stack([Fa @ ca for Fa, ca in zip(F, c)])
    s_all = np.array(list(s_fit.values()))
    margin = RANGE_MARGIN * (s_all.max() - s_all.min())
    tracker = WarmupTracker(tuple(tuple(t.tolist()) for t in terms),
                            tuple(tuple(ca.tolist()) for ca in c), tuple(w.tolist()),
                            float(np.mean((w * g * g).sum(axis=1))), float(time_constant_s),
                            float(prior_s), float(min(s_all.min() - margin, 0.0)),
                            float(max(s_all.max() + margin, 0.0)))
    Xc, tc, trc = cal
    before = _weighted_sse(model.signed_residuals(Xc, tc), w)
    tracking = replace(model, warmup=tracker)
    # what the detector would see: the estimate's steady state per trajectory
    after = _weighted_sse(tracking.steady(tracking.signed_residuals, Xc, tc, trc), w)
    gain = 1.0 - after / before if before > 0 else 0.0
    report.update(gain=float(gain), fit_coordinates=[float(s_fit[k]) for k in sorted(s_fit)])
    if not gain >= min_gain:
        return None, {**report, "tracked": False,
                      "reason": f"tracking removes {100 * gain:.1f} % of the calibration "
                                f"trajectories' residual (needs {100 * min_gain:g} %)"}
    return tracker, {**report, "tracked": True}
