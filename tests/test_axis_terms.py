"""A library that offers each axis terms of its own (``axis_terms``): every fitter
chooses among those only (the rigid-body library's regressor rows)."""

from __future__ import annotations

import numpy as np
import pytest

from pwmp.models.core.library import MonomialLibrary
from pwmp.models.fit.evaluate import single_regressor_residual
from pwmp.models.fit.fitting import FitConfig, _fit_merged, make_fitter


class _PerAxis(MonomialLibrary):
    """Monomials of degree ≤ 2; axis a may only use the terms without x_{3-a}."""

    def axis_terms(self, axis):
        other = 2 - axis  # axis 1 must not use x2 (column 1), axis 2 not x1 (column 0)
        return np.flatnonzero(self.exponents_[:, other] == 0)


def _data(n=4000, seed=0):
    rng = np.random.default_rng(seed)
    X = rng.uniform(-1, 1, (n, 3))
    # both targets depend a little on the other feature: a forbidden term would help
    Y = np.column_stack([X[:, 0] + 0.5 * X[:, 0] * X[:, 2] + 0.1 * X[:, 1] ** 2,
                         X[:, 1] - 0.5 * X[:, 1] * X[:, 2] + 0.1 * X[:, 0] ** 2])
    groups = np.repeat(np.arange(8), n // 8)
    return X, Y, groups


def _used(lib, polyset):
    return np.unique(np.concatenate(polyset.terms)) if polyset.n_models else np.empty(0)


def test_the_plain_libraries_offer_every_term():
    assert MonomialLibrary(degree=2).fit(3).axis_terms(1) is None


@pytest.mark.parametrize("mode", ["merged", "literal"])
def test_each_axis_fits_on_its_own_terms_only(mode):
    lib = _PerAxis(degree=2).fit(3)
    X, Y, groups = _data()
    cfg = FitConfig(mode=mode, th=0.6, max_iter=60, n_min=100, jobs=1)
    for axis in (1, 2):
        fitter = make_fitter(cfg, lib, axis).fit(X, Y[:, axis - 1], groups=groups)
        used = _used(lib, fitter.polyset_)
        assert used.size, "no polynomial fitted"
        assert np.isin(used, lib.axis_terms(axis)).all(), lib.term_names(used)


def test_the_merged_mode_builds_a_design_per_axis():
    lib = _PerAxis(degree=2).fit(3)
    X, Y, groups = _data(seed=1)
    cfg = FitConfig(th=0.6, n_min=100, jobs=1)
    out = _fit_merged(X, Y, groups, lib, cfg, [1, 2], 1, None)
    for axis in (1, 2):
        (ps, _, _), _ = out[axis]
        used = _used(lib, ps)
        assert used.size and np.isin(used, lib.axis_terms(axis)).all()


def test_the_single_regressor_baseline_uses_the_axis_terms():
    lib = _PerAxis(degree=2).fit(3)
    X, Y, _ = _data(seed=2)
    free = single_regressor_residual(lib, X, Y[:, 0])
    own = single_regressor_residual(lib, X, Y[:, 0], axis=1)
    assert np.max(free) < 1e-3            # 0.1 x2² is in the library
    assert np.mean(own) > 0.01            # but not among axis 1's terms
