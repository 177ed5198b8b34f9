"""Sparse solvers S of eq. (16): Definition 1 (eq. 17), registry, standardisation."""

from __future__ import annotations

import numpy as np
import pytest
from numpy.testing import assert_allclose, assert_array_equal

from pwmp.models.core.errors import PwmpError
from pwmp.models.core.library import MonomialLibrary
from pwmp.models.fit.solvers import (
    SOLVERS,
    LassoLarsCVSolver,
    LassoLarsICSolver,
    OMPSolver,
    SparseSolver,
    make_solver,
)

N_VARS, DEGREE, N_ROWS = 12, 3, 600


@pytest.fixture(scope="module")
def library():
    return MonomialLibrary(degree=DEGREE).fit(N_VARS)


@pytest.fixture(scope="module")
def phi(library):
    X = np.random.default_rng(12345).uniform(-1.0, 1.0, (N_ROWS, N_VARS))
    Phi = library.evaluate(X)
    assert Phi.shape == (N_ROWS, 455) and N_ROWS > Phi.shape[1]  # n_l > n_c of Def. 1
    return Phi


def _sparse_coefficients(n_terms, seed):
    """5–8 non-zero coefficients, the constant term (column 0) among them."""
    rng = np.random.default_rng(seed)
    k = int(rng.integers(5, 9))
    support = np.sort(np.r_[0, rng.choice(np.arange(1, n_terms), k - 1, replace=False)])
    c = np.zeros(n_terms)
    c[support] = rng.uniform(0.5, 2.0, k) * rng.choice([-1.0, 1.0], k)
    return c, support


@pytest.mark.parametrize("name", ["omp", "lassolarsic"])
@pytest.mark.parametrize("seed", range(6))
@pytest.mark.parametrize("tol", [None, 1e-9])
def test_definition_1_perfect_recovery(phi, name, seed, tol):
    """c = S(Φ, Φ c) for exact sparse polynomial data (eq. 17)."""
    c, support = _sparse_coefficients(phi.shape[1], seed)
    got = make_solver(name).solve(phi, phi @ c, tol=tol)
    assert got.shape == c.shape
    assert_array_equal(np.flatnonzero(got), support)
    assert_allclose(got, c, rtol=0, atol=1e-8)


@pytest.mark.parametrize("name", ["omp", "lassolarsic"])
def test_recovery_with_the_library_terms_in_another_order(phi, name):
    # The constant need not be column 0: it is found wherever it is.
    c, support = _sparse_coefficients(phi.shape[1], 99)
    perm = np.random.default_rng(0).permutation(phi.shape[1])
    got = make_solver(name).solve(phi[:, perm], phi[:, perm] @ c[perm])
    assert_allclose(got, c[perm], rtol=0, atol=1e-8)
    assert_array_equal(np.sort(perm[np.flatnonzero(got)]), support)


def test_omp_stops_at_the_tolerance(phi):
    # With a loose tolerance OMP keeps only the terms needed to reach it.
    c, support = _sparse_coefficients(phi.shape[1], 3)
    y = phi @ c
    loose = OMPSolver(tol_factor=1.0).solve(phi, y, tol=0.5 * np.std(y))
    assert 0 < np.count_nonzero(loose) < support.size
    assert np.sqrt(np.mean((phi @ loose - y) ** 2)) <= 0.5 * np.std(y) * (1 + 1e-9)


def test_omp_max_terms_caps_the_support(phi):
    c, _ = _sparse_coefficients(phi.shape[1], 4)
    got = OMPSolver(max_terms=3).solve(phi, phi @ c)
    # max_terms terms in standardised space, plus the constant holding the means
    assert np.count_nonzero(got[1:]) <= 3


def test_lassolarscv_fits_exact_data_closely():
    lib = MonomialLibrary(degree=2).fit(3)
    X = np.random.default_rng(1).uniform(-1, 1, (300, 3))
    Phi = lib.evaluate(X)
    c = np.zeros(lib.n_terms)
    c[[0, 1, 5]] = [1.0, -2.0, 0.7]
    y = Phi @ c
    got = LassoLarsCVSolver(cv=3, debias=True).solve(Phi, y)
    assert np.max(np.abs(Phi @ got - y)) < 1e-6


# --------------------------------------------------------------------- registry

def test_registry_names_and_classes():
    assert set(SOLVERS) == {"omp", "lassolarscv", "lassolarsic"}
    for name, cls in SOLVERS.items():
        solver = make_solver(name)
        assert isinstance(solver, cls) and isinstance(solver, SparseSolver)
        assert solver.name == name
    s = make_solver("omp", max_terms=7)
    assert s.get_params() == {"max_terms": 7, "tol_factor": s.tol_factor}
    assert "max_terms=7" in repr(s)
    assert isinstance(make_solver("lassolarsic", max_terms=5), LassoLarsICSolver)


def test_registry_unknown_name():
    with pytest.raises(PwmpError, match="unknown solver 'sclars'") as info:
        make_solver("sclars")
    for name in SOLVERS:
        assert name in str(info.value)


