"""η of eq. (2): hand-computed values, the Markov/Chebyshev bound, segments, records."""

from __future__ import annotations

import functools
import json

import numpy as np
import pytest
from numpy.testing import assert_array_equal

from pwmp.models.core.errors import PwmpError
from pwmp.models.core.metrics import make_metric
from pwmp.models.core.threshold import (
    EtaCalibration,
    ThresholdError,
    eta_eq2,
    eta_quantile,
    eta_trajectory_max,
    false_alarm_rate,
    windowed_metric_over_segments,
)


def test_eta_eq2_hand_computed_r2():
    # M = 1, 2, 3, 4: μ = 2.5, |M-μ|^2 = 2.25, 0.25, 0.25, 2.25 -> μ_2 = 1.25
    # η = 2.5 + sqrt(1.25 / 0.05) = 2.5 + 5 = 7.5
    cal = eta_eq2(np.array([1.0, 2.0, np.nan, 3.0, 4.0]), fa=0.05, r=2)
    assert cal.method == "eq2" and cal.r == 2 and cal.n_windows == 4
    assert cal.mu == pytest.approx(2.5)
    assert cal.mu_r == pytest.approx(1.25)
    assert cal.eta == pytest.approx(7.5)


def test_eta_eq2_hand_computed_r3_and_r1():
    # M = 0, 0, 3: μ = 1, |M-μ|^3 = 1, 1, 8 -> μ_3 = 10/3; FA = 10/3 / 8 -> η = 1 + 2 = 3
    cal = eta_eq2([0.0, 0.0, 3.0], fa=(10 / 3) / 8, r=3)
    assert cal.mu_r == pytest.approx(10 / 3)
    assert cal.eta == pytest.approx(3.0)
    # r = 1: μ_1 = mean |M-μ| = 4/3; FA = 1 -> η = 1 + 4/3
    assert eta_eq2([0.0, 0.0, 3.0], fa=1.0, r=1).eta == pytest.approx(1 + 4 / 3)


def test_eta_decreases_with_fa_and_exceeds_mean():
    rng = np.random.default_rng(0)
    M = rng.gamma(2.0, 0.01, 5000)
    etas = [eta_eq2(M, fa, 2).eta for fa in (0.01, 0.05, 0.2)]
    assert etas[0] > etas[1] > etas[2] > M.mean()


@pytest.mark.parametrize("seed", range(6))
@pytest.mark.parametrize("r", [1, 2, 3, 4])
@pytest.mark.parametrize("fa", [0.01, 0.05, 0.2])
def test_measured_false_alarm_rate_obeys_the_bound(seed, r, fa):
    rng = np.random.default_rng(seed)
    kind = seed % 3
    if kind == 0:
        M = rng.normal(1.0, 0.1, 4000)
    elif kind == 1:
        M = rng.lognormal(0.0, 1.0, 4000)  # heavy right tail
    else:
        M = np.concatenate([rng.normal(0, 1, 3800), rng.normal(20, 1, 200)])
    cal = eta_eq2(M, fa, r)
    assert false_alarm_rate(M, cal.eta) <= fa


def test_two_sided_bound_is_attained_by_a_three_point_distribution():
    # M = -1, 0, 1 with weights 5 %, 90 %, 5 %: μ = 0, μ_2 = 0.1; FA = 0.1 -> η = 1.
    # Markov's inequality is tight here: #{|M - μ| >= η - μ} / n == FA exactly, and the
    # one-sided rate the detector sees is half of it.
    M = np.array([-1.0] * 5 + [0.0] * 90 + [1.0] * 5)
    cal = eta_eq2(M, fa=0.1, r=2)
    assert cal.mu == 0.0 and cal.mu_r == pytest.approx(0.1)
    assert cal.eta == pytest.approx(1.0)
    assert np.mean(np.abs(M - cal.mu) >= cal.eta - cal.mu - 1e-12) == pytest.approx(0.1)
    assert false_alarm_rate(M, cal.eta - 1e-12) == pytest.approx(0.05)


def test_eta_quantile_and_false_alarm_rate():
    M = np.arange(101, dtype=float)  # 0..100
    cal = eta_quantile(M, 0.9)
    assert cal.eta == pytest.approx(90.0)
    assert cal.fa == pytest.approx(0.1) and cal.r is None and cal.mu_r is None
    assert false_alarm_rate(M, 90.0) == pytest.approx(11 / 101)  # M >= η trips
    assert false_alarm_rate(np.array([np.nan, 1.0, 3.0]), 2.0) == 0.5
    assert np.isnan(false_alarm_rate(np.array([np.nan]), 1.0))


