"""Feature libraries: term count of eq. (9), subset evaluation, manipulator base features."""

from __future__ import annotations

from math import comb

import numpy as np
import pytest
from numpy.testing import assert_allclose, assert_array_equal

from pwmp.models.core.errors import PwmpError
from pwmp.models.core.library import (
    FeatureLibrary,
    ManipulatorLibrary,
    MonomialLibrary,
    evaluate_monomials,
    exponent_table,
    make_library,
)


@pytest.mark.parametrize("n_x, d", [(1, 1), (1, 5), (2, 3), (3, 2), (5, 3), (6, 4),
                                    (12, 2), (12, 3), (7, 1)])
def test_exponent_table_length_is_eq9(n_x, d):
    table = exponent_table(n_x, d)
    assert table.shape == (comb(n_x + d, d), n_x)
    assert_array_equal(table[0], np.zeros(n_x))  # constant term first
    degrees = table.sum(axis=1)
    assert degrees.max() == d and (np.diff(degrees) >= 0).all()  # graded order
    assert (table >= 0).all()
    assert len({tuple(r) for r in table}) == table.shape[0]  # no duplicates


def test_exponent_table_small_case_by_hand():
    table = exponent_table(2, 2)
    assert {tuple(int(v) for v in r) for r in table} == {
        (0, 0), (1, 0), (0, 1), (2, 0), (1, 1), (0, 2)}


def test_monomials_by_hand():
    G = np.array([[2.0, 3.0], [-1.0, 0.5]])
    ex = np.array([[0, 0], [1, 0], [2, 1], [0, 3]])
    assert_allclose(evaluate_monomials(G, ex),
                    [[1.0, 2.0, 12.0, 27.0], [1.0, -1.0, 0.5, 0.125]])
    assert evaluate_monomials(G, np.zeros((0, 2), dtype=np.int8)).shape == (2, 0)


def _manipulator(kinds="RRPR", degree=2):
    n = len(kinds)
    return ManipulatorLibrary(axis_kinds=tuple(kinds), degree=degree,
                              friction_eps=0.05, q_scale=(2.0,) * n).fit(3 * n)


@pytest.mark.parametrize("make", [
    lambda: MonomialLibrary(degree=3).fit(6),
    lambda: MonomialLibrary(degree=2).fit(12),
    lambda: _manipulator("RRPR", 2),
    lambda: _manipulator("RP", 3),
])
def test_evaluate_terms_subset_equals_columns_of_full(make):
    lib = make()
    rng = np.random.default_rng(0)
    X = rng.uniform(-1.2, 1.2, (200, lib.n_features_in_))
    full = lib.evaluate(X)
    assert full.shape == (200, lib.n_terms)
    for _ in range(5):
        terms = np.sort(rng.choice(lib.n_terms, size=min(7, lib.n_terms),
                                   replace=False))
        assert_array_equal(lib.evaluate(X, terms), full[:, terms])
    # unsorted and repeated indices pick the same columns
    terms = np.array([lib.n_terms - 1, 0, 3, 3])
    assert_array_equal(lib.evaluate(X, terms), full[:, terms])
    assert lib.evaluate(X, np.array([], dtype=np.int64)).shape == (200, 0)


def test_monomial_library_columns_are_the_monomials():
    lib = MonomialLibrary(degree=3).fit(3)
    rng = np.random.default_rng(1)
    X = rng.uniform(-1, 1, (50, 3))
    full = lib.evaluate(X)
    for j, e in enumerate(lib.exponents_):
        assert_allclose(full[:, j], np.prod(X ** e, axis=1), rtol=1e-14)
    assert lib.n_terms == comb(3 + 3, 3)
    assert lib.term_names()[0] == "1"
    assert "q1^3" in lib.term_names() and "q1*qd1*qdd1" in lib.term_names()


def test_manipulator_base_features():
    lib = ManipulatorLibrary(axis_kinds=tuple("RRPR"), degree=2,
                             friction_eps=(0.05, 0.2), stribeck=True,
                             q_scale=(2.0, 2.0, 1.0, 2.0)).fit(12)
    names = lib.base_names_
    assert names[:15] == [
        "sin(q1)", "cos(q1)", "sin(q2)", "cos(q2)", "q3", "sin(q4)", "cos(q4)",
        "qd1", "qd2", "qd3", "qd4", "qdd1", "qdd2", "qdd3", "qdd4"]
    # friction dictionary: tanh(q̇_i/ε_k) per scale, then the Stribeck humps
    assert len(names) == 15 + 4 * 2 + 4 * 2
    rng = np.random.default_rng(2)
    X = rng.uniform(-1, 1, (30, 12))
    G = lib.base(X)
    assert G.shape == (30, len(lib.base_names_))
    col = {nm: G[:, j] for j, nm in enumerate(lib.base_names_)}
    for i in (1, 2, 4):  # rotary: angle recovered with q_scale = 2
        assert_allclose(col[f"sin(q{i})"], np.sin(2.0 * X[:, i - 1]))
        assert_allclose(col[f"cos(q{i})"], np.cos(2.0 * X[:, i - 1]))
    assert_array_equal(col["q3"], X[:, 2])  # prismatic: raw normalised q
    for i in range(1, 5):
        qd = X[:, 3 + i]
        assert_array_equal(col[f"qd{i}"], qd)
        assert_array_equal(col[f"qdd{i}"], X[:, 7 + i])
        assert_allclose(G[:, 14 + i], np.tanh(qd / 0.05))
        assert_allclose(G[:, 18 + i], np.tanh(qd / 0.2))
        assert_allclose(G[:, 22 + i], np.tanh(qd / 0.05) * np.exp(-(qd / 0.05) ** 2))
        assert_allclose(G[:, 26 + i], np.tanh(qd / 0.05) * np.exp(-(qd / 0.2) ** 2))


