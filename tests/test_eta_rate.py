"""The rate rule of η (``pwmp.models.core.threshold.eta_rate``): healthy alarm onsets per
hour from the generalised Pareto tail of M's exceedance clusters; its declustering, its
tail estimate, the rate it gives on fresh data, its plumbing through CalibrationConfig,
``recalibrate_eta`` and ``pwmp calibrate``, and its refusals."""

from __future__ import annotations

import copy
from dataclasses import replace

import numpy as np
import pytest

from pwmp.cli import main
from pwmp.models.core.calibration import CalibrationConfig, calibrate_axis, recalibrate_eta
from pwmp.models.core.errors import PwmpError
from pwmp.models.core.modelfile import load_model
from pwmp.models.core.recording import save_recording
from pwmp.models.core.threshold import (RATE_MIN_HOURS, EtaCalibration, ThresholdError,
                                        _gpd_pwm, eta_rate, exceedance_peaks)
from pwmp.models.fit.fitting import training_matrix
from pwmp.models.sim.simulate import simulate

DT, T = 0.004, 250


def _healthy_M(rng, n_segments, rows=15000):
    """M of eq. (1) (moving mean over T) of |noise| whose scale drifts slowly: a tail
    heavier than a Gaussian's, NaN over each segment's first window."""
    out = []
    for _ in range(n_segments):
        drift = np.convolve(rng.standard_normal(rows), np.ones(2000) / np.sqrt(2000), "same")
        e = np.abs(rng.standard_normal(rows)) * np.exp(0.3 * drift)
        c = np.cumsum(np.r_[0.0, e])
        out.append(np.r_[np.full(T - 1, np.nan), (c[T:] - c[:-T]) / T])
    return out


def test_clusters_are_runs_closer_than_the_gap_within_one_segment():
    a = np.array([0, 2, 3, 0, 0, 0, 0, 5, 0, 4, np.nan, 1, 0], dtype=float)
    # instants >= 1 at 1, 2 | 7 | 9 | 11 (a NaN between is below, not a break)
    np.testing.assert_array_equal(exceedance_peaks([a], 1.0, 2), [3, 5, 4, 1])
    np.testing.assert_array_equal(exceedance_peaks([a], 1.0, 3), [3, 5])   # 7-11 one
    np.testing.assert_array_equal(exceedance_peaks([a], 1.0, 6), [5])
    # a segment boundary always splits
    np.testing.assert_array_equal(exceedance_peaks([a[:3], a[3:]], 1.0, 50), [3, 5])
    assert exceedance_peaks([a], 9.0, 3).size == 0


@pytest.mark.parametrize("xi", [-0.2, 0.0, 0.3])
def test_the_tail_estimate_recovers_a_generalised_pareto_law(xi):
    rng = np.random.default_rng(1)
    u = rng.uniform(size=20000)
    sigma = 2.0
    y = sigma * np.log(1 / (1 - u)) if xi == 0 else sigma / xi * ((1 - u) ** -xi - 1)
    got_xi, got_sigma = _gpd_pwm(y)
    assert got_xi == pytest.approx(xi, abs=0.03)
    assert got_sigma == pytest.approx(sigma, rel=0.05)


@pytest.mark.parametrize("rate", [2.0, 20.0])
def test_fresh_healthy_data_alarms_about_the_rate_asked(rate):
    """Calibrated on one hour, the onsets over ten fresh hours are within a factor 2
    of the rate asked (20 and 200 expected: far beyond the Poisson scatter)."""
    rng = np.random.default_rng(2)
    cal = eta_rate(_healthy_M(rng, 60), DT, rate, T)          # 60 × 60 s = 1 h
    assert cal.method == "rate" and cal.fa == rate and cal.tail["hours"] < 1.0
    assert cal.tail["clusters"] >= 20
    fresh = exceedance_peaks(_healthy_M(rng, 600), cal.eta, T).size / 10.0
    assert rate / 2 <= fresh <= rate * 2
    # a rarer rate asks for a higher η
    assert eta_rate(_healthy_M(np.random.default_rng(2), 60), DT, rate / 10, T).eta > cal.eta


