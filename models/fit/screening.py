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


def subsample_rows(segments: list[np.ndarray], n_rows: int, rng):
    """About ``n_rows`` row indices drawn evenly over ``segments``: (rows, the index of
    each row's segment), in segment order."""
    per = max(1, int(np.ceil(n_rows / max(1, len(segments)))))
    out = [np.sort(rows if rows.size <= per else rng.choice(rows, per, replace=False))
           for rows in segments]
    return (np.concatenate(out),
            np.repeat(np.arange(len(out)), [r.size for r in out]))


#: most terms a screening keeps: the pooled paths' terms, then the pieces' terms taken by
#: the most paths (64 pieces × 1 000² × 8 B = 512 MB of Gram matrices)
MAX_SCREENED = 1000


def _paths(Phi: np.ndarray, Y: np.ndarray, n_terms: int, per_step: int) -> list[int]:
    """Library columns on the greedy paths of every target over the rows (Phi, Y), one
    entry per path that takes the column."""
    mean = Phi.mean(axis=0)
    std = Phi.std(axis=0)
    live = np.flatnonzero(_live(mean, std))
    Z = Phi[:, live]
    Z -= mean[live]
    Z /= std[live]
    return [int(live[j]) for s in omp_supports(Z, Y - Y.mean(axis=0), n_terms, per_step)
            for j in s]


def screen_terms(library: FeatureLibrary, Xn: np.ndarray, Y: np.ndarray,
                 per_target: int, per_step: int = 10, groups: np.ndarray | None = None,
                 per_group: int = 40) -> np.ndarray:
    """Sorted library indices of the screened terms for the targets ``Y`` (n, T).

    One greedy path of ``per_target`` terms per target on the standardised library of
    the rows ``Xn`` (all of them: subsample first, :func:`subsample_rows`), adding
    ``per_step`` terms per step (:func:`~pwmp.models.fit.solvers.omp_supports`); with
    ``groups`` (a piece id per row) also one path of ``per_group`` terms per target on
    the rows of each piece alone (one hidden context: the terms its own fit would
    take); the union, with the constant term (it holds the intercept of every fit), of
    at most :data:`MAX_SCREENED` terms: the pooled paths' terms first, then those of the
    pieces' paths by the number of paths that took them (ties: lower index first).
    """
    Y = np.asarray(Y, dtype=float).reshape(Xn.shape[0], -1)
    Phi = library.evaluate(Xn)
    const = _constant_column(Phi)
    keep = set(_paths(Phi, Y, per_target, per_step))
    if const is not None:
        keep.add(const)
    votes = np.zeros(Phi.shape[1], dtype=np.int64)
    if groups is not None and per_group > 0:
        for g in np.unique(groups):
            rows = np.flatnonzero(groups == g)
            if rows.size > 2:
                np.add.at(votes, _paths(Phi[rows], Y[rows],
                                        min(per_group, rows.size - 2), per_step), 1)
    votes[list(keep)] = 0
    extra = [int(j) for j in np.argsort(-votes, kind="stable") if votes[j] > 0]
    keep.update(extra[:max(0, MAX_SCREENED - len(keep))])
    return np.asarray(sorted(keep), dtype=np.int64)