def test_calibration_record_round_trip_plain_types():
    for cal in (eta_eq2(np.arange(10.0), 0.05, 2), eta_quantile(np.arange(10.0), 0.95)):
        d = cal.to_dict()
        json.dumps(d)  # plain Python types only
        assert all(v is None or type(v) in (str, int, float) for v in d.values())
        assert EtaCalibration.from_dict(d) == cal
    with pytest.raises(ThresholdError):
        EtaCalibration.from_dict({"method": "eq2"})


def test_validation_errors():
    with pytest.raises(ThresholdError, match="fa"):
        eta_eq2([1.0, 2.0], fa=0.0, r=2)
    with pytest.raises(ThresholdError, match="fa"):
        eta_eq2([1.0, 2.0], fa=1.5, r=2)
    with pytest.raises(ThresholdError, match="r must"):
        eta_eq2([1.0, 2.0], fa=0.05, r=0)
    with pytest.raises(ThresholdError, match="r must"):
        eta_eq2([1.0, 2.0], fa=0.05, r=2.5)
    with pytest.raises(ThresholdError, match="no valid"):
        eta_eq2([np.nan, np.nan], fa=0.05, r=2)
    with pytest.raises(ThresholdError, match="q must"):
        eta_quantile([1.0], 1.5)
    with pytest.raises(ThresholdError, match="margin"):
        eta_quantile([1.0], 0.9, margin=0.0)
    assert issubclass(ThresholdError, PwmpError)


def test_windows_never_cross_a_segment():
    rng = np.random.default_rng(1)
    seg_a = rng.exponential(0.1, (300, 3))
    seg_b = rng.exponential(0.1, (200, 3)) + 5.0
    seg_b[50:60] = np.nan  # out of domain: invalid instances, not repeated values
    factory = functools.partial(make_metric, "mean", 20)
    M = windowed_metric_over_segments(factory, [seg_a, seg_b])
    assert M.shape == (500,)
    # each segment has its own warm-up, so no window mixes the two
    assert np.isnan(M[:19]).all() and np.isfinite(M[19:300]).all()
    assert np.isnan(M[300:319]).all()
    assert np.isnan(M[350:360]).all()
    assert np.nanmin(M[300:]) > 5.0
    assert_array_equal(M[:300], make_metric("mean", 20).update(seg_a))
    # the η over segments counts valid instances only
    cal = eta_eq2(M, 0.05, 2)
    assert cal.n_windows == (300 - 19) + (200 - 19 - 10)
    assert windowed_metric_over_segments(factory, []).shape == (0,)


def test_eta_quantile_margin_scales_the_quantile():
    M = np.arange(1.0, 101.0)
    base = eta_quantile(M, 0.9)
    wide = eta_quantile(M, 0.9, margin=1.5)
    assert wide.eta == pytest.approx(1.5 * base.eta)
    assert (wide.method, wide.margin, wide.fa) == ("quantile", 1.5, pytest.approx(0.1))
    assert eta_quantile(M, 1.0).eta == 100.0   # q = 1: the largest healthy M


def test_eta_trajectory_max_is_a_quantile_of_the_maxima():
    """η = margin · quantile of the per-trajectory maxima; NaN (warm-up, OOD) ignored,
    a trajectory without a valid instant does not count."""
    segs = [np.array([np.nan, 0.5, 1.0]), np.array([2.0, np.nan]),
            np.array([0.1, 3.0, 0.2]), np.array([np.nan, np.nan])]
    cal = eta_trajectory_max(segs, 1.0, margin=1.5)
    assert cal.eta == pytest.approx(4.5)
    assert (cal.n_trajectories, cal.n_windows, cal.method) == (3, 6, "trajmax")
    assert cal.mu == pytest.approx(np.mean([0.5, 1.0, 2.0, 0.1, 3.0, 0.2]))
    assert eta_trajectory_max(segs, 0.5).eta == pytest.approx(2.0)  # median of 1, 2, 3
    with pytest.raises(ThresholdError, match="no valid"):
        eta_trajectory_max([np.array([np.nan])], 1.0)
    with pytest.raises(ThresholdError, match="margin"):
        eta_trajectory_max(segs, 1.0, margin=-1.0)


def test_eta_record_of_an_older_file_reads_with_the_new_fields_defaulted():
    cal = eta_trajectory_max([np.array([1.0, 2.0])], 1.0, margin=2.0)
    assert EtaCalibration.from_dict(cal.to_dict()) == cal
    old = {"method": "eq2", "fa": 0.01, "r": 2, "mu": 1.0, "mu_r": 0.1, "eta": 4.0,
           "n_windows": 10}
    rec = EtaCalibration.from_dict(old)
    assert (rec.margin, rec.n_out_of_domain, rec.n_trajectories) == (1.0, 0, None)
