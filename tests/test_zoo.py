"""The robot zoo: SCARA family, Pinocchio arms, drives, motions, per-robot oracle."""

from __future__ import annotations


import numpy as np
import pytest

from pwmp.cli import main
from pwmp.models.core.errors import PwmpError
from pwmp.models.core.features import FeatureSpec
from pwmp.models.core.recording import load_recording
from pwmp.models.sim.effects import EFFECT_RANGES, draw_effects
from pwmp.models.sim.motions import STYLES, Limits, motion, pick_place_path
from pwmp.models.sim.oracle import OracleModel
from pwmp.models.sim.scara_family import FAMILY_RANGES, PAYLOAD_SETS, RATES_HZ, draw_scara
from pwmp.models.sim.simulate import ScaraParams, simulate
from pwmp.models.sim.zoo import list_robots, robot


def test_builtin_scara_is_unchanged_under_its_name():
    rec, _ = robot("scara").simulate(3, 4.0, seed=5)
    ref = simulate(3, 4.0, seed=5)
    for name in ("t", "q", "tau", "trajectory"):
        np.testing.assert_array_equal(getattr(rec, name), getattr(ref, name))
    assert rec.source == ref.source


def test_scara_family_is_drawn_by_seed_within_its_ranges():
    a, b, a2 = draw_scara(1), draw_scara(2), draw_scara(1)
    assert a == a2
    assert a.params != b.params
    for m in (a, b):
        p = m.params
        assert FAMILY_RANGES["l1"][0] <= p.l1 <= FAMILY_RANGES["l1"][1]
        base = ScaraParams()
        lo, hi = FAMILY_RANGES["viscous_x"]
        ratio = np.asarray(p.viscous) / np.asarray(base.viscous)
        assert np.all((ratio >= lo) & (ratio <= hi))
        assert np.all(np.asarray(p.static) > np.asarray(p.coulomb))
        assert m.payloads in PAYLOAD_SETS and m.rate_hz in RATES_HZ
    r1, _ = robot("scara-1").simulate(2, 3.0, seed=0)
    r2, _ = robot("scara-2").simulate(2, 3.0, seed=0)
    assert not np.allclose(r1.tau[:100], r2.tau[:100])


def test_scara_family_oracle_is_exact_on_exact_motion():
    bot = robot("scara-7")
    rec, truth = bot.simulate(3, 3.0, seed=2)
    oracle = OracleModel.from_recording(rec, robot=bot, payloads=bot.payloads)
    X = np.hstack([truth.q, truth.qd, truth.qdd])
    e = oracle.residuals(X, truth.tau_clean)
    assert np.max(e) < 1e-9
    # the recorded torque differs from the clean one by the family's noise level
    noise = np.std(rec.tau - truth.tau_clean, axis=0)
    np.testing.assert_allclose(noise, bot.params.noise_std, rtol=0.2)


def test_unknown_names_are_refused():
    for bad in ("kuka-1", "ur5", "scara-x"):
        with pytest.raises(PwmpError):
            robot(bad)
    assert "ur5-N" in list_robots()


@pytest.mark.parametrize("style", STYLES)
def test_motion_derivatives_are_consistent(style):
    rng = np.random.default_rng(3)
    lim = Limits(np.array([-1.0, -2.0, 0.0]), np.array([1.0, 0.5, 0.3]),
                 np.array([1.0, 2.0, 0.5]), np.array([4.0, 6.0, 2.0]))
    t = np.arange(0, 20.0, 1e-3)
    path = pick_place_path(np.random.default_rng(0), lim)
    q, qd, qdd, held = motion(style, rng, t, lim, path)
    assert q.shape == qd.shape == qdd.shape == (t.size, 3)
    np.testing.assert_allclose(np.gradient(q, t, axis=0)[1:-1], qd[1:-1], atol=5e-3)
    np.testing.assert_allclose(np.gradient(qd, t, axis=0)[2:-2], qdd[2:-2], atol=0.05)
    assert np.all(q >= lim.lo - 1e-9) and np.all(q <= lim.hi + 1e-9)
    assert np.all(np.abs(qd) <= lim.v_max * 1.001)
    if style == "pick-place":
        assert 0.1 < held.mean() < 0.9
        # the same path every cycle: the pick waypoint is visited repeatedly
        hits = np.linalg.norm(q - path[1], axis=1) < 1e-6
        assert np.count_nonzero(np.diff(hits.astype(int)) == 1) >= 2
    else:
        assert not held.any()


def test_drawn_effects_follow_their_ranges():
    rng = np.random.default_rng(0)
    eff = draw_effects(rng, np.array([100.0, 50.0]), sensor="current")
    lo, hi = EFFECT_RANGES["coulomb"]
    assert np.all((eff.fc >= lo * np.array([100, 50])) & (eff.fc <= hi * np.array([100, 50])))
    assert np.all(eff.quantum > 0)
    h = eff.warmth([0.0, 600.0, 7200.0])
    assert h[0] == 0 and 0 < h[1] < h[2] < 1
    qd = np.array([[0.5, -0.5]])
    cold = eff.joint_torque(np.zeros((1, 2)), qd, np.zeros((1, 2)), 0.0)
    warm = eff.joint_torque(np.zeros((1, 2)), qd, np.zeros((1, 2)), 1.0)
    assert np.all(np.abs(warm) < np.abs(cold))
    tau = np.full((1000, 2), 3.3)
    meas = eff.measure(np.random.default_rng(1), tau, np.zeros((1000, 2)))
    steps = meas / eff.quantum
    np.testing.assert_allclose(steps, np.round(steps), atol=1e-6)


