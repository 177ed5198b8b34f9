"""Post-fit consolidation: merge near-duplicate polynomials of one axis.

The merged mode stops merging when a joint fit's M_q of eq. (22) exceeds
``merge_ratio`` × that of its parts. On short pieces or a library that only
approximates the dynamics, every piece's own polynomial is better *locally* than any
joint one, so the set keeps one polynomial per piece (issue 12: 8 polynomials on a
7-axis arm cut into 2.5 s pieces, also at th 1). Every extra polynomial then absorbs
part of a fault: e = min_k |τ − P_k(x)| (eq. 5) picks whichever polynomial a shifted
torque happens to be near.

Here the number of polynomials follows a penalised criterion instead. Each stretch of
the training data (a trajectory, cut into :func:`~pwmp.models.fit.merging.segments_of`)
is assigned to the polynomial that explains it best; two clusters are merged into one
jointly refitted polynomial when the Bayesian information criterion of the joint fit is
not worse than that of the two separate ones (:func:`bic_gain`), with

- *one noise level per cluster* (the log ratio of each cluster's residual variance
  joint / own), so that a noisier payload neither forces nor blocks a merge, and
- *effective rows* (:func:`effective_rows`): residuals of consecutive samples are
  correlated (smooth model error), so n is discounted by the lag-1 autocorrelation,
  which keeps short pieces from looking like strong evidence;

and the joint polynomial must still pass eq. (22) (M_q ≤ th on the union). Pairs are
merged greedily, the best gain first, until no pair passes.
"""

from __future__ import annotations

import math

import numpy as np

from pwmp.models.core.errors import PwmpError
from pwmp.models.core.library import FeatureLibrary
from pwmp.models.core.polyset import PolynomialSet
from pwmp.models.fit.merging import segments_of
from pwmp.models.fit.solvers import GramStats, SparseSolver


def effective_rows(residuals) -> float:
    """Rows of independent information in residual runs (consecutive samples).

    Σ_s n_s (1 − ρ) / (1 + ρ), ρ the lag-1 autocorrelation of the pooled runs clipped
    to [0, 0.999] (the variance-inflation factor of an AR(1) mean). At least 1.
    """
    runs = [np.asarray(r, dtype=float) for r in residuals if np.size(r) > 0]
    if not runs:
        return 1.0
    n = float(sum(r.size for r in runs))
    num = sum(float(np.dot(r[1:] - r.mean(), r[:-1] - r.mean())) for r in runs)
    den = sum(float(np.dot(r - r.mean(), r - r.mean())) for r in runs)
    rho = min(max(num / den if den > 0 else 0.0, 0.0), 0.999)
    return max(1.0, n * (1.0 - rho) / (1.0 + rho))


def bic_gain(n_eff, var_own, var_joint, k_own: int, k_joint: int) -> float:
    """BIC(two polynomials) − BIC(one joint polynomial); > 0 favours the merge.

    Per cluster c (effective rows n_c, residual variance σ²_c with its own polynomial,
    σ²_J,c with the joint one): BIC = Σ_c n_c log σ² + k log Σ_c n_c. ``k_own`` is the
    total number of non-zero coefficients of the separate polynomials.
    """
    n_eff = np.asarray(n_eff, dtype=float)
    tiny = np.finfo(float).tiny
    ratio = np.log(np.maximum(np.asarray(var_joint, dtype=float), tiny)
                   / np.maximum(np.asarray(var_own, dtype=float), tiny))
    return float((k_own - k_joint) * math.log(max(n_eff.sum(), 1.0))
                 - np.dot(n_eff, ratio))


