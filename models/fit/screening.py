"""Screening of the library before the segment fits: the candidate terms of all axes.

The manipulator library of degree 3 has 933 terms for 4 axes, 2823 for 6 and 4348 for
7; a polynomial uses ≤ 60 of them (the OMP cap). Every segment's Gram matrix and every
OMP step of the merged fit costs p² resp. p per candidate term, so the fit of a
7-axis arm over the whole library is dominated by terms no polynomial ever takes.

:func:`screen_terms` runs one OMP path per axis (eq. 16 with the solver's
standardisation) on a row subsample of the pooled training data, ``per_target`` terms
each, and returns the union over axes plus the constant term. The segment fits then
choose among those columns only; the polynomials still store indices into the whole
library, so model files and the agent do not change. A payload changes the
coefficients of the rigid-body terms (mass, first and second moments enter linearly),
not which terms there are, so the pooled rows select the terms of every context; a
path of ``per_target`` terms (several times the cap of one polynomial) also takes the
terms that only some contexts need. Cost: one evaluation of the library on
``n_rows`` rows and ``per_target / per_step`` passes over that matrix
(:func:`~pwmp.models.fit.solvers.omp_supports`), O(n_rows · p · T · per_target)
operations for T axes, independent of the number of training rows.
"""

from __future__ import annotations

import numpy as np

from pwmp.models.core.library import FeatureLibrary
from pwmp.models.fit.solvers import _constant_column, _live, omp_supports


def subsample_rows(segments: list[np.ndarray], n_rows: int, rng) -> np.ndarray:
    """About ``n_rows`` row indices drawn evenly over ``segments`` (sorted)."""
    per = max(1, int(np.ceil(n_rows / max(1, len(segments)))))
    out = [rows if rows.size <= per else rng.choice(rows, per, replace=False)
           for rows in segments]
    return np.sort(np.concatenate(out))


def screen_terms(library: FeatureLibrary, Xn: np.ndarray, Y: np.ndarray,
                 per_target: int, per_step: int = 10) -> np.ndarray:
    """Sorted library indices of the screened terms for the targets ``Y`` (n, T).

    One greedy path of ``per_target`` terms per target on the standardised library of
    the rows ``Xn`` (all of them: subsample first, :func:`subsample_rows`), adding
    ``per_step`` terms per step (:func:`~pwmp.models.fit.solvers.omp_supports`); the
    union over targets, with the constant term (it holds the intercept of every fit).
    """
    Y = np.asarray(Y, dtype=float).reshape(Xn.shape[0], -1)
    Phi = library.evaluate(Xn)
    const = _constant_column(Phi)
    mean = Phi.mean(axis=0)
    std = Phi.std(axis=0)
    live = np.flatnonzero(_live(mean, std))
    Z = Phi[:, live]
    del Phi
    Z -= mean[live]
    Z /= std[live]
    keep = {int(live[j]) for s in omp_supports(Z, Y - Y.mean(axis=0), per_target,
                                                      per_step)
            for j in s}
    if const is not None:
        keep.add(const)
    return np.asarray(sorted(keep), dtype=np.int64)