def test_cli_lists_and_refuses(capsys, tmp_path):
    assert main(["simulate", "--list-robots"]) == 0
    assert "panda-N" in capsys.readouterr().out
    assert main(["simulate", str(tmp_path / "x.csv"), "--robot", "nope-3"]) == 2
    assert "unknown zoo robot" in capsys.readouterr().err
    assert main(["simulate", str(tmp_path / "s.csv"), "--robot", "scara-4",
                 "--trajectories", "2", "--duration", "2"]) == 0
    rec = load_recording(tmp_path / "s.csv")
    assert rec.n_axes == 4 and rec.trajectory_ids().size == 2


# ------------------------------------------------------------------- Pinocchio arms
@pytest.fixture(scope="module")
def pin():
    pytest.importorskip("pinocchio")
    from pwmp.models.sim.arms import ZooUnavailable, robots_dir

    try:
        robots_dir()
    except ZooUnavailable as exc:
        pytest.skip(str(exc))
    import pinocchio

    return pinocchio


def test_arm_rest_torque_is_pinocchio_gravity(pin):
    from pwmp.models.sim.arms import ArmDynamics, Tool, load_arm

    arm = ArmDynamics("ur5", np.ones(6), tools=(Tool(0.0, 0.0), Tool(1.0, 0.1)))
    q = np.array([[0.1, -1.2, 1.0, -0.5, 0.3, 0.2]])
    z = np.zeros_like(q)
    model = load_arm("ur5")
    g = pin.computeGeneralizedGravity(model, model.createData(), q[0])
    np.testing.assert_allclose(arm.rigid_torque(q, z, z)[0], g, atol=1e-9)
    # a tool and a payload load the shoulder and elbow under gravity
    heavier = arm.rigid_torque(q, z, z, payload_kg=2.0, tool=1)[0]
    assert abs(heavier[1]) > abs(g[1]) + 1.0
    # rows with different contexts are grouped, each row gets its own context
    both = arm.rigid_torque(np.vstack([q, q]), np.vstack([z, z]), np.vstack([z, z]),
                            payload_kg=np.array([0.0, 2.0]), tool=np.array([0, 1]))
    np.testing.assert_allclose(both, np.vstack([g, heavier]), atol=1e-9)


def test_panda_is_reduced_to_its_seven_arm_joints(pin):
    from pwmp.models.sim.arms import load_arm

    assert load_arm("panda").nv == 7


@pytest.mark.parametrize("name,style", [("ur5-1", "pick-place"), ("panda-1", "mixed"),
                                        ("xarm7-3", "excitation")])
def test_arm_oracle_is_exact_with_the_contexts_present(pin, name, style):
    bot = robot(name)
    rec, truth = bot.simulate(2, 6.0, seed=1, motion=style)
    assert rec.n_axes == bot.n_axes and rec.n_samples == 2 * round(6.0 * bot.rate_hz)
    spec = FeatureSpec(n_axes=rec.n_axes, dt=1.0 / bot.rate_hz)
    for k in rec.trajectory_ids():
        sel = rec.trajectory == k
        ctx = bot.contexts(truth, k)
        oracle = OracleModel(spec, np.ones(bot.n_axes), robot=bot, payloads=ctx)
        X = np.hstack([truth.q[sel], truth.qd[sel], truth.qdd[sel]])
        assert np.max(oracle.residuals(X, truth.tau_clean[sel])) < 1e-8
        wrong = [(c[0] + 5.0, c[1], c[2])
                 for c in ctx]
        bad = OracleModel(spec, np.ones(bot.n_axes), robot=bot, payloads=wrong)
        assert np.max(bad.residuals(X, truth.tau_clean[sel])) > 0.5
    if style == "pick-place":
        assert len(bot.contexts(truth, 0)) == 2   # part held and released
    # sensors: the measurement differs from the clean torque, within a few % of effort
    err = np.abs(rec.tau - truth.tau_clean)
    assert np.all(err.max(axis=0) < 0.05 * bot.dynamics.effort)
    assert np.all(err.mean(axis=0) > 0)


def test_arm_same_seed_same_recording(pin):
    a, _ = robot("ur3-2").simulate(2, 3.0, seed=4)
    b, _ = robot("ur3-2").simulate(2, 3.0, seed=4)
    np.testing.assert_array_equal(a.tau, b.tau)
    np.testing.assert_array_equal(a.t, b.t)
    assert np.all(np.diff(a.t[a.trajectory == 0]) > 0)


def test_docs_quote_the_drawn_ranges():
    """docs/zoo.md lists every drawn range with the code's values."""
    from pathlib import Path

    from pwmp.models.sim.zoo import ARM_RANGES

    doc = (Path(__file__).resolve().parents[1] / "docs" / "zoo.md").read_text()
    for ranges in (FAMILY_RANGES, EFFECT_RANGES, ARM_RANGES):
        for key, (lo, hi) in ranges.items():
            assert f"| `{key}` | {lo:g} – {hi:g} |" in doc, key