class PolynomialConsolidator:
    """Merge the polynomials of one axis while the penalised criterion allows it.

    Parameters
    ----------
    library : the fitted library of the polynomial set.
    solver : sparse solver S of eq. (16) for the joint refits.
    th : precision threshold of eq. (22): a joint polynomial must keep M_q ≤ th on the
        rows of both clusters.
    q : percentile of eq. (22).
    segment_rows : longest stretch assigned as a whole (rows), as the merged mode's.
    rows_per_segment : rows of each stretch used (evenly spaced: no randomness).
    max_terms : term cap of a joint refit.
    fit_tol : solver tolerance as a fraction of th · y_ref (as the merged mode's).

    Attributes
    ----------
    polyset_ : the consolidated :class:`~pwmp.models.core.polyset.PolynomialSet`.
    merges_ : per merge, ``(clusters before, bic_gain, m_q_joint)``.
    n_dropped_ : polynomials best on no stretch (dropped: another one is better
        everywhere).
    remaining_share_ : share of the sampled training rows no polynomial explains
        (min_k |e| / y_ref > th).
    """

    def __init__(self, library: FeatureLibrary, solver: SparseSolver, *,
                 th: float = 0.3, q: float = 95.0, segment_rows: int = 7500,
                 rows_per_segment: int = 400, max_terms: int = 60,
                 fit_tol: float = 0.05):
        self.library = library
        self.solver = solver
        self.th = th
        self.q = q
        self.segment_rows = segment_rows
        self.rows_per_segment = rows_per_segment
        self.max_terms = max_terms
        self.fit_tol = fit_tol

    def _sample(self, Xn, y, groups, terms):
        """Evenly spaced rows of every stretch: Φ on ``terms``, targets."""
        Phi, ys = [], []
        for rows in segments_of(groups, y.size, self.segment_rows):
            step = max(1, rows.size // self.rows_per_segment)
            pick = rows[::step][:self.rows_per_segment]
            Phi.append(self.library.evaluate(Xn[pick], terms))
            ys.append(y[pick])
        return Phi, ys

    def _mq(self, errs) -> float:
        return float(np.percentile(np.abs(np.concatenate(errs)), self.q)) / self._y_ref

    def fit(self, polyset: PolynomialSet, Xn: np.ndarray, y: np.ndarray,
            groups: np.ndarray | None, y_ref: float) -> PolynomialConsolidator:
        """Consolidate ``polyset`` (fitted on ``Xn``, ``y``, trajectory ids ``groups``;
        ``y_ref`` the median |y| of eq. 22)."""
        if not self.th > 0 or not y_ref > 0:
            raise PwmpError("consolidation needs th > 0 and y_ref > 0")
        y = np.asarray(y, dtype=float).ravel()
        self._y_ref = float(y_ref)
        # joint refits use the terms the set already has: near-duplicates share them,
        # and the union is a few hundred columns, not the library's thousands
        union = (np.unique(np.concatenate(polyset.terms)) if polyset.n_models
                 else np.empty(0, dtype=np.int64))
        pos = np.searchsorted(union, np.arange(self.library.n_terms))
        polys = []
        for t, c in zip(polyset.terms, polyset.coefs):
            v = np.zeros(union.size)
            v[pos[t]] = c
            polys.append(v)
        self.merges_, self.n_dropped_ = [], 0
        Phi, ys = self._sample(Xn, y, groups, union) if polys else ([], [])
        if len(polys) >= 2 and polyset.domains is None:  # boxes do not merge
            polys = self._merge(polys, Phi, ys)
        terms = [union[np.flatnonzero(p)] for p in polys]
        self.polyset_ = PolynomialSet(self.library, terms,
                                      [p[np.flatnonzero(p)] for p in polys],
                                      domains=polyset.domains)
        if polys:
            e = np.min([np.abs(np.concatenate(ys) - np.vstack(Phi) @ p)
                        for p in polys], axis=0)
            self.remaining_share_ = float(np.mean(e / self._y_ref > self.th))
        else:
            self.remaining_share_ = 1.0
        return self

    def _merge(self, polys, Phi, ys):
        """Greedy merges, best BIC gain first (see the module docstring)."""
        # each stretch belongs to the polynomial with the smallest mean square error
        own = np.array([[np.mean((yv - P @ p) ** 2) for p in polys]
                        for P, yv in zip(Phi, ys)])
        clusters = {k: list(np.flatnonzero(own.argmin(axis=1) == k))
                    for k in range(len(polys))}
        clusters = {k: v for k, v in clusters.items() if v}
        self.n_dropped_ = len(polys) - len(clusters)
        # a polynomial best on no stretch duplicates one that is: it goes
        polys = {k: p for k, p in enumerate(polys) if k in clusters}
        tol = self.fit_tol * self.th * self._y_ref
        gram = ([GramStats.of(P, yv) for P, yv in zip(Phi, ys)]
                if self.solver.supports_gram else None)
        cache = {}

        def stats(p, segs):
            res = [ys[s] - Phi[s] @ p for s in segs]
            return np.mean(np.concatenate(res) ** 2), effective_rows(res), res

        def candidate(a, b):
            key = (min(a, b), max(a, b))
            if key not in cache:
                segs = clusters[a] + clusters[b]
                if gram is not None:  # the sufficient statistics of the stretches
                    joint = self.solver.solve_gram(
                        GramStats.combine([gram[s] for s in segs]), tol,
                        self.max_terms)
                else:
                    joint = self.solver.solve(np.vstack([Phi[s] for s in segs]),
                                              np.concatenate([ys[s] for s in segs]),
                                              tol=tol, max_terms=self.max_terms)
                n_eff, v_own, v_joint, res = [], [], [], []
                for c in (a, b):
                    vo, ne, _ = stats(polys[c], clusters[c])
                    vj, _, r = stats(joint, clusters[c])
                    n_eff.append(ne)
                    v_own.append(vo)
                    v_joint.append(vj)
                    res += r
                gain = bic_gain(n_eff, v_own, v_joint,
                                int(np.count_nonzero(polys[a]))
                                + int(np.count_nonzero(polys[b])),
                                int(np.count_nonzero(joint)))
                cache[key] = (gain, self._mq(res), joint)
            return cache[key]

        next_id = max(polys) + 1
        while len(clusters) >= 2:
            ids = sorted(clusters)
            best = None
            for i, a in enumerate(ids):
                for b in ids[i + 1:]:
                    gain, mq, joint = candidate(a, b)
                    if gain >= 0 and mq <= self.th and (best is None or gain > best[0]):
                        best = (gain, mq, joint, a, b)
            if best is None:
                break
            gain, mq, joint, a, b = best
            self.merges_.append((len(clusters), gain, mq))
            clusters[next_id] = clusters.pop(a) + clusters.pop(b)
            polys[next_id] = joint
            next_id += 1
        return [polys[k] for k in sorted(clusters)]


def consolidate_result(result, Xn, y, groups, library, cfg, th: float):
    """:class:`PolynomialConsolidator` on one axis' ``(polyset, y_ref, FitInfo)``
    with the solver of ``cfg`` (a :class:`~pwmp.models.fit.fitting.FitConfig`); the
    FitInfo keeps n_m before (``n_models_fitted``) and, after a merge, the share of
    rows left unexplained as ``remaining``."""
    from dataclasses import replace

    from pwmp.models.fit.solvers import make_solver

    ps, y_ref, info = result
    if ps.n_models < 2:
        return result
    c = PolynomialConsolidator(library, make_solver(cfg.solver, **cfg.solver_params()),
                               th=th, q=cfg.q, max_terms=cfg.max_terms)
    c.fit(ps, Xn, y, groups, y_ref)
    info = replace(info, n_models_fitted=ps.n_models)
    if (c.merges_ or c.n_dropped_) and info.n_train:
        info = replace(info, remaining=int(round(c.remaining_share_ * info.n_train)))
    return c.polyset_, y_ref, info
