"""State-dependent noise scale σ(x) (pwmp.models.core.noise) and its use by the detector path."""

import numpy as np
import pytest
from numpy.testing import assert_array_equal

from pwmp.models.core.errors import PwmpError
from pwmp.models.core.noise import NoiseScale


def _healthy(rng, n=6000):
    S = np.abs(rng.normal(size=(n, 2)))
    # residuals 10x larger at low speed: the friction zone no polynomial fits well
    e = np.abs(rng.normal(size=n)) * np.where(S[:, 0] < 0.3, 1.0, 0.1)
    return S, e


def test_scale_follows_the_healthy_residual_level():
    S, e = _healthy(np.random.default_rng(0))
    ns = NoiseScale(n_bins=4).fit(S, e)
    slow = ns.scale(np.array([[0.05, 1.0]]))[0]
    fast = ns.scale(np.array([[2.0, 1.0]]))[0]
    assert slow > 5 * fast
    # scaled healthy residuals have the same level in both zones
    z = e / ns.scale(S)
    lo, hi = z[S[:, 0] < 0.2], z[S[:, 0] > 1.0]
    assert 0.5 < np.median(lo) / np.median(hi) < 2.0


def test_floor_and_unseen_bins():
    S, e = _healthy(np.random.default_rng(1))
    ns = NoiseScale(n_bins=4, floor=0.5).fit(S, e)
    assert ns.table_.min() >= 0.5 * ns.global_
    assert np.all(np.isfinite(ns.scale(np.array([[np.nan, 1e9]]))))


def test_round_trip_and_too_little_data():
    S, e = _healthy(np.random.default_rng(2))
    ns = NoiseScale().fit(S, e)
    back = NoiseScale.from_dict(ns.to_dict())
    assert_array_equal(back.scale(S), ns.scale(S))
    with pytest.raises(PwmpError, match="too few"):
        NoiseScale(min_count=50).fit(S[:10], e[:10])


def test_model_detection_errors_are_scaled_candidates():
    from pwmp.models.core.calibration import calibrate_model
    from pwmp.models.fit.evaluate import model_inputs
    from pwmp.models.fit.fitting import FitConfig, fit_model
    from pwmp.models.core.modelfile import dumps, loads
    from pwmp.models.sim.simulate import simulate

    rec = simulate(4, 10.0, seed=5)
    # windows of 50 rows: the held-out trajectory holds enough of them for σ(x)
    model = fit_model(rec, FitConfig(th=0.3, degree=2, jobs=1, max_iter=150,
                                     calibration={"window": 50}),
                      calibrate=calibrate_model)
    assert all(a.noise is not None for a in model.axes if a.n_models)
    X, tau, _ = model_inputs(model, rec)
    raw, det = model.candidate_errors(X, tau), model.detection_errors(X, tau)
    Xn = model.normalise(X)
    for a, r, d in zip(model.axes, raw, det):
        if a.noise is not None:
            sigma = a.noise.scale(NoiseScale.state(Xn, a.axis, model.n_axes))
            assert_array_equal(d, r / sigma[:, None])
    back = loads(dumps(model)[0])
    for d, d2 in zip(det, back.detection_errors(X, tau)):
        assert_array_equal(d, d2)
