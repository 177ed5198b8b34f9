"""Algorithm 1 on planted piece-wise polynomial data; eq. (22); the ρ schedule."""

from __future__ import annotations

import math

import numpy as np
import pytest
from numpy.testing import assert_array_equal

from pwmp.models.fit.algorithm import (
    DOMAIN_MARGIN,
    MODES,
    PiecewisePolynomialFitter,
    accept,
    cube_radius,
)
from pwmp.models.core.errors import PwmpError
from pwmp.models.core.library import MonomialLibrary
from pwmp.models.fit.solvers import OMPSolver

SIGMA = 0.01  # noise standard deviation of the planted data
TH = 0.03     # ≈ 3σ / median|y|: removal keeps noise-level samples only
N_MIN = 400


def _truth(X):
    """Two regions (x1 < 0, x1 ≥ 0), a different sparse quadratic in each."""
    a = 2.0 + 1.5 * X[:, 1] - 1.0 * X[:, 2] ** 2 + 0.8 * X[:, 0] * X[:, 1]
    b = -1.0 + 2.0 * X[:, 0] ** 2 + 1.2 * X[:, 2] - 0.9 * X[:, 1] * X[:, 2]
    region = X[:, 0] >= 0
    return np.where(region, b, a), region


def _data(n, seed):
    rng = np.random.default_rng(seed)
    X = rng.uniform(-1.0, 1.0, (n, 3))
    y, region = _truth(X)
    return X, y + SIGMA * rng.standard_normal(n), region


@pytest.fixture(scope="module")
def library():
    return MonomialLibrary(degree=2).fit(3)


@pytest.fixture(scope="module")
def train():
    return _data(4000, 0)[:2]


@pytest.fixture(scope="module")
def test_set():
    return _data(2000, 1)


#: the paper's hypercube neighbourhood (eq. 20) on these trajectory-free data, with the
#: growth settings these tests were written for (the defaults are `pwmp fit`'s)
CUBE = {"neighbourhood": "cube", "n_grow": 8, "n_refine": 0, "max_fit_rows": 3000,
        "domain_margin": DOMAIN_MARGIN}


def _fitter(library, mode, random_state=0, **kw):
    args = CUBE | {"th": TH, "n_min": N_MIN, "mode": mode, "random_state": random_state,
                   "max_iter": 300} | kw
    return PiecewisePolynomialFitter(library, OMPSolver(tol_factor=0.05), **args)


@pytest.fixture(scope="module")
def fits(library, train):
    X, y = train
    return {(mode, rs): _fitter(library, mode, rs).fit(X, y)
            for mode in MODES for rs in (0, 1, 2)}


@pytest.mark.parametrize("mode", MODES)
@pytest.mark.parametrize("rs", [0, 1, 2])
def test_held_out_residual_at_noise_level_in_both_regions(fits, test_set, mode, rs):
    Xt, yt, region = test_set
    f = fits[(mode, rs)]
    ps = f.polyset_
    assert 2 <= ps.n_models <= 6
    e = ps.residual(Xt, yt)
    P = ps.predict_all(Xt)
    for part in (~region, region):
        assert np.isfinite(e[part]).mean() > 0.99
        # 95th percentile of |N(0, σ)| is 1.96σ
        assert np.nanpercentile(e[part], 95) <= 3.0 * SIGMA
        # and one polynomial alone explains the region to noise level
        rms = [np.sqrt(np.nanmean((yt[part] - P[part, k]) ** 2))
               for k in range(ps.n_models)]
        assert min(rms) <= 1.5 * SIGMA


def test_a_wrong_model_is_not_at_noise_level(library, test_set):
    # The check above can fail: one polynomial for both regions is far off.
    Xt, yt, _region = test_set
    f = _fitter(library, "literal", 0)
    X, y, _ = _data(4000, 0)
    one = f.solver.solve(library.evaluate(X), y)
    e = np.abs(yt - library.evaluate(Xt) @ one)
    assert np.percentile(e, 95) > 10 * SIGMA


@pytest.mark.parametrize("rs", [0, 1, 2])
def test_grown_uses_no_more_polynomials_than_literal(fits, rs):
    grown, literal = fits[("grown", rs)], fits[("literal", rs)]
    assert grown.polyset_.n_models <= literal.polyset_.n_models
    assert grown.polyset_.domains is not None and literal.polyset_.domains is None


