"""Segment merging (mode "merged"): planted hidden contexts are recovered as clusters."""

from __future__ import annotations

import numpy as np
import pytest
from numpy.testing import assert_allclose, assert_array_equal

from pwmp.models.core.errors import PwmpError
from pwmp.models.core.library import MonomialLibrary
from pwmp.models.fit.merging import SegmentMergingFitter, segments_of
from pwmp.models.fit.solvers import OMPSolver

SIGMA = 0.01


def _context_poly(X, c):
    """The same x gives another y in each hidden context c (as a payload does)."""
    return (1.0 + 0.5 * c) * X[:, 0] * X[:, 1] + 0.8 * c * X[:, 2] - 0.3 * X[:, 1] ** 2 + 2.0


def _data(n_traj, rows, seed, contexts=(0, 1, 2), noise=SIGMA):
    rng = np.random.default_rng(seed)
    X = rng.uniform(-1, 1, (n_traj * rows, 3))
    groups = np.repeat(np.arange(n_traj), rows)
    ctx = np.asarray(contexts)[np.arange(n_traj) % len(contexts)]
    y = _context_poly(X, ctx[groups]) + noise * rng.standard_normal(X.shape[0])
    return X, y, groups, ctx


@pytest.fixture(scope="module")
def library():
    return MonomialLibrary(degree=2).fit(3)


def _fitter(library, **kw):
    args = {"th": 0.05, "fit_rows": 600, "check_rows": 300,
            "random_state": 0} | kw
    return SegmentMergingFitter(library, OMPSolver(max_terms=10), **args)


@pytest.fixture(scope="module")
def planted(library):
    X, y, groups, ctx = _data(9, 900, 0)
    return _fitter(library).fit(X, y, groups), (X, y, groups, ctx)


def test_one_polynomial_per_hidden_context(planted):
    f, (X, y, groups, ctx) = planted
    assert f.polyset_.n_models == 3
    assert sorted(i["segments"] for i in f.polys_info_) == [3, 3, 3]
    # each polynomial is the best one on exactly the trajectories of one context
    err = f.polyset_.candidate_errors(X, y)
    best = np.array([np.argmin(err[groups == g].mean(axis=0)) for g in range(9)])
    for c in range(3):
        assert np.unique(best[ctx == c]).size == 1
    assert np.unique(best).size == 3
    assert f.remaining_ < 0.05 * y.size
    assert [h["n_models"] for h in f.history_][-1] == 3
    assert f.history_[0]["n_models"] == 9  # every trajectory alone fits, then merges


def test_exact_context_polynomials_are_recovered(library):
    """Definition 1 per cluster: noiseless data give back each context's coefficients."""
    X, y, groups, _ = _data(6, 600, 1, contexts=(0, 2), noise=0.0)
    f = _fitter(library).fit(X, y, groups)
    assert f.polyset_.n_models == 2
    probe = np.random.default_rng(7).uniform(-1, 1, (50, 3))
    pred = f.polyset_.predict_all(probe)                  # (50, 2)
    truth = np.stack([_context_poly(probe, c) for c in (0, 2)], axis=1)
    gap = np.abs(pred[:, :, None] - truth[:, None, :]).max(axis=0)  # poly × context
    match = gap.argmin(axis=1)
    assert sorted(match) == [0, 1]
    assert_allclose(gap[[0, 1], match], 0.0, atol=1e-8)


def test_a_merge_that_mixes_contexts_is_refused_even_below_th(library):
    X, y, groups, _ = _data(6, 900, 2, contexts=(0, 1))
    loose = _fitter(library, th=10.0).fit(X, y, groups)          # ratio rule only
    assert loose.polyset_.n_models == 2
    anything = _fitter(library, th=10.0, merge_ratio=1e9).fit(X, y, groups)
    assert anything.polyset_.n_models == 1                        # th alone: one


def test_same_seed_same_model_other_seed_may_differ(library):
    X, y, groups, _ = _data(6, 700, 3)
    a = _fitter(library, random_state=5).fit(X, y, groups).polyset_
    b = _fitter(library, random_state=5).fit(X, y, groups).polyset_
    assert a.n_models == b.n_models
    for ta, tb, ca, cb in zip(a.terms, b.terms, a.coefs, b.coefs):
        assert_array_equal(ta, tb)
        assert_array_equal(ca, cb)


def test_unexplainable_segment_is_left_out(library):
    X, y, groups, _ = _data(6, 700, 4, contexts=(0,))
    rng = np.random.default_rng(9)
    y[groups == 5] = rng.standard_normal(700)  # noise: no polynomial fits it
    f = _fitter(library).fit(X, y, groups)
    assert f.polyset_.n_models == 1
    assert f.polys_info_[0]["segments"] == 5
    assert f.best_rejected_m95_ > 0.05
    assert f.remaining_ >= 600


def test_segments_cut_long_trajectories():
    groups = np.array([0] * 10 + [1] * 3 + [0] * 5)
    segs = segments_of(groups, 18, segment_rows=6)
    assert [s.size for s in segs] == [5, 5, 5, 3]
    assert_array_equal(np.sort(np.concatenate(segs)), np.arange(18))
    assert [s.size for s in segments_of(None, 13, 6)] == [5, 4, 4]
    with pytest.raises(PwmpError):
        segments_of(np.zeros(3), 4, 6)


def test_bad_input_is_refused(library):
    X, y, groups, _ = _data(3, 300, 5)
    with pytest.raises(PwmpError, match="features"):
        _fitter(library).fit(X[:, :2], y, groups)
    with pytest.raises(PwmpError, match="finite"):
        _fitter(library).fit(np.where(X > 0.99, np.nan, X), y, groups)
    with pytest.raises(PwmpError, match="merge_ratio"):
        _fitter(library, merge_ratio=0.5).fit(X, y, groups)
    with pytest.raises(PwmpError, match="N_min"):
        _fitter(library, n_min=400).fit(X, y, groups)


def test_shared_base_lets_a_rare_context_borrow_the_common_one():
    """A context seen on one short trajectory in half of x: its offset polynomial
    (P_0 + Δ) extrapolates to the other half, its own polynomial does not."""
    library = MonomialLibrary(degree=4).fit(3)
    rng = np.random.default_rng(11)

    def traj(ctx, half, n, noise=0.03):
        X = rng.uniform(-1, 1, (n, 3))
        if half:
            X[:, 0] = rng.uniform(-1, 0, n)
        return X, _context_poly(X, ctx) + noise * rng.standard_normal(n)

    parts = [traj(0, False, 900) for _ in range(4)] + [traj(1, True, 300)]
    X = np.vstack([p[0] for p in parts])
    y = np.concatenate([p[1] for p in parts])
    groups = np.concatenate([np.full(p[1].size, i) for i, p in enumerate(parts)])
    Xt = rng.uniform(-1, 1, (2000, 3))
    Xt[:, 0] = rng.uniform(0, 1, 2000)          # the half the rare context never saw
    yt = _context_poly(Xt, 1)
    rare = {}
    for offset_terms in (0, 4):
        f = SegmentMergingFitter(library, OMPSolver(max_terms=20), th=0.3, fit_rows=600,
                                 check_rows=300, offset_terms=offset_terms).fit(X, y, groups)
        assert f.polyset_.n_models == 2
        assert [i["fit"] for i in f.polys_info_] == (
            ["own", "own"] if offset_terms == 0 else ["own", "offset"])
        assert f.polys_info_[0]["segments"] == 4
        rare[offset_terms] = np.percentile(f.polyset_.candidate_errors(Xt, yt)[:, 1], 95)
    assert rare[4] < 0.04 < 0.1 < rare[0]