def test_shape_mismatch_raises():
    with pytest.raises(PwmpError, match="solver got"):
        OMPSolver().solve(np.ones((10, 3)), np.ones(9))
    with pytest.raises(PwmpError):
        OMPSolver().solve(np.ones(10), np.ones(10))


# --------------------------------------------------------------- standardisation

@pytest.mark.parametrize("name", sorted(SOLVERS))
def test_library_without_varying_columns(name):
    # Only the constant monomial: the intercept goes to it, nothing breaks.
    y = 3.0 + 0.01 * np.random.default_rng(2).standard_normal(50)
    got = make_solver(name).solve(np.full((50, 1), 2.0), y)
    assert_allclose(got, [np.mean(y) / 2.0], rtol=1e-12)
    # several constant columns: the first holds the intercept
    got = make_solver(name).solve(np.ones((50, 3)), y)
    assert_allclose(got, [np.mean(y), 0.0, 0.0], rtol=1e-12)


@pytest.mark.parametrize("name", sorted(SOLVERS))
def test_constant_target_goes_to_the_constant(name):
    lib = MonomialLibrary(degree=2).fit(3)
    Phi = lib.evaluate(np.random.default_rng(3).uniform(-1, 1, (80, 3)))
    got = make_solver(name).solve(Phi, np.full(80, -1.5))
    want = np.zeros(lib.n_terms)
    want[0] = -1.5
    assert_allclose(got, want, atol=1e-12)


def test_zero_columns_are_ignored_and_an_intercept_needs_a_constant():
    rng = np.random.default_rng(4)
    x = rng.uniform(-1, 1, 40)
    Phi = np.column_stack([np.ones(40), np.zeros(40), x])
    got = OMPSolver().solve(Phi, 2.0 + 3.0 * x)
    assert_allclose(got, [2.0, 0.0, 3.0], atol=1e-12)
    # without a constant column a non-zero mean cannot be represented
    with pytest.raises(PwmpError, match="constant term"):
        OMPSolver().solve(np.column_stack([np.zeros(40), x]), 2.0 + 3.0 * x)


def test_gram_stats_of_blocks_combine_to_the_stats_of_their_rows():
    from pwmp.models.fit.solvers import GramStats

    rng = np.random.default_rng(3)
    Phi = np.column_stack([np.ones(900), rng.normal(5.0, 0.01, 900),
                           rng.normal(size=(900, 6))])
    y = Phi @ rng.normal(size=8) + 0.1 * rng.normal(size=900)
    whole = GramStats.of(Phi, y)
    parts = GramStats.combine(GramStats.of(Phi[b], y[b])
                              for b in np.array_split(np.arange(900), [100, 130, 600]))
    assert parts.n == whole.n and parts.const_col == whole.const_col == 0
    for name in ("mean", "G", "b"):
        np.testing.assert_allclose(getattr(parts, name), getattr(whole, name),
                                   rtol=1e-10, atol=1e-9)
    assert parts.yy == pytest.approx(whole.yy, rel=1e-12)


def test_omp_on_the_gram_matrix_equals_omp_on_the_rows():
    from pwmp.models.fit.solvers import GramStats

    rng = np.random.default_rng(4)
    Phi = np.column_stack([np.ones(600), rng.normal(size=(600, 30))])
    beta = np.zeros(31)
    beta[[0, 3, 7, 19]] = [1.0, 2.0, -1.5, 0.7]
    y = Phi @ beta + 0.01 * rng.normal(size=600)
    solver = OMPSolver(max_terms=8)
    rows = solver.solve(Phi, y, tol=0.01)
    gram = solver.solve_gram(GramStats.of(Phi, y), tol=0.01)
    np.testing.assert_array_equal(np.flatnonzero(rows), np.flatnonzero(gram))
    np.testing.assert_allclose(gram, rows, rtol=1e-8, atol=1e-10)
    # exact data (Definition 1) from the statistics alone
    exact = solver.solve_gram(GramStats.of(Phi, Phi @ beta), tol=1e-9)
    np.testing.assert_allclose(exact, beta, atol=1e-9)


def test_solvers_without_a_gram_path_say_so():
    from pwmp.models.fit.solvers import GramStats, LassoLarsICSolver

    stats = GramStats.of(np.ones((3, 1)), np.ones(3))
    assert not LassoLarsICSolver().supports_gram
    with pytest.raises(PwmpError, match="needs the rows"):
        LassoLarsICSolver().solve_gram(stats)


def test_gram_stats_of_a_residual_target():
    from pwmp.models.fit.solvers import GramStats

    rng = np.random.default_rng(5)
    Phi = np.column_stack([np.ones(300), rng.normal(size=(300, 4))])
    y, c = rng.normal(size=300), rng.normal(size=5)
    got, want = GramStats.of(Phi, y).residual(c), GramStats.of(Phi, y - Phi @ c)
    np.testing.assert_allclose(got.b, want.b, atol=1e-9)
    assert got.y_mean == pytest.approx(want.y_mean, abs=1e-12)
    assert got.yy == pytest.approx(want.yy, rel=1e-10)