def _same_polys(a, b):
    if a.n_models != b.n_models:
        return False
    return all(np.array_equal(ta, tb) and np.array_equal(ca, cb)
               for ta, tb, ca, cb in zip(a.terms, b.terms, a.coefs, b.coefs))


@pytest.mark.parametrize("mode", MODES)
def test_same_random_state_same_polynomials(library, train, fits, mode):
    X, y = train
    again = _fitter(library, mode, 1).fit(X, y)
    first = fits[(mode, 1)]
    assert again.polyset_.n_models == first.polyset_.n_models
    for ta, tb, ca, cb in zip(again.polyset_.terms, first.polyset_.terms,
                              again.polyset_.coefs, first.polyset_.coefs):
        assert_array_equal(ta, tb)
        assert_array_equal(ca, cb)
    if mode == "grown":
        assert_array_equal(again.polyset_.domains, first.polyset_.domains)
    assert again.history_ == first.history_


@pytest.mark.parametrize("mode", MODES)
def test_different_random_state_may_differ(fits, mode):
    polys = [fits[(mode, rs)].polyset_ for rs in (0, 1, 2)]
    assert not (_same_polys(polys[0], polys[1]) and _same_polys(polys[1], polys[2]))


@pytest.mark.parametrize("mode", MODES)
@pytest.mark.parametrize("rs", [0, 1, 2])
def test_history_is_monotone(fits, train, mode, rs):
    f = fits[(mode, rs)]
    h = f.history_
    assert len(h) == f.n_iter_ >= 1
    assert [r["iteration"] for r in h] == list(range(1, len(h) + 1))
    pct = np.array([r["remaining_pct"] for r in h])
    models = np.array([r["n_models"] for r in h])
    assert (np.diff(pct) <= 0).all() and (np.diff(models) >= 0).all()
    accepted = np.array([r["accepted"] for r in h])
    assert_array_equal(np.diff(np.r_[0, models]), accepted.astype(int))
    assert models[-1] == f.polyset_.n_models
    assert h[-1]["n_coeffs"] == sum(t.size for t in f.polyset_.terms)
    assert pct[-1] == pytest.approx(100.0 * f.remaining_ / train[1].size)
    assert all(info["cube"] >= N_MIN for info in f.polys_info_)


def test_progress_receives_the_history(library, train):
    seen = []
    X, y = train
    f = _fitter(library, "grown", 0, progress=seen.append).fit(X, y)
    assert seen == f.history_


def test_max_iter_and_max_failures_bound_the_loop(library, train):
    X, y = train
    assert _fitter(library, "literal", 0, max_iter=1).fit(X, y).n_iter_ == 1
    # a threshold no polynomial can meet: every iteration is rejected
    f = _fitter(library, "grown", 0, th=1e-6, max_failures=4).fit(X, y)
    assert f.n_iter_ == 4 and f.polyset_.n_models == 0
    assert not any(r["accepted"] for r in f.history_)


# ------------------------------------------------------------------ bad inputs

def _bad(library, X, y, **kw):
    with pytest.raises(PwmpError) as info:
        _fitter(library, kw.pop("mode", "grown"), **kw).fit(X, y)
    return str(info.value)


def test_bad_inputs_raise(library, train):
    X, y = train
    Xnan = X.copy()
    Xnan[10, 1] = np.nan
    assert "finite" in _bad(library, Xnan, y)
    ynan = y.copy()
    ynan[3] = np.inf
    assert "finite" in _bad(library, X, ynan)
    assert "match" in _bad(library, X, y[:-1])
    assert "features" in _bad(library, X[:, :2], y)
    assert "N_min" in _bad(library, X[:N_MIN], y[:N_MIN])
    assert "mode" in _bad(library, X, y, mode="greedy")
    assert "th > 0" in _bad(library, X, y, th=0.0)
    assert _bad(library, X, y, growth=1.0)
    assert _bad(library, X, y, n_min=1)
    assert "zero" in _bad(library, X, np.zeros_like(y))


# ------------------------------------------------------------------- eq. (22)

