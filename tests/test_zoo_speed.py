"""The zoo benchmark's fast paths give the figures of the slow ones: the false-alarm
pass from one feature build per chunk (``zoo_scoring.healthy_onsets_all``) against
each model through :meth:`Scored.view` alone, the arms' batched Pinocchio RNEA
against the row-by-row loop, and the exact-x oracle's reuse of the clean torque
(``zoo_scoring.KnownTorque``) against the dynamics on every row."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

from pwmp.models.core.modelfile import load_model
from pwmp.models.sim.zoo import robot

BENCH = Path(__file__).resolve().parents[1] / "benchmarks"
sys.path.insert(0, str(BENCH))

import zoo_scoring as zs  # noqa: E402
from detection_common import RegressorPeer  # noqa: E402


@pytest.fixture(scope="module")
def scored(model_file):
    """The built-in SCARA: a fitted model, the HGB peer and both oracles, calibrated,
    with η lowered ×0.5 so that the healthy data raise onsets to count."""
    bot = robot("scara")
    rec, truth = bot.simulate(5, 8.0, seed=3)
    truths = {rec.source: truth}
    model = load_model(model_file)
    scale = [a.y_scale for a in model.axes]
    cal_rec = rec.select_trajectories([0, 1])
    peer = RegressorPeer(model.features, scale).fit(cal_rec, max_iter=15, max_rows=3000)
    models = [zs.Scored("fitted", model), zs.Scored("hgb", peer)] + [
        zs.Scored(o, None, zs.oracle_factory(bot, truths, model.features, scale,
                                             exact=o == "oracle-x"))
        for o in ("oracle", "oracle-x")]
    cals = {"fitted": zs.usable([a.calibration for a in model.axes])}
    for s in models[1:]:
        cals[s.name] = zs.calibrate(s, cal_rec)
    cals = {n: zs.scaled(c, [0.5] * len(c)) for n, c in cals.items()}
    return models, cals, rec


def test_shared_views_are_each_models_own_view(scored):
    models, _, rec = scored
    n = 0
    for k, views in zs.shared_views(models, rec):
        for s in models:
            _, alone = s.view(rec, k, with_pred=False)
            tr = views[s.name]
            np.testing.assert_array_equal(tr.rows, alone.rows)
            np.testing.assert_array_equal(tr.X, alone.X)
            for c, c0 in zip(tr.cand, alone.cand):
                np.testing.assert_array_equal(c, c0)
            n += 1
    assert n == len(models) * len(rec.trajectory_ids())


def test_false_alarm_pass_counts_what_each_model_counts_alone(scored):
    models, cals, rec = scored
    scan = {"oracle", "oracle-x"}
    together = zs.healthy_onsets_all(models, cals, rec, scan=scan)
    total = 0
    for s in models:
        alone = zs.healthy_onsets(s, cals[s.name], rec,
                                  factors=zs.ETA_FACTORS if s.name in scan else None)
        got = together[s.name]
        assert got["rows"] == alone["rows"] > 0
        np.testing.assert_array_equal(got["onsets"], alone["onsets"])
        np.testing.assert_array_equal(got["onsets_at"], alone["onsets_at"])
        total += int(got["onsets"].sum()) + int(got["onsets_at"].sum())
    assert total > 0                      # there was something to count
    assert together["oracle"]["onsets_at"].shape == (len(zs.ETA_FACTORS), 4)


def test_batched_rnea_equals_the_row_loop():
    pin = pytest.importorskip("pinocchio")
    from pwmp.models.sim.arms import ZooUnavailable

    try:
        bot = robot("ur10-3")
    except ZooUnavailable as exc:
        pytest.skip(str(exc))
    _, truth = bot.simulate(3, 2.0, seed=4, motion="pick-place")
    dyn = bot.dynamics
    pay, tool = truth.payload_kg, truth.tool
    assert np.unique(pay).size > 1        # several groups of rows
    got = dyn.rigid_torque(truth.q, truth.qd, truth.qdd, pay, tool)
    want = np.empty_like(got)
    for i in range(got.shape[0]):
        m, d = dyn._model(pay[i], tool[i])
        want[i] = pin.rnea(m, d, truth.q[i], truth.qd[i], truth.qdd[i])
    np.testing.assert_array_equal(got, want)
    dyn.batched = False                    # the row loop of the baseline
    try:
        np.testing.assert_array_equal(
            dyn.rigid_torque(truth.q, truth.qd, truth.qdd, pay, tool), want)
    finally:
        dyn.batched = True
    # one context, as the oracle asks, and a single row
    one = dyn.rigid_torque(truth.q[:50], truth.qd[:50], truth.qdd[:50], 1.5, 0)
    m, d = dyn._model(1.5, 0)
    np.testing.assert_array_equal(one[7], pin.rnea(m, d, truth.q[7], truth.qd[7],
                                                   truth.qdd[7]))
    np.testing.assert_array_equal(
        dyn.rigid_torque(truth.q[7], truth.qd[7], truth.qdd[7], 1.5, 0)[0], one[7])


def test_row_groups_cover_every_row_once_by_payload_and_tool():
    from pwmp.models.sim.arms import _groups

    pay = np.array([0.5, 0.0, 0.5, 0.5, 2.0, 0.0])
    tool = np.array([1, 0, 0, 1, 1, 0])
    groups = _groups(pay, tool)
    assert [(p, t) for p, t, _ in groups] == [(0.0, 0), (0.5, 0), (0.5, 1), (2.0, 1)]
    rows = np.concatenate([g for *_, g in groups])
    np.testing.assert_array_equal(np.sort(rows), np.arange(6))
    for p, t, g in groups:
        assert (pay[g] == p).all() and (tool[g] == t).all()
    assert _groups(np.full(4, 1.0), np.zeros(4, dtype=int))[0][:2] == (1.0, 0)


@pytest.mark.parametrize("name", ["scara-1", "ur10-3"])
def test_exact_oracle_reuses_the_clean_torque_bit_for_bit(name):
    from pwmp.models.core.features import FeatureSpec
    from pwmp.models.fit import autotune as at
    from pwmp.models.sim.arms import ZooUnavailable

    try:
        bot = robot(name)
    except ZooUnavailable as exc:
        pytest.skip(str(exc))
    rec, truth = bot.simulate(3, 4.0, seed=5, motion=None if name.startswith("scara")
                              else "pick-place")
    spec = FeatureSpec(n_axes=bot.n_axes, dt=1.0 / bot.rate_hz)
    make = zs.oracle_factory(bot, {rec.source: truth}, spec, np.ones(bot.n_axes),
                             exact=True)
    n_ctx = 0
    for k in rec.trajectory_ids():
        m = make(rec, k)
        assert isinstance(m.robot, zs.KnownTorque)
        sub = rec.select_trajectories([k])
        fast = next(at.trajectories(m, sub, with_pred=False))
        m.robot = bot                                 # every row through the dynamics
        slow = next(at.trajectories(m, sub, with_pred=False))
        for c, c0 in zip(fast.cand, slow.cand):
            np.testing.assert_array_equal(c, c0)
        n_ctx += len(m.payloads)
    # a motion that is not the trajectory's own rows is computed in full
    kt = zs.KnownTorque(bot, truth, truth.trajectory == 0)
    ctx = bot.contexts(truth, 0)[0]
    q = truth.q[:10] + 0.01
    np.testing.assert_array_equal(kt.inverse_dynamics(q, truth.qd[:10], truth.qdd[:10], ctx),
                                  bot.inverse_dynamics(q, truth.qd[:10], truth.qdd[:10], ctx))
    assert n_ctx >= 3


def test_chattering_count_equals_the_detectors_onsets(scored):
    from dataclasses import replace

    models, cals, rec = scored
    k = int(rec.trajectory_ids()[2])
    n_on = 0
    for s in models:
        _, tr = s.view(rec, k, with_pred=False)
        for axis in (1, 2):
            tau_f = tr.tau[:, axis - 1] * 1.08 + 0.02 * np.max(np.abs(tr.tau[:, axis - 1]))
            t0, t1 = tr.t[tr.rows.size // 3], tr.t[2 * tr.rows.size // 3]
            got = zs.count_onsets(s, cals[s.name], rec, k, axis, tau_f, tr.rows, t0, t1)
            rows = np.flatnonzero(rec.trajectory == k)[tr.rows]
            tau = rec.tau.copy()
            tau[rows, axis - 1] = tau_f
            events = zs.healthy_onsets(s, cals[s.name], replace(rec, tau=tau),
                                       only=[k])["events"]       # the Detector
            want = sum(1 for ev in events if ev.axis == axis and t0 <= ev.t <= t1)
            assert got == want
            n_on += want
    assert n_on > 0


def test_false_alarm_pass_can_give_the_peer_fewer_hours(scored):
    import zoo_benchmark as zb

    models, cals, _ = scored
    bot = robot("scara")
    use = [models[0], models[1],
           zs.Scored("oracle", None, zs.oracle_factory(bot, zb.TRUTHS, models[0].model.features,
                                                       [a.y_scale for a in models[0].model.axes]))]
    hours, dur = 4 * 4.0 / 3600.0, 4.0          # 4 trajectories, 2 chunks of 2
    full, spent = zb.false_alarm_hours(bot, None, use, cals, hours, dur, models[0].model,
                                       scan={"oracle"}, chunk=2)
    part, _ = zb.false_alarm_hours(bot, None, use, cals, hours, dur, models[0].model,
                                   scan={"oracle"}, chunk=2,
                                   hours_of={"hgb": 2 * 4.0 / 3600.0})
    assert full["hgb"]["hours"] == full["fitted"]["hours"] > 0
    assert 0 < part["hgb"]["hours"] < full["hgb"]["hours"]
    for name in ("fitted", "oracle"):
        assert part[name]["per_axis"] == full[name]["per_axis"]
        assert part[name]["hours"] == full[name]["hours"]
    np.testing.assert_array_equal(part["oracle"]["onsets_at"], full["oracle"]["onsets_at"])
    assert set(spent) == {"simulation", "scoring"} and not zb.TRUTHS


def test_per_axis_eta_factors_count_what_scaled_calibrations_count(scored):
    """``extra`` (the commissioning's per-axis η factors) counts on the same M what a
    model calibrated with η_a × f_a counts on its own."""
    models, cals, rec = scored
    f = np.array([0.5, 1.0, 2.0, 0.8])
    together = zs.healthy_onsets_all(models, cals, rec, scan={"oracle"},
                                     extra={"fitted": [f, 2 * f], "oracle": [f]})
    for name, vecs in (("fitted", [f, 2 * f]), ("oracle", [f])):
        s = next(m for m in models if m.name == name)
        got = together[name]["onsets_extra"]
        assert got.shape == (len(vecs), 4)
        for row, v in zip(got, vecs):
            alone = zs.healthy_onsets(s, zs.scaled(cals[name], v), rec)
            np.testing.assert_array_equal(row, alone["onsets"])
    assert together["oracle"]["onsets_at"].shape == (len(zs.ETA_FACTORS), 4)
    assert together["hgb"]["onsets_extra"].shape == (0, 4)
    assert together["fitted"]["onsets_extra"][0].sum() > 0   # something to count


def test_commissioned_factors_are_the_products_recalibration(scored):
    """``zoo_benchmark.commissioned_factors``: per rule, the fitted model's factor is η
    of ``recalibrate_eta`` on the commissioning shift over η as fitted, an oracle's η
    of ``zoo_scoring.calibrate`` on the same shift over its own."""
    import copy
    from dataclasses import replace
    from types import SimpleNamespace

    import zoo_benchmark as zb
    from pwmp.models.core.calibration import CalibrationConfig, recalibrate_eta
    from pwmp.models.fit.fitting import training_matrix

    fitted, cals = scored[0][0], {"fitted": scored[1]["fitted"]}
    bot = robot("scara")
    scale = [a.y_scale for a in fitted.model.axes]
    oracle = zs.Scored("oracle", None, zs.oracle_factory(bot, zb.TRUTHS,
                                                         fitted.model.features, scale))
    cal_rec, cal_truth = bot.simulate(2, 8.0, seed=3)
    zb.TRUTHS[cal_rec.source] = cal_truth
    cals["oracle"] = zs.calibrate(oracle, cal_rec)
    args = SimpleNamespace(commission_hours=80.0 / 3600, commission_max_rows=10 ** 6,
                           cache=None)
    factors, hours, relearned = zb.commissioned_factors(
        bot, None, [fitted, oracle], cals, CalibrationConfig(), args, 8.0)
    assert sorted(factors) == ["fitted", "oracle"]
    assert hours == pytest.approx(80.0 / 3600)
    rec, truth = bot.simulate(10, 8.0, zb.SEEDS["commission"])
    zb.TRUTHS[rec.source] = truth
    try:
        for i, over in enumerate(zb.COMMISSION_RULES.values()):
            rule = replace(CalibrationConfig(), **over)
            m = copy.deepcopy(fitted.model)
            recalibrate_eta(m, *training_matrix(rec, m.features), rule)
            np.testing.assert_allclose(
                factors["fitted"][i] * zs.at.etas(cals["fitted"]),
                [a.calibration.eta.eta for a in m.axes], rtol=1e-12)
            # a rule the shift cannot feed (the rate rule wants 0.5 h) keeps the
            # oracle's η, as recalibrate_eta keeps the fitted model's
            new = zs.at.etas(zs.calibrate(oracle, rec, rule))
            assert np.isfinite(new).all() == (over.get("method") != "rate")
            np.testing.assert_allclose(
                factors["oracle"][i] * zs.at.etas(cals["oracle"]),
                np.where(np.isfinite(new), new, zs.at.etas(cals["oracle"])), rtol=1e-12)
    finally:
        zb.TRUTHS.pop(rec.source, None)
        zb.TRUTHS.pop(cal_rec.source, None)
    assert not np.allclose(factors["fitted"][0], 1.0)   # the shift moved η
    # σ(x) learned again on the shift's first half: a model of its own, the fit's kept
    assert relearned.name == "fitted+c:eq2σ" and relearned.model is not fitted.model
    assert all(a.noise is not None for a in relearned.model.axes)
    assert relearned.model.metadata["noise_scale"].endswith("commissioning run's "
                                                            "trajectories")
