"""Post-fit consolidation (pwmp.models.fit.consolidate): n_m follows the contexts."""

from __future__ import annotations

import numpy as np
import pytest

from pwmp.models.core.library import make_library
from pwmp.models.core.polyset import PolynomialSet
from pwmp.models.fit.consolidate import (PolynomialConsolidator, bic_gain,
                                         effective_rows)
from pwmp.models.fit.solvers import make_solver


def test_effective_rows_discount_correlated_residuals():
    rng = np.random.default_rng(0)
    white = rng.normal(size=20000)
    assert effective_rows([white]) == pytest.approx(20000, rel=0.05)
    ar = np.empty(20000)
    ar[0] = 0.0
    for i in range(1, ar.size):  # AR(1), rho 0.9: (1 - 0.9) / (1 + 0.9) of the rows
        ar[i] = 0.9 * ar[i - 1] + rng.normal()
    assert effective_rows([ar]) == pytest.approx(20000 * 0.1 / 1.9, rel=0.15)
    assert effective_rows([]) == 1.0


def test_bic_gain_favours_the_merge_only_when_the_joint_fit_costs_little():
    n = [200.0, 200.0]
    assert bic_gain(n, [1.0, 1.0], [1.02, 1.02], 40, 20) > 0    # same context
    assert bic_gain(n, [1.0, 1.0], [4.0, 4.0], 40, 20) < 0      # two contexts
    # a noisier cluster weighs the same as a quiet one: only the ratios count
    assert bic_gain(n, [1.0, 100.0], [1.02, 102.0], 40, 20) == pytest.approx(
        bic_gain(n, [1.0, 1.0], [1.02, 1.02], 40, 20))


def _planted(rng, n_groups=6, rows=600):
    """Groups 0-2 in context A, 3-5 in context B (another coefficient of x1), the two
    with unequal noise; one least-squares polynomial per group, as a fit that
    memorised its pieces would give."""
    lib = make_library("monomial", degree=2, n_features=2)
    X = rng.uniform(-1, 1, size=(n_groups * rows, 2))
    groups = np.repeat(np.arange(n_groups), rows)
    ctx_b = groups >= n_groups // 2
    y = 1.0 + np.where(ctx_b, 2.0, 1.0) * X[:, 0] + 0.5 * X[:, 1] ** 2
    y = y + rng.normal(size=y.size) * np.where(ctx_b, 0.02, 0.005)
    Phi = lib.evaluate(X)
    terms, coefs = [], []
    for g in range(n_groups):
        c, *_ = np.linalg.lstsq(Phi[groups == g], y[groups == g], rcond=None)
        terms.append(np.arange(lib.n_terms))
        coefs.append(c)
    return lib, X, y, groups, PolynomialSet(lib, terms, coefs)


def test_near_duplicates_merge_to_one_polynomial_per_context():
    lib, X, y, groups, ps = _planted(np.random.default_rng(1))
    c = PolynomialConsolidator(lib, make_solver("omp", max_terms=6), th=0.3,
                               rows_per_segment=300).fit(ps, X, y, groups,
                                                         float(np.median(np.abs(y))))
    assert ps.n_models == 6 and c.polyset_.n_models == 2
    assert len(c.merges_) + c.n_dropped_ == 4 and all(g >= 0 for _, g, _ in c.merges_)
    e = np.abs(y[:, None] - c.polyset_.predict_all(X))
    # each context is explained by one polynomial, to its noise level
    own = [np.percentile(e[groups < 3].min(axis=1), 95),
           np.percentile(e[groups >= 3].min(axis=1), 95)]
    assert own[0] < 0.02 and own[1] < 0.08
    assert c.remaining_share_ == 0.0


def test_distinct_contexts_are_not_merged_even_at_a_large_th():
    lib, X, y, groups, ps = _planted(np.random.default_rng(2), n_groups=2)
    c = PolynomialConsolidator(lib, make_solver("omp", max_terms=6), th=10.0).fit(
        ps, X, y, groups, float(np.median(np.abs(y))))
    assert c.polyset_.n_models == 2 and c.merges_ == []


def test_a_single_polynomial_is_left_as_it_is():
    lib, X, y, groups, ps = _planted(np.random.default_rng(3), n_groups=1)
    c = PolynomialConsolidator(lib, make_solver("omp")).fit(ps, X, y, groups, 1.0)
    assert c.polyset_.n_models == 1 and c.merges_ == []
    np.testing.assert_allclose(c.polyset_.predict_all(X), ps.predict_all(X))
