"""The zoo benchmark's pieces: the oracle on exact x, the oracle at the fitted model's
false-alarm rate, the simulation cache and the Schunk noise floor."""

from __future__ import annotations

import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from pwmp.models.core.errors import PwmpError
from pwmp.models.core.features import FeatureSpec
from pwmp.models.core.recording import Recording
from pwmp.models.fit import autotune as at
from pwmp.models.sim.oracle import ExactFeatures, OracleModel
from pwmp.models.sim.zoo import robot

BENCH = Path(__file__).resolve().parents[1] / "benchmarks"
sys.path.insert(0, str(BENCH))

import zoo_benchmark as zb  # noqa: E402
import zoo_scoring as zs  # noqa: E402
from zoo_schunk import noise_floor  # noqa: E402


@pytest.fixture(scope="module")
def scara():
    bot = robot("scara-7")
    rec, truth = bot.simulate(4, 6.0, seed=2)
    return bot, rec, truth


def test_exact_oracle_sees_the_exact_motion_on_the_stencil_rows(scara):
    bot, rec, truth = scara
    spec = FeatureSpec(n_axes=4, dt=1.0 / bot.rate_hz)
    clean = replace(rec, tau=truth.tau_clean)
    scale = np.ones(4)
    for k in rec.trajectory_ids():
        sel = rec.trajectory == k
        ctx = bot.contexts(truth, k)
        exact = OracleModel(ExactFeatures(spec, truth.q[sel], truth.qd[sel],
                                          truth.qdd[sel]), scale, robot=bot, payloads=ctx)
        feats = OracleModel(spec, scale, robot=bot, payloads=ctx)
        sub = clean.select_trajectories([k])
        tx, tf = next(at.trajectories(exact, sub)), next(at.trajectories(feats, sub))
        np.testing.assert_array_equal(tx.rows, tf.rows)   # the same rows are scored
        ex = exact.residuals(tx.X, tx.tau)
        assert np.max(ex) < 1e-9                         # exact x, clean torque: 0
        assert np.max(feats.residuals(tf.X, tf.tau)) > 1e-6  # quantised, differentiated
        # on the logged torque only the sensor's noise is left
        logged = rec.select_trajectories([k])
        tl = next(at.trajectories(exact, logged))
        np.testing.assert_allclose(np.std(logged.tau[tl.rows] - truth.tau_clean[sel][tl.rows],
                                          axis=0), bot.params.noise_std, rtol=0.3)


def test_exact_features_refuse_another_recording(scara):
    bot, rec, truth = scara
    spec = FeatureSpec(n_axes=4, dt=1.0 / bot.rate_hz)
    sel = rec.trajectory == 0
    ex = ExactFeatures(spec, truth.q[sel], truth.qd[sel], truth.qdd[sel])
    assert ex.dt == spec.dt and ex.n_features == 12
    with pytest.raises(PwmpError, match="rows"):
        ex.transform(rec)
    with pytest.raises(PwmpError, match="exact motion of shape"):
        ExactFeatures(spec, truth.q[sel], truth.qd[sel], truth.qdd[sel][:, :2])


def test_onsets_at_eta_factors_equal_separate_runs_at_scaled_eta(scara):
    bot, rec, truth = scara
    spec = FeatureSpec(n_axes=4, dt=1.0 / bot.rate_hz)
    scale = np.percentile(np.abs(rec.tau), 99, axis=0)
    truths = {rec.source: truth}
    s = zs.Scored("oracle", None, zs.oracle_factory(bot, truths, spec, scale))
    cals = zs.calibrate(s, rec.select_trajectories([0, 1]))
    factors = (0.2, 0.5, 2.0)
    r = zs.healthy_onsets(s, cals, rec, factors=factors)  # vectorised hysteresis
    assert r["onsets_at"].shape == (3, 4)
    assert r["onsets_at"][0].sum() > 0          # a low η does raise onsets
    ids = list(rec.trajectory_ids())            # only=...: through the Detector
    for i, f in enumerate(factors):
        alone = zs.healthy_onsets(s, zs.scaled(cals, [f] * 4), rec, only=ids)
        assert alone["events"] or not alone["onsets"].any()
        np.testing.assert_array_equal(r["onsets_at"][i], alone["onsets"])
    np.testing.assert_array_equal(r["onsets"],
                                  zs.healthy_onsets(s, cals, rec, only=ids)["onsets"])


def test_matched_factor_is_the_smallest_within_the_target():
    factors = (0.5, 1.0, 2.0, 4.0)
    onsets = np.array([[9, 5, 3], [4, 2, 3], [1, 0, 3], [0, 0, 3]])
    f = zs.matched_factors(onsets, [1, 2, 0], factors)
    np.testing.assert_array_equal(f, [2.0, 1.0, 4.0])   # last: none reaches 0, the largest


