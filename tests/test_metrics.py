"""Windowed metrics M of eq. (1): streaming ≡ batch, known values, out-of-domain, registry."""

from __future__ import annotations

import itertools
import subprocess
import sys

import numpy as np
import pytest
from numpy.testing import assert_allclose, assert_array_equal

from pwmp.models.core.errors import PwmpError
from pwmp.models.core.metrics import (
    METRICS,
    CountMetric,
    CusumMetric,
    MeanMetric,
    MetricError,
    SwitchingMetric,
    calibrate_metric_params,
    make_metric,
    metric_from_dict,
    min_residual,
    windowed_metric,
)

PARAMS = {
    "mean": {},
    "count": {"e_thr": 0.3},
    "cusum": {"mu0": 0.25, "drift": 0.05, "cap": 40.0},
    "switching": {"penalty": 0.2},
}


def _cand(seed: int, k: int = 3000, n_m: int = 4, p_nan: float = 0.4) -> np.ndarray:
    rng = np.random.default_rng(seed)
    c = rng.exponential(0.3, size=(k, n_m))
    c[rng.random(c.shape) < p_nan] = np.nan
    c[rng.random(k) < 0.05] = np.nan  # whole rows out of domain
    return c


def _feed(metric, cand: np.ndarray, cuts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    Ms, ds = [], []
    for a, b in itertools.pairwise(cuts):
        Ms.append(metric.update(cand[a:b]))
        ds.append(metric.last_in_domain)
    return np.concatenate(Ms), np.concatenate(ds)


@pytest.mark.parametrize("name", sorted(METRICS))
@pytest.mark.parametrize("window", [1, 7, 64])
def test_batch_is_bit_identical_to_one_sample_at_a_time(name, window):
    cand = _cand(1)
    M_batch, d_batch = windowed_metric(cand, name, window, **PARAMS[name])
    one = make_metric(name, window, **PARAMS[name])
    M_one, d_one = _feed(one, cand, np.arange(cand.shape[0] + 1))
    rng = np.random.default_rng(2)
    cuts = np.unique(np.r_[0, rng.integers(0, cand.shape[0], 40), cand.shape[0]])
    M_rand, _ = _feed(make_metric(name, window, **PARAMS[name]), cand, cuts)
    assert_array_equal(M_batch, M_one)
    assert_array_equal(M_batch, M_rand)
    assert_array_equal(d_batch, d_one)
    assert np.isfinite(M_batch[window + 200:]).all()


@pytest.mark.parametrize("name", sorted(METRICS))
def test_warm_up_is_window_in_domain_samples(name):
    T = 10
    cand = _cand(3, k=200)
    M, dom = windowed_metric(cand, name, T, **PARAMS[name])
    first_valid = np.flatnonzero(np.isfinite(M))[0]
    assert dom[first_valid]
    assert dom[: first_valid + 1].sum() == T
    assert np.isnan(M[:first_valid]).all()


def test_mean_matches_moving_average_of_eq5_residual():
    cand = _cand(4, p_nan=0.3)
    e, dom = min_residual(cand)
    T = 50
    M, _ = windowed_metric(cand, "mean", T)
    ev = e[dom]
    expected = np.convolve(ev, np.ones(T) / T, mode="valid")
    assert_allclose(M[dom][T - 1:], expected, rtol=1e-12)
    assert np.isnan(M[dom][: T - 1]).all()


def test_mean_does_not_drift_over_long_streams():
    # a naive running sum keeps the rounding of the 1e8 values forever
    T = 100
    big = np.full((5 * T, 1), 1e8)
    rng = np.random.default_rng(5)
    small = rng.random((200 * T + 37, 1)) * 1e-3
    m = MeanMetric(T)
    m.update(big)
    M = m.update(small)
    expected = np.convolve(small[:, 0], np.ones(T) / T, mode="valid")
    assert_allclose(M[T - 1:], expected, rtol=1e-12)


def test_infinite_candidate_leaves_the_window_without_nan():
    T = 5
    c = np.full((20, 1), 1.0)
    c[3] = np.inf
    M, _ = windowed_metric(c, "mean", T)
    assert np.isinf(M[4:8]).all()
    assert_array_equal(M[8:], 1.0)


def test_count_is_exact_fraction_above_level():
    cand = _cand(6)
    e, dom = min_residual(cand)
    T, thr = 40, 0.3
    M, _ = windowed_metric(cand, "count", T, e_thr=thr)
    above = (e[dom] > thr).astype(int)
    counts = np.convolve(above, np.ones(T, dtype=int), mode="valid")
    assert_array_equal(M[dom][T - 1:], counts / T)


def _cusum_reference(e, mu0, drift, cap):
    g, out = 0.0, []
    for x in e:
        g = max(0.0, g + x - mu0 - drift)
        if cap is not None:
            g = min(g, cap)
        out.append(g)
    return np.array(out)


@pytest.mark.parametrize("cap", [None, 3.0])
def test_cusum_matches_page_recursion(cap):
    cand = _cand(7, p_nan=0.2)
    cand[1500:1700] += 1.0  # an excursion so that g grows (and hits the cap)
    e, dom = min_residual(cand)
    M, _ = windowed_metric(cand, "cusum", 1, mu0=0.25, drift=0.05, cap=cap)
    ref = _cusum_reference(e[dom], 0.25, 0.05, cap)
    assert_allclose(M[dom], ref, rtol=1e-12, atol=1e-12)
    assert ref.max() > 3.0 or cap is not None
    if cap is not None:
        assert M[dom].max() == cap


def _switching_reference(cand, gamma, lam):
    C = np.zeros(cand.shape[1])
    out = []
    for row in cand:
        cost = np.where(np.isnan(row), np.inf, row)
        C = cost + np.minimum(gamma * C, gamma * C.min() + lam)
        out.append((1 - gamma) * C.min())
    return np.array(out)


def test_switching_matches_dynamic_programme_and_units():
    cand = _cand(8, p_nan=0.3, k=800)
    _, dom = min_residual(cand)
    T = 20
    M, _ = windowed_metric(cand, "switching", T, penalty=0.2)
    gamma = np.exp(-1 / T)
    ref = _switching_reference(cand[dom], gamma, 0.2)
    assert_allclose(M[dom][T - 1:], ref[T - 1:], rtol=1e-12)
    # constant e on one polynomial: M -> e (units of e)
    c = np.column_stack([np.full(2000, 0.4), np.full(2000, 5.0)])
    M, _ = windowed_metric(c, "switching", T, penalty=1.0)
    assert M[-1] == pytest.approx(0.4, rel=1e-9)


def test_switching_penalises_jumping_between_polynomials():
    T, k = 50, 3000
    # the same per-sample residual e = 0.1, explained either by one polynomial
    # throughout or by alternating polynomials
    steady = np.column_stack([np.full(k, 0.1), np.full(k, 2.0)])
    alt = steady.copy()
    alt[1::2] = alt[1::2, ::-1]
    Ms, _ = windowed_metric(steady, "switching", T, penalty=0.5)
    Ma, _ = windowed_metric(alt, "switching", T, penalty=0.5)
    Mmean, _ = windowed_metric(alt, "mean", T)
    assert Mmean[-1] == pytest.approx(0.1)  # eq. (5) residual cannot tell them apart
    assert Ms[-1] == pytest.approx(0.1, rel=1e-6)
    assert Ma[-1] > 2 * Ms[-1]
    # with no penalty the programme is the exponentially weighted mean of e
    M0, _ = windowed_metric(alt, "switching", T, penalty=0.0)
    assert M0[-1] == pytest.approx(0.1, rel=1e-6)


@pytest.mark.parametrize("name", sorted(METRICS))
def test_out_of_domain_samples_are_skipped_and_counted(name):
    rng = np.random.default_rng(9)
    clean = rng.exponential(0.3, size=(500, 3))
    ood_at = np.sort(rng.choice(np.arange(1, 500), 60, replace=False))
    mixed = np.insert(clean, ood_at, np.nan, axis=0)
    M_clean, _ = windowed_metric(clean, name, 16, **PARAMS[name])
    m = make_metric(name, 16, **PARAMS[name])
    M_mixed = m.update(mixed)
    dom = m.last_in_domain
    assert m.n_out_of_domain == 60 == (~dom).sum()
    assert m.n_samples == 560
    assert_array_equal(M_mixed[dom], M_clean)  # state unchanged by OOD samples
    idx = np.flatnonzero(~dom)
    assert_array_equal(M_mixed[idx], M_mixed[idx - 1], strict=False)  # repeated


def test_all_out_of_domain_batch_repeats_last_value():
    m = MeanMetric(3)
    M0 = m.update(np.ones((4, 2)))
    M1 = m.update(np.full((3, 2), np.nan))
    assert_array_equal(M1, np.full(3, M0[-1]))
    assert not m.last_in_domain.any()
    M_warm = MeanMetric(3).update(np.full((2, 2), np.nan))
    assert np.isnan(M_warm).all()


@pytest.mark.parametrize("name", sorted(METRICS))
def test_reset_returns_to_a_fresh_metric(name):
    cand = _cand(10, k=400)
    m = make_metric(name, 25, **PARAMS[name])
    m.update(_cand(11, k=300))
    m.reset()
    assert m.n_out_of_domain == 0 and not m.warmed_up
    assert_array_equal(m.update(cand), windowed_metric(cand, name, 25,
                                                       **PARAMS[name])[0])
    assert m.warmed_up


@pytest.mark.parametrize("name", sorted(METRICS))
def test_to_dict_round_trip_plain_types(name):
    m = make_metric(name, 12, **PARAMS[name])
    d = m.to_dict()
    assert d["name"] == name and d["window"] == 12
    for v in d["params"].values():
        assert v is None or type(v) in (int, float, bool, str)
    m2 = metric_from_dict(d)
    assert type(m2) is type(m) and m2.to_dict() == d
    assert type(m).from_params(d).to_dict() == d
    cand = _cand(12, k=200)
    assert_array_equal(m.update(cand), m2.update(cand))


def test_registry_and_validation_errors():
    assert set(METRICS) == {"mean", "count", "cusum", "switching"}
    assert isinstance(make_metric("count", 5, e_thr=0.1), CountMetric)
    with pytest.raises(MetricError, match="unknown metric"):
        make_metric("median", 5)
    with pytest.raises(MetricError, match="metric 'mean'"):
        make_metric("mean", 5, e_thr=1.0)
    with pytest.raises(MetricError, match="window"):
        MeanMetric(0)
    with pytest.raises(MetricError, match="window"):
        MeanMetric(2.5)
    with pytest.raises(MetricError, match="e_thr"):
        CountMetric(5, e_thr=float("nan"))
    with pytest.raises(MetricError, match="drift"):
        CusumMetric(5, mu0=0.0, drift=-1.0)
    with pytest.raises(MetricError, match="gamma"):
        SwitchingMetric(5, gamma=1.0)
    with pytest.raises(MetricError, match="shape"):
        MeanMetric(5).update(np.ones(3))
    sw = SwitchingMetric(5)
    sw.update(np.ones((2, 3)))
    with pytest.raises(MetricError, match="candidates"):
        sw.update(np.ones((2, 4)))
    with pytest.raises(MetricError):
        metric_from_dict({"window": 3})
    with pytest.raises(MetricError):
        MeanMetric.from_params({"name": "count", "window": 3, "params": {}})
    assert issubclass(MetricError, PwmpError)


def test_calibrate_metric_params():
    rng = np.random.default_rng(13)
    e = rng.exponential(0.2, 10_000)
    e[::97] = np.nan
    ok = e[~np.isnan(e)]
    assert calibrate_metric_params("count", e)["e_thr"] == pytest.approx(
        np.quantile(ok, 0.95))
    cu = calibrate_metric_params("cusum", e, drift_factor=0.5)
    assert cu["mu0"] == pytest.approx(ok.mean())
    assert cu["drift"] == pytest.approx(0.5 * ok.std())
    assert calibrate_metric_params("mean", e) == {}
    assert "penalty" in calibrate_metric_params("switching", e)
    # calibrated count metric: about 5 % of healthy samples above the level
    m = make_metric("count", 500, **calibrate_metric_params("count", e))
    M = m.update(ok[:, None])
    assert np.nanmean(M) == pytest.approx(0.05, abs=0.005)
    with pytest.raises(MetricError):
        calibrate_metric_params("count", np.full(5, np.nan))


def test_min_residual_is_eq5():
    cand = np.array([[0.3, 0.1, np.nan], [np.nan, np.nan, np.nan], [2.0, np.nan, 1.0]])
    e, dom = min_residual(cand)
    assert_array_equal(dom, [True, False, True])
    assert_array_equal(e, [0.1, np.nan, 1.0])
    e0, dom0 = min_residual(np.zeros((4, 0)))  # an axis without polynomials
    assert np.isnan(e0).all() and not dom0.any()
    m = MeanMetric(2)
    assert np.isnan(m.update(np.zeros((4, 0)))).all() and m.n_out_of_domain == 4


def test_agent_modules_import_numpy_only():
    code = (
        "import sys; import pwmp.models.core.metrics, pwmp.models.core.threshold, pwmp.models.core.detector; "
        "bad = sorted(m for m in sys.modules if m.split('.')[0] in "
        "('sklearn', 'scipy', 'matplotlib', 'torch')); "
        "print(','.join(bad)); sys.exit(1 if bad else 0)"
    )
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         timeout=120, check=False)
    assert res.returncode == 0, f"heavy imports: {res.stdout} {res.stderr}"