def test_a_run_too_short_or_a_bad_rate_is_refused_in_one_line():
    M = _healthy_M(np.random.default_rng(3), 1, rows=2000)
    with pytest.raises(ThresholdError, match=f"at least {RATE_MIN_HOURS:g} h needed: "
                       "record a longer healthy run or use eq2"):
        eta_rate(M, DT, 0.1, T)
    # long enough, but M never leaves its floor twice: too few clusters at any level
    flat = [np.r_[np.zeros(15000 * 40), 1.0, np.zeros(10)]]
    with pytest.raises(ThresholdError, match="at most 1 exceedance cluster"):
        eta_rate(flat, DT, 0.1, T)
    for bad in (0.0, -1.0, float("nan"), float("inf")):
        with pytest.raises(ThresholdError, match="rate must be a positive number"):
            eta_rate(M, DT, bad, T)
    with pytest.raises(ThresholdError, match="gap must be an integer"):
        eta_rate(M, DT, 0.1, 0)


def test_the_level_with_the_most_clusters_is_taken_when_none_has_enough():
    """Runs merge as the level falls: two segments of 0.25 h, each a plateau (7.5 % of
    its rows) of 7 humps. Every level from the 0.95 quantile up sees the 14 humps apart;
    the 0.9 quantile is the floor, one cluster per segment (2, fewer than the 5
    needed). The tail is fitted on the 14, not refused on the 2."""
    segs = []
    for _ in range(2):
        m = np.zeros(225000)
        m[50000:66875] = 1.0 + 0.1 * np.abs(np.sin(np.pi * np.arange(16875) / 2500))
        segs.append(m)
    assert exceedance_peaks(segs, float(np.quantile(np.concatenate(segs), 0.9)), T).size == 2
    cal = eta_rate(segs, DT, 1.0, T)
    assert cal.tail["clusters"] == 14 and cal.tail["u"] > 1.09


def test_a_rate_within_the_data_is_read_off_its_clusters():
    """Asked for more alarms than the tail's threshold holds, η is the level that keeps
    about that many clusters on the calibration run itself."""
    segs = _healthy_M(np.random.default_rng(7), 60)
    lam_u = eta_rate(segs, DT, 1.0, T).tail["clusters"] / 0.98   # hours of valid M
    etas = []
    for rate in (50.0, 100.0):
        assert rate > lam_u
        cal = eta_rate(segs, DT, rate, T)
        got = exceedance_peaks(segs, cal.eta, T).size / cal.tail["hours"]
        assert rate / 2 <= got <= rate * 1.5
        etas.append(cal.eta)
    assert etas[1] < etas[0]
    # more than the lowest level's clusters per hour: capped there, η its lowest peak
    capped = eta_rate(segs, DT, 1e4, T)
    assert capped.eta <= etas[1]
    assert exceedance_peaks(segs, capped.eta, T).size / capped.tail["hours"] < 1e4


def test_the_record_round_trips_with_its_tail():
    cal = eta_rate(_healthy_M(np.random.default_rng(4), 60), DT, 1.0, T)
    back = EtaCalibration.from_dict(cal.to_dict())
    assert back == cal and set(back.tail) == {"u", "xi", "sigma", "clusters", "hours"}
    assert "tail" not in replace(cal, method="eq2", tail=None).to_dict()