def test_simulations_are_cached_by_seed(scara, tmp_path):
    bot = scara[0]
    a, ta = zb.simulated(bot, 2, 3.0, 5, None, cache=tmp_path)
    assert len(list(tmp_path.glob("*.pkl"))) == 1
    b, tb = zb.simulated(bot, 2, 3.0, 5, None, cache=tmp_path)
    np.testing.assert_array_equal(a.tau, b.tau)
    np.testing.assert_array_equal(ta.qdd, tb.qdd)
    c, _ = zb.simulated(bot, 2, 3.0, 6, None, cache=tmp_path)
    assert len(list(tmp_path.glob("*.pkl"))) == 2 and not np.array_equal(a.tau, c.tau)
    d, _ = zb.simulated(bot, 2, 3.0, 5, None, cache=None)
    np.testing.assert_array_equal(a.tau, d.tau)


def test_noise_floor_finds_the_sensor_noise():
    rng = np.random.default_rng(0)
    n, rate = 2000, 250.0
    t = np.arange(n) / rate
    smooth = np.stack([10 * np.sin(0.5 * t), 0.5 * np.sin(0.3 * t) + 0.6], axis=1)
    sigma = np.array([0.05, 0.5])
    tau = smooth + sigma * rng.standard_normal((n, 2))
    rec = Recording(t=np.tile(t, 2)[:n], q=np.zeros((n, 2)), tau=tau,
                    trajectory=np.repeat([0, 1], n // 2))
    fl = noise_floor(rec)
    np.testing.assert_allclose([a["sigma"] for a in fl], sigma, rtol=0.1)
    np.testing.assert_allclose([a["d_lag1"] for a in fl], -2 / 3, atol=0.05)  # white
    # axis 1: 10 % of ~6.4 N·m against 0.05: visible per sample; axis 2: 10 % of ~0.6
    # against 0.5 is hidden per sample but visible over a 1 s mean (250 samples)
    assert fl[0]["allowed_sample"] and not fl[1]["allowed_sample"]
    assert fl[1]["allowed_window"] and fl[1]["window_rows"] == 250


@pytest.fixture(scope="module")
def calibrated_oracle(scara):
    """The scara's oracle on its model-free features, calibrated on trajectories 0-1."""
    bot, rec, truth = scara
    spec = FeatureSpec(n_axes=4, dt=1.0 / bot.rate_hz)
    scale = np.percentile(np.abs(rec.tau), 99, axis=0)
    s = zs.Scored("oracle", None, zs.oracle_factory(bot, {rec.source: truth}, spec, scale))
    return s, zs.calibrate(s, rec.select_trajectories([0, 1])), rec


def test_onsets_at_eta_factors_through_detectors_when_delays_are_set(calibrated_oracle):
    from pwmp.models.core.alarms import AlarmParams

    s, cals, rec = calibrated_oracle
    params = AlarmParams(on_delay=0.1)
    r = zs.healthy_onsets(s, cals, rec, params, factors=(0.2,))
    alone = zs.healthy_onsets(s, zs.scaled(cals, [0.2] * 4), rec, params,
                              only=list(rec.trajectory_ids()))
    assert alone["onsets"].sum() > 0
    np.testing.assert_array_equal(r["onsets_at"][0], alone["onsets"])


def test_docs_quote_the_scan_and_the_noise_bound():
    import zoo_schunk

    doc = (BENCH.parent / "docs" / "zoo.md").read_text()
    lo, hi = zs.ETA_FACTORS[0], zs.ETA_FACTORS[-1]
    assert f"({lo:g} – {hi:g}; `zoo_scoring.ETA_FACTORS`" in doc
    assert round(np.log2(lo) * 4) == -16 and round(np.log2(hi) * 4) == 16
    assert "i = −16 … 16" in doc
    assert zoo_schunk.SNR_NEEDED == 3.0 and "SNR ≥ 3 per sample" in doc
    assert zoo_schunk.FAULT == 0.10 and "0.1·median|τ|" in doc


def test_set_overrides_the_fit_config_and_its_calibration():
    cfg = zb.fit_config_of(["th=0.5", "half_width=7", "consolidate=false",
                            "calibration.method=trajmax", "calibration.margin=1.5"])
    assert (cfg.th, cfg.half_width, cfg.consolidate) == (0.5, 7, False)
    assert cfg.calibration == {"method": "trajmax", "margin": 1.5}
    assert zb.fit_config_of([]) == zb.FitConfig()


@pytest.mark.parametrize("pair, word", [("th", "KEY=VALUE"), ("nope=1", "unknown FitConfig"),
                                        ("calibration.nope=1", "CalibrationConfig"),
                                        ("consolidate=maybe", "true/false"),
                                        ("half_width=x", "half_width=x")])
def test_set_refuses_unknown_keys_and_bad_values(pair, word):
    with pytest.raises(ValueError, match=word):
        zb.fit_config_of([pair])


def _onsets_by_next_state(ratio, t, clear, off, on=0.0):
    from pwmp.models.core.alarms import AlarmParams, AxisAlarmState, Condition, next_state

    params = AlarmParams(off_delay=off, clear_ratio=clear, on_delay=on)
    st, n = AxisAlarmState(), 0
    for r, ti in zip(ratio, t):
        new = next_state(st, float(r), float(ti), params)
        n += new.condition is Condition.ACTIVE and st.condition in (
            Condition.NORMAL, Condition.PENDING)
        st = new
    return n


@pytest.mark.parametrize("seed", range(6))
def test_off_delay_onsets_follow_the_alarm_transition_table(seed):
    rng = np.random.default_rng(seed)
    # ρ wandering across 1 and the clear ratio, with NaN gaps (warm-up, out of domain)
    ratio = np.abs(np.cumsum(rng.normal(0, 0.15, 3000))) % 1.6
    ratio[rng.random(ratio.size) < 0.05] = np.nan
    t = np.arange(ratio.size) * 0.004
    for clear, off, on in ((0.95, 0.1, 0.0), (0.8, 0.5, 0.0), (0.95, 3.0, 0.0),
                           (0.95, 3.0, 0.05), (0.8, 0.0, 0.02), (0.95, 0.5, 0.02)):
        want = _onsets_by_next_state(ratio, t, clear, off, on)
        # in one call, and in pieces with the state carried across them
        n, _ = zs.off_delay_onsets(ratio, t, clear, off, on_delay=on)
        state, total = zs.NORMAL_STATE, 0
        for part in np.array_split(np.arange(ratio.size), 7):
            k, state = zs.off_delay_onsets(ratio[part], t[part], clear, off, state,
                                           on_delay=on)
            total += k
        assert want > 0 and n == want and total == want, (clear, off, on)
    # an on-delay only ever removes onsets
    assert (_onsets_by_next_state(ratio, t, 0.8, 0.0, 0.02)
            < _onsets_by_next_state(ratio, t, 0.8, 0.0))


@pytest.mark.parametrize("on_delay", [0.0, 0.2])
def test_false_alarm_counts_under_an_off_delay_equal_the_detectors(calibrated_oracle,
                                                                   on_delay):
    from pwmp.models.core.alarms import AlarmParams

    s, cals, rec = calibrated_oracle
    params = AlarmParams(off_delay=0.5, clear_ratio=0.95, on_delay=on_delay)
    fast = zs.healthy_onsets(s, cals, rec, params, factors=(0.2, 0.5))
    for f, row in zip((0.2, 0.5), fast["onsets_at"]):
        alone = zs.healthy_onsets(s, zs.scaled(cals, [f] * 4), rec, params,
                                  only=list(rec.trajectory_ids()))   # the Detector
        np.testing.assert_array_equal(row, alone["onsets"])
    assert fast["onsets_at"].sum() > 0
    shared = zs.healthy_onsets_all([s], {"oracle": cals}, rec, scan={"oracle"},
                                   params=params)["oracle"]
    scan = zs.healthy_onsets(s, cals, rec, params, factors=zs.ETA_FACTORS)
    np.testing.assert_array_equal(shared["onsets"], fast["onsets"])
    np.testing.assert_array_equal(shared["onsets_at"], scan["onsets_at"])


def test_kinematics_gives_arms_their_urdf_and_leaves_scaras_alone():
    import argparse

    from pwmp.models.fit.fitting import FitConfig

    pytest.importorskip("pinocchio")
    robot_fit_config = zb.robot_fit_config
    base = FitConfig()
    on = argparse.Namespace(fit_config=base, kinematics=True)
    arm, scara = robot("ur5-1"), robot("scara-1")
    cfg = robot_fit_config(arm, on)
    assert cfg.library == "rigid_body" and Path(cfg.urdf).is_file()
    assert cfg.th == base.th and cfg.calibration == base.calibration
    assert robot_fit_config(scara, on) is base
    assert robot_fit_config(arm, argparse.Namespace(fit_config=base, kinematics=False)) is base


def test_alarm_overrides_the_alarm_params_and_refuses_bad_ones():
    from pwmp.models.core.alarms import AlarmParams

    assert zb.alarm_params_of([]) == AlarmParams()
    p = zb.alarm_params_of(["on_delay=0.5", "clear_ratio=0.9"])
    assert (p.on_delay, p.clear_ratio, p.off_delay) == (0.5, 0.9, AlarmParams().off_delay)
    for pair, word in (("on_delay", "KEY=VALUE"), ("nope=1", "unknown AlarmParams"),
                       ("on_delay=x", "on_delay=x"), ("on_delay=-1", "delays must be")):
        with pytest.raises(ValueError, match=word):
            zb.alarm_params_of([pair])