def test_accept_is_eq22():
    e = np.arange(1, 101) / 100.0 * np.where(np.arange(100) % 2, -1.0, 1.0)
    p95 = np.percentile(np.abs(e), 95)  # 0.9505, the sign does not matter
    assert p95 == pytest.approx(0.9505)
    assert accept(e, 1.0, th=p95)          # ≤ is inclusive
    assert not accept(e, 1.0, th=p95 * (1 - 1e-9))
    assert accept(e, 2.0, th=p95 / 2)      # normalised by median |y|
    assert not accept(e, 0.5, th=p95)
    assert accept(e, 1.0, th=0.505, q=50) and not accept(e, 1.0, th=0.5, q=50)
    assert not accept(np.empty(0), 1.0, th=10.0)


# ---------------------------------------------------------------- ρ schedule

@pytest.mark.parametrize("rho0", [0.02, 0.1])
def test_cube_radius_follows_the_geometric_schedule(rho0):
    assert cube_radius(0.0, rho0, 1.2) == rho0
    assert cube_radius(rho0, rho0, 1.2) == rho0
    for k in range(1, 30):
        level = rho0 * 1.2 ** k
        assert cube_radius(level, rho0, 1.2) == pytest.approx(level, rel=1e-12)
        assert cube_radius(level * (1 + 1e-6), rho0, 1.2) == pytest.approx(
            level * 1.2, rel=1e-12)
        assert cube_radius(level / 1.2 * (1 + 1e-6), rho0, 1.2) == pytest.approx(
            level, rel=1e-12)
    for dist in np.random.default_rng(0).uniform(0, 50 * rho0, 200):
        rho = cube_radius(float(dist), rho0, 1.2)
        k = math.log(rho / rho0) / math.log(1.2)
        assert abs(k - round(k)) < 1e-9 and round(k) >= 0  # ρ0·1.2^k, integer k ≥ 0
        assert rho >= dist * (1 - 1e-12) and (rho == rho0 or rho / 1.2 < dist)


def test_cube_radius_other_growth():
    assert cube_radius(0.5, 0.1, 2.0) == pytest.approx(0.8)
    assert cube_radius(0.4, 0.1, 2.0) == pytest.approx(0.4)


def _params(fitter) -> dict:
    return {k: v for k, v in vars(fitter).items() if k not in ("library", "solver")}


def test_pwmp_fit_defaults_are_the_fitters_defaults(library):
    """One source of defaults: FitConfig reads the fitters' signatures, so `pwmp fit`
    without options builds the fitter the class gives with its own defaults."""
    from pwmp.models.fit.fitting import FitConfig, make_fitter
    from pwmp.models.fit.merging import SegmentMergingFitter

    for mode in MODES:
        cli = make_fitter(FitConfig(mode=mode), library, axis=1)
        own = PiecewisePolynomialFitter(library, cli.solver, mode=mode,
                                        random_state=cli.random_state)
        assert _params(cli) == _params(own)
        # the values that won (they were FitConfig's, hence `pwmp fit`'s, already)
        assert (cli.n_grow, cli.neighbourhood, cli.n_refine) == (5, "window", 1)
    cli = make_fitter(FitConfig(), library, axis=1)
    own = SegmentMergingFitter(library, cli.solver, random_state=cli.random_state)
    # the memory budget too: FitConfig.gram_gib is the fitter's gram_bytes in GiB
    assert _params(cli) == _params(own)
    assert FitConfig().gram_gib * 2 ** 30 == own.gram_bytes


def test_modelling_notes_quote_these_defaults():
    """docs/modelling.md section 5 quotes the defaults that won: read them back."""
    import re
    from pathlib import Path

    from pwmp.models.fit.algorithm import DOMAIN_MARGIN as margin

    text = (Path(__file__).resolve().parents[1] / "docs" / "modelling.md").read_text()
    text = re.sub(r"\s+", " ", text)
    found = re.search(r"n_grow (\d+), `neighbourhood=\"(\w+)\"` of (\d+) samples, "
                      r"n_refine (\d+), (\d[\d ]*) fit rows", text)
    assert found, "docs/modelling.md no longer quotes the fitter's defaults"
    own = PiecewisePolynomialFitter(None, None)
    assert (int(found[1]), found[2], int(found[3]), int(found[4]),
            int(found[5].replace(" ", ""))) == (
        own.n_grow, own.neighbourhood, own.n_seed, own.n_refine, own.max_fit_rows)
    assert own.domain_margin is None and f"`DOMAIN_MARGIN` = {margin}" in text
