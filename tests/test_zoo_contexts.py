"""Per-trajectory contexts of the zoo's recordings: the fit recording that covers a
robot's payloads, tools and shift warmth (``benchmarks/zoo_robots.fit_contexts``), the
``contexts=`` argument of the simulators, and the trained range the benchmark counts
false alarms against."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

from pwmp.models.core.errors import PwmpError
from pwmp.models.fit.fitting import calibration_split
from pwmp.models.sim.zoo import Context, robot

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))

import zoo_robots as zr  # noqa: E402
import zoo_scoring as zs  # noqa: E402


def _groups(n, holdout=0.25):
    fit_ids, cal_ids = calibration_split(np.arange(n), holdout)
    return [fit_ids] if cal_ids is None else [fit_ids, cal_ids]


def _per_trajectory_payload(truth):
    return np.array([truth.payload_kg[truth.trajectory == k].max()
                     for k in np.unique(truth.trajectory)])


def test_spread_puts_both_ends_first_then_fills_in():
    assert [zr.spread(j, 2) for j in range(5)] == [0.0, 1.0, 0.5, 0.25, 0.75]
    assert [round(zr.spread(j, 3), 6) for j in range(5)] == [0.0, 1.0, 0.333333,
                                                             0.666667, 0.111111]


def test_scara_fit_contexts_cover_the_payload_set_in_fit_and_calibration():
    bot = robot("scara-1")
    ctx = zr.fit_contexts(bot, 16)
    for group in _groups(16):       # 12 polynomial-fit and 4 calibration trajectories
        assert {ctx[k].payload_kg for k in group} == set(bot.payloads)
    assert all(c.tool == 0 and c.shift_s is None for c in ctx)


def test_scara_contexts_set_the_payload_and_keep_motion_and_noise():
    bot = robot("scara-1")
    ctx = zr.fit_contexts(bot, 6)
    rec0, tr0 = bot.simulate(6, 4.0, seed=11)
    rec, tr = bot.simulate(6, 4.0, seed=11, contexts=ctx)
    assert _per_trajectory_payload(tr).tolist() == [c.payload_kg for c in ctx]
    # the uncovered recording of this seed misses payload 0: the motivating case
    assert 0.0 not in set(_per_trajectory_payload(tr0)) and 0.0 in set(
        _per_trajectory_payload(tr))
    np.testing.assert_array_equal(rec.q, rec0.q)
    np.testing.assert_array_equal(tr.qdd, tr0.qdd)
    np.testing.assert_allclose(rec.tau - tr.tau_clean, rec0.tau - tr0.tau_clean,
                               atol=1e-12)   # the same noise draw
    exact = bot.inverse_dynamics(tr.q, tr.qd, tr.qdd, 0.0)
    zero = tr.payload_kg == 0.0
    np.testing.assert_allclose(tr.tau_clean[zero], exact[zero], atol=1e-12)
    assert not np.allclose(rec.tau, rec0.tau)
    again, _ = bot.simulate(6, 4.0, seed=11, contexts=ctx)   # same seed, same recording
    np.testing.assert_array_equal(again.tau, rec.tau)
    assert "covering" in rec.source and rec.source != rec0.source


def test_scara_without_contexts_is_unchanged():
    from pwmp.models.sim.simulate import simulate_with_truth

    bot = robot("scara-2")
    rec, truth = bot.simulate(3, 4.0, seed=5)
    ref, rt = simulate_with_truth(3, 4.0, 5, bot.rate_hz, bot.params, bot.payloads)
    np.testing.assert_array_equal(rec.tau, ref.tau)
    np.testing.assert_array_equal(truth.payload_kg, rt.payload_kg[ref.trajectory])
    # a Context with nothing set draws as without it
    same, _ = bot.simulate(3, 4.0, seed=5, contexts=[Context()] * 3)
    np.testing.assert_array_equal(same.tau, rec.tau)


def test_contexts_outside_what_the_robot_runs_are_refused():
    bot = robot("scara-1")
    with pytest.raises(PwmpError, match="payload 1.5 kg"):
        bot.simulate(2, 2.0, seed=0, contexts=[Context(1.5), Context(0.0)])
    with pytest.raises(PwmpError, match="1 contexts for 2"):
        bot.simulate(2, 2.0, seed=0, contexts=[Context(0.0)])
    with pytest.raises(PwmpError, match="no friction drift"):
        bot.simulate(1, 2.0, seed=0, contexts=[Context(shift_s=60.0)])
    with pytest.raises(PwmpError, match="tool 1"):
        bot.simulate(1, 2.0, seed=0, contexts=[Context(tool=1)])


def test_trained_range_flags_contexts_the_fit_never_saw():
    bot = robot("scara-1")
    _, fit0 = bot.simulate(6, 3.0, seed=11)                       # payloads 2, 4 only
    _, fit = bot.simulate(6, 3.0, seed=11, contexts=zr.fit_contexts(bot, 6))
    _, healthy = bot.simulate(20, 3.0, seed=14000)
    pays = _per_trajectory_payload(healthy)
    assert 0.0 in pays
    before, after = zr.TrainedRange(fit0), zr.TrainedRange(fit)
    assert before.payload == (2.0, 4.0) and after.payload == (0.0, 4.0)
    inside0 = [before.holds(healthy, k) for k in range(20)]
    assert inside0 == [p > 0 for p in pays]
    assert before.outside_share(healthy) == pytest.approx(np.mean(pays == 0))
    assert after.outside_share(healthy) == 0.0


def test_onsets_inside_the_trained_range_are_counted_apart():
    from pwmp.models.core.features import FeatureSpec
    from pwmp.models.core.records import CalibrationConfig

    bot = robot("scara-1")
    rec, truth = bot.simulate(4, 6.0, seed=2)
    spec = FeatureSpec(n_axes=4, dt=1.0 / bot.rate_hz)
    s = zs.Scored("oracle", None, zs.oracle_factory(bot, {rec.source: truth}, spec,
                                                    np.ones(4)))
    cals = zs.calibrate(s, rec, CalibrationConfig())
    cals = zs.scaled(cals, [0.05] * 4)     # η low enough to alarm on healthy data
    every = zs.healthy_onsets_all([s], {"oracle": cals}, rec,
                                  inside=rec.trajectory_ids())["oracle"]
    none = zs.healthy_onsets_all([s], {"oracle": cals}, rec, inside=[])["oracle"]
    part = zs.healthy_onsets_all([s], {"oracle": cals}, rec, inside=[0, 2])["oracle"]
    other = zs.healthy_onsets_all([s], {"oracle": cals}, rec, inside=[1, 3])["oracle"]
    assert every["onsets"].sum() > 0
    np.testing.assert_array_equal(every["onsets_inside"], every["onsets"])
    assert every["rows_inside"] == every["rows"]
    assert none["onsets_inside"].sum() == 0 and none["rows_inside"] == 0
    assert 0 < part["rows_inside"] < part["rows"]
    assert part["rows_inside"] + other["rows_inside"] == part["rows"]


@pytest.fixture(scope="module")
def arm():
    pytest.importorskip("pinocchio")
    from pwmp.models.sim.arms import ZooUnavailable

    try:
        return robot("ur5-1")
    except ZooUnavailable as exc:
        pytest.skip(str(exc))


def test_arm_fit_contexts_cover_payloads_and_the_warmth_range(arm):
    ctx = zr.fit_contexts(arm, 16)
    h_end = float(arm.effects.warmth(zr.COVER_SHIFT_H * 3600.0))
    for group in _groups(16):
        h = arm.effects.warmth([ctx[k].shift_s for k in group])
        assert {ctx[k].payload_kg for k in group} == set(arm.payloads)
        assert h.min() == pytest.approx(0.0) and h.max() == pytest.approx(h_end)
        assert {ctx[k].tool for k in group} == set(range(arm.n_tools))


def test_arm_contexts_set_payload_tool_and_warmth_and_keep_the_draws(arm):
    n = 4
    ctx = [Context(arm.payloads[-1], 0, 0.0), Context(0.0, 0, 7200.0),
           Context(), Context(shift_s=36000.0)]
    rec0, tr0 = arm.simulate(n, 2.0, seed=11, motion="ptp")
    rec, tr = arm.simulate(n, 2.0, seed=11, motion="ptp", contexts=ctx)
    np.testing.assert_array_equal(rec.q, rec0.q)       # the same motion
    np.testing.assert_array_equal(rec.t, rec0.t)
    h = arm.effects.warmth([0.0, 7200.0, 36000.0])
    np.testing.assert_allclose(tr.warmth, [h[0], h[1], tr0.warmth[2], h[2]])
    for k, c in enumerate(ctx):
        sel = tr.trajectory == k
        if c.payload_kg is not None:
            assert set(tr.payload_kg[sel]) == {c.payload_kg}
        else:
            np.testing.assert_array_equal(tr.payload_kg[sel], tr0.payload_kg[sel])
    sel2 = tr.trajectory == 2                          # nothing set: as drawn
    np.testing.assert_array_equal(rec.tau[sel2], rec0.tau[sel2])
    exact = arm.inverse_dynamics(tr.q, tr.qd, tr.qdd, (tr.payload_kg, tr.tool,
                                                        tr.warmth[tr.trajectory]))
    np.testing.assert_allclose(tr.tau_clean, exact, atol=1e-9)
    again, _ = arm.simulate(n, 2.0, seed=11, motion="ptp", contexts=ctx)
    np.testing.assert_array_equal(again.tau, rec.tau)
    same, _ = arm.simulate(n, 2.0, seed=11, motion="ptp", contexts=[Context()] * n)
    np.testing.assert_array_equal(same.tau, rec0.tau)
    with pytest.raises(PwmpError, match="payload"):
        arm.simulate(1, 2.0, seed=0, contexts=[Context(arm.payloads[-1] + 1.0)])