def test_the_config_stores_the_rate_only_for_the_rate_rule():
    """Another rule's map is what it was before the fields existed (model ids stay);
    the rate rule's holds the rate and the sample period resolved() sets."""
    assert set(CalibrationConfig().to_dict()) & {"rate_per_hour", "sample_period"} == set()
    cfg = replace(CalibrationConfig(), method="rate", rate_per_hour=0.5)
    res = cfg.resolved(DT)
    assert res.sample_period == DT and res.window == cfg.window
    assert CalibrationConfig.from_dict(res.to_dict()) == res
    assert CalibrationConfig().resolved(DT) is not None
    for bad in (float("nan"), 0.0, True, "4 ms"):
        with pytest.raises(PwmpError, match="sample period must be positive"):
            cfg.resolved(bad)
    assert cfg.resolved(np.float32(0.004)).sample_period == pytest.approx(DT)
    assert cfg.resolved(np.int64(1)).sample_period == 1.0
    assert "rate 0.5/h" == cfg.describe_rule()
    assert CalibrationConfig().describe_rule() == "eq2 FA 0.01, r 2"
    cand = np.abs(np.random.default_rng(5).standard_normal((5000, 1)))
    with pytest.raises(ValueError, match="needs the sample period"):
        calibrate_axis(cand, np.zeros(5000, dtype=int), cfg)


@pytest.fixture(scope="module")
def long_shift():
    """Healthy operation after the fit (100 × 20 s, another seed): just over the
    rule's shortest run of valid M (each trajectory's first window is not)."""
    return simulate(100, 20.0, seed=7)


def test_recalibrate_with_the_rate_rule_and_a_short_run_keeps_eta(model_file, long_shift):
    model = load_model(model_file)
    cfg = replace(CalibrationConfig(), method="rate", rate_per_hour=10.0)
    assert recalibrate_eta(model, *training_matrix(long_shift, model.features), cfg) == {}
    for a in model.axes:
        e = a.calibration.eta
        assert e.method == "rate" and e.fa == 10.0 and e.eta > e.tail["u"]
    rare = copy.deepcopy(load_model(model_file))
    recalibrate_eta(rare, *training_matrix(long_shift, rare.features),
                    replace(cfg, rate_per_hour=0.1))
    assert all(r.calibration.eta.eta > a.calibration.eta.eta
               for r, a in zip(rare.axes, model.axes))
    short = load_model(model_file)
    eta0 = [a.calibration.eta.eta for a in short.axes]
    kept = recalibrate_eta(short, *training_matrix(simulate(30, 20.0, seed=7),
                                                   short.features), cfg)
    assert kept and all("record a longer healthy run" in why for why in kept.values())
    assert [a.calibration.eta.eta for a in short.axes if a.axis in kept] == \
        [eta0[a.axis - 1] for a in short.axes if a.axis in kept]


def test_cli_calibrate_takes_the_rate_rule(model_file, long_shift, tmp_path, capsys):
    data = tmp_path / "shift.csv"
    save_recording(long_shift, data)
    out = tmp_path / "rate.pwmp"
    code = main(["calibrate", str(model_file), str(data), "-o", str(out),
                 "--eta-method", "rate", "--rate-per-hour", "5"])
    text = capsys.readouterr().out
    assert code == 0, text
    assert " rate       5/h " in text
    m = load_model(out)
    assert all(a.calibration.eta.method == "rate" and a.calibration.eta.fa == 5.0
               for a in m.axes)
    assert all(a.calibration.config.rate_per_hour == 5.0 for a in m.axes)
    assert main(["info", str(out)]) == 0
    assert "(rate 5 alarms/h, tail ξ " in capsys.readouterr().out
    with pytest.raises(SystemExit) as exit_:
        main(["calibrate", str(model_file), str(data), "-o", str(out),
              "--rate-per-hour", "0"])
    assert exit_.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err[-1].endswith("argument --rate-per-hour: '0' is not a positive finite number")
    assert main(["calibrate", str(model_file), str(data), "-o", str(out),
                 "--rate-per-hour", "1"]) != 0
    err = capsys.readouterr().err.strip().splitlines()
    assert err == ["pwmp calibrate: --rate-per-hour applies to --eta-method rate only"]