@pytest.mark.parametrize("kinds, degree, friction_degree",
                         [("RRPR", 2, 1), ("RRPR", 3, 1), ("RP", 3, 2), ("PP", 2, 2)])
def test_manipulator_term_rules(kinds, degree, friction_degree):
    """Exactly the cos² terms and the friction terms above friction_degree are gone."""
    n = len(kinds)
    lib = ManipulatorLibrary(axis_kinds=tuple(kinds), degree=degree,
                             friction_eps=(0.05, 0.2), friction_degree=friction_degree,
                             q_scale=(2.0,) * n).fit(3 * n)
    names = lib.base_names_
    cos_cols = [j for j, nm in enumerate(names) if nm.startswith("cos")]
    fric_cols = [j for j, nm in enumerate(names) if nm.startswith("tanh")]
    full = exponent_table(len(names), degree)
    kept = {tuple(int(v) for v in e) for e in lib.exponents_}
    want = {tuple(int(v) for v in e) for e in full
            if all(e[j] < 2 for j in cos_cols)
            and (sum(e[j] for j in fric_cols) == 0 or sum(e) <= friction_degree)}
    assert kept == want
    assert lib.n_terms < full.shape[0] or (not cos_cols and friction_degree >= degree)
    parts = [p for nm in lib.term_names() for p in nm.split("*")]
    assert not any(p.startswith("cos(") and "^" in p for p in parts)


@pytest.mark.parametrize("lib", [
    MonomialLibrary(degree=3).fit(6),
    ManipulatorLibrary(axis_kinds=("R", "P"), degree=2, friction_eps=0.1,
                       q_scale=(1.5, 0.25)).fit(6),
])
def test_library_dict_round_trip(lib):
    back = FeatureLibrary.from_dict(lib.to_dict())
    assert type(back) is type(lib)
    assert back.to_dict() == lib.to_dict()
    assert_array_equal(back.exponents_, lib.exponents_)
    assert back.base_names_ == lib.base_names_
    X = np.random.default_rng(3).uniform(-1, 1, (20, 6))
    assert_array_equal(back.evaluate(X), lib.evaluate(X))


def test_from_dict_unknown_kind():
    with pytest.raises(PwmpError, match="unknown feature library"):
        FeatureLibrary.from_dict({"kind": "fourier", "degree": 2, "n_features_in": 3})


def test_make_library():
    lib = make_library("monomial", degree=2, n_features=9)
    assert isinstance(lib, MonomialLibrary) and lib.n_terms == comb(11, 2)
    man = make_library("manipulator", degree=2, n_features=6, q_scale=(1.0, 1.0))
    assert man.axis_kinds == ("R", "R")  # all rotary by default
    with pytest.raises(PwmpError, match="unknown feature library"):
        make_library("chebyshev", degree=2, n_features=6)


@pytest.mark.parametrize("kw", [{"axis_kinds": ("R",)}, {"axis_kinds": ("R", "X")},
                                {"q_scale": None}, {"q_scale": (1.0,)}])
def test_manipulator_bad_configuration(kw):
    args = {"axis_kinds": ("R", "P"), "degree": 2, "q_scale": (1.0, 1.0)} | kw
    with pytest.raises(PwmpError):
        ManipulatorLibrary(**args).fit(6)


def test_degree_must_be_positive():
    with pytest.raises(PwmpError, match="degree"):
        MonomialLibrary(degree=0).fit(3)


@pytest.mark.parametrize("n_x", [1, 2, 4, 5])
def test_monomial_library_any_number_of_features(n_x):
    lib = MonomialLibrary(degree=2).fit(n_x)
    assert lib.n_terms == comb(n_x + 2, 2)
    X = np.random.default_rng(0).uniform(-1, 1, (5, n_x))
    assert_array_equal(lib.evaluate(X)[:, 0], np.ones(5))


def test_library_evaluate_before_fit_raises_not_fitted():
    from pwmp.models.core.errors import NotFittedError

    with pytest.raises(NotFittedError):
        MonomialLibrary(degree=2).evaluate(np.ones((2, 3)))
