"""The built-in SCARA simulator: determinism, dynamics consistency, oracle, CLI."""

from __future__ import annotations

import numpy as np
import pytest

import pwmp.cli
from pwmp.models.core.recording import load_recording, median_dt
from pwmp.models.sim.simulate import (
    PAYLOADS_KG,
    ScaraParams,
    ScaraRobot,
    oracle_residual,
    simulate,
    simulate_with_truth,
)

ROBOT = ScaraRobot()


@pytest.fixture(scope="module")
def sim():
    return simulate_with_truth(n_trajectories=4, duration=12.0, seed=3)


def _x(truth_or_rec_q, qd, qdd):
    return np.hstack([truth_or_rec_q, qd, qdd])


# ------------------------------------------------------------------ recording

def test_shapes_and_rate(sim):
    rec, truth = sim
    assert rec.n_axes == 4 and rec.n_samples == 4 * 3000
    assert list(rec.trajectory_ids()) == [0, 1, 2, 3]
    for s in rec.segments():
        assert rec.t[s][0] == 0.0
        assert np.allclose(np.diff(rec.t[s]), 1 / 250)
    assert median_dt(rec) == pytest.approx(0.004)
    assert rec.qd is None and rec.qdd is None and rec.fault is None
    assert truth.payload_kg.shape == (4,)
    assert set(truth.payload_kg) <= set(PAYLOADS_KG)
    for a in (truth.q, truth.qd, truth.qdd, truth.tau_clean):
        assert a.shape == (rec.n_samples, 4)


def test_deterministic_per_seed(sim):
    rec, truth = sim
    rec2, truth2 = simulate_with_truth(n_trajectories=4, duration=12.0, seed=3)
    for name in ("t", "q", "tau", "trajectory"):
        assert np.array_equal(getattr(rec, name), getattr(rec2, name))
    assert np.array_equal(truth.payload_kg, truth2.payload_kg)
    other = simulate(n_trajectories=4, duration=12.0, seed=4)
    assert not np.array_equal(rec.q, other.q)
    assert not np.array_equal(rec.tau, other.tau)


def test_trajectories_depend_only_on_seed_and_index(sim):
    rec, _ = sim
    short = simulate(n_trajectories=2, duration=12.0, seed=3)
    assert np.array_equal(short.q, rec.q[: short.n_samples])
    assert np.array_equal(short.tau, rec.tau[: short.n_samples])


def test_quantised_positions(sim):
    rec, truth = sim
    res = np.asarray(ScaraParams().encoder_resolution)
    assert np.all(np.abs(rec.q - truth.q) <= res / 2 + 1e-15)
    steps = rec.q / res
    assert np.allclose(steps, np.round(steps), atol=1e-6)


def test_motion_within_limits_and_smooth(sim):
    rec, truth = sim
    p = ScaraParams()
    assert np.all(truth.q >= np.asarray(p.q_min)) and np.all(truth.q <= np.asarray(p.q_max))
    assert np.all(np.abs(truth.qd) <= np.asarray(p.v_max) + 1e-9)
    assert np.all(np.abs(truth.qdd) <= np.asarray(p.a_max) + 1e-9)
    for s in rec.segments():       # q̇, q̈ consistent with q (trapezoid rule), no jumps
        dq = np.diff(truth.q[s], axis=0) * 250
        assert np.abs(dq - 0.5 * (truth.qd[s][1:] + truth.qd[s][:-1])).max() < 0.02
        dv = np.diff(truth.qd[s], axis=0) * 250
        assert np.abs(dv - 0.5 * (truth.qdd[s][1:] + truth.qdd[s][:-1])).max() < 0.5


def test_every_axis_rests_and_moves(sim):
    _, truth = sim
    rest = np.mean(truth.qd == 0.0, axis=0)
    assert np.all(rest > 0.1) and np.all(rest < 0.9)
    # some axes move while others hold
    moving = truth.qd != 0.0
    assert np.any(moving.any(axis=1) & ~moving.all(axis=1))


def test_torque_magnitudes(sim):
    _, truth = sim
    p99 = np.percentile(np.abs(truth.tau_clean), 99, axis=0)
    assert 10 < p99[0] < 150 and 5 < p99[1] < 80   # tens of N·m
    assert 20 < p99[2] < 150                        # tens of N
    assert 0.1 < p99[3] < 5                         # ~1 N·m


def test_noise_level(sim):
    rec, truth = sim
    std = (rec.tau - truth.tau_clean).std(axis=0)
    assert np.allclose(std, ScaraParams().noise_std, rtol=0.1)


# ------------------------------------------------------------------ dynamics

def test_zero_motion_is_gravity_on_axis_3_only():
    rng = np.random.default_rng(0)
    q = rng.uniform(-2, 2, (20, 4))
    zero = np.zeros_like(q)
    p = ScaraParams()
    for mp in PAYLOADS_KG:
        tau = ROBOT.inverse_dynamics(q, zero, zero, mp)
        assert np.allclose(tau[:, [0, 1, 3]], 0.0, atol=1e-12)
        assert np.allclose(tau[:, 2], (p.m3 + p.m4 + mp) * p.g)


def test_payload_changes_axes_1_2_3():
    rng = np.random.default_rng(1)
    q, qd, qdd = (rng.normal(size=(50, 4)) for _ in range(3))
    diff = np.abs(ROBOT.inverse_dynamics(q, qd, qdd, 4.0)
                  - ROBOT.inverse_dynamics(q, qd, qdd, 0.0))
    assert np.all(diff[:, :3].min(axis=0) > 1e-3)
    assert np.any(diff[:, 3] > 1e-4)          # axis 4: through the payload inertia


def test_payload_array_matches_scalar():
    rng = np.random.default_rng(2)
    q, qd, qdd = (rng.normal(size=(6, 4)) for _ in range(3))
    mp = np.array([0.0, 2.0, 4.0, 4.0, 2.0, 0.0])
    rows = np.vstack([ROBOT.inverse_dynamics(q[i], qd[i], qdd[i], mp[i]) for i in range(6)])
    assert np.allclose(ROBOT.inverse_dynamics(q, qd, qdd, mp), rows)


def _mass_matrix(q, mp):
    """M(q) column by column: ID(q, 0, e_j) − ID(q, 0, 0) (exact: ID is linear in q̈)."""
    zero = np.zeros(4)
    base = ROBOT.inverse_dynamics(q, zero, zero, mp)
    return np.column_stack([ROBOT.inverse_dynamics(q, zero, np.eye(4)[j], mp) - base
                            for j in range(4)])


@pytest.mark.parametrize("seed", range(5))
def test_mass_matrix_symmetric_positive_definite(seed):
    rng = np.random.default_rng(seed)
    q = rng.uniform(-3, 3, 4)
    for mp in PAYLOADS_KG:
        m = _mass_matrix(q, mp)
        assert np.allclose(m, m.T, atol=1e-12)
        assert np.linalg.eigvalsh(m).min() > 0
        q_shift = q.copy()
        q_shift[[0, 2, 3]] += rng.normal(size=3)  # M depends on q2 only
        assert np.allclose(_mass_matrix(q_shift, mp), m)


def test_energy_balance_along_a_motion():
    """Without friction and gravity, ∫ q̇·τ dt equals the change of ½ q̇ᵀM q̇."""
    params = ScaraParams(viscous=(0, 0, 0, 0), coulomb=(0, 0, 0, 0), static=(0, 0, 0, 0),
                         g=0.0)
    robot = ScaraRobot(params)
    t = np.linspace(0.0, 2.0, 20001)
    w = np.array([1.3, -0.7, 2.1, 3.0])
    amp = np.array([0.8, 1.1, 0.05, 1.5])
    q = amp * np.sin(np.outer(t, w))
    qd = amp * w * np.cos(np.outer(t, w))
    qdd = -amp * w**2 * np.sin(np.outer(t, w))
    tau = robot.inverse_dynamics(q, qd, qdd, 2.0)
    power = np.sum(tau * qd, axis=1)
    work = np.sum(0.5 * (power[1:] + power[:-1]) * np.diff(t))
    zero = np.zeros(4)

    def kinetic(i):
        m = np.column_stack([robot.inverse_dynamics(q[i], zero, np.eye(4)[j], 2.0)
                             for j in range(4)])
        return 0.5 * qd[i] @ m @ qd[i]

    assert work == pytest.approx(kinetic(-1) - kinetic(0), rel=1e-6, abs=1e-6)


def test_friction_is_odd_and_smooth():
    v = np.linspace(-1, 1, 2001)[:, None] * np.ones(4)
    f = ROBOT.friction(v)
    assert np.allclose(f, -ROBOT.friction(-v))
    assert np.allclose(ROBOT.friction(np.zeros(4)), 0.0)
    p = ScaraParams()
    big = ROBOT.friction(np.full(4, 10.0))
    assert np.allclose(big, np.asarray(p.viscous) * 10 + np.asarray(p.coulomb), rtol=1e-6)


# ------------------------------------------------------------------ oracle

def test_oracle_is_zero_on_exact_data(sim):
    _, truth = sim
    e = oracle_residual(ROBOT, _x(truth.q, truth.qd, truth.qdd), truth.tau_clean)
    assert e.shape == truth.q.shape
    assert np.abs(e).max() < 1e-9


def test_oracle_is_of_the_order_of_the_noise(sim):
    rec, truth = sim
    x = _x(truth.q, truth.qd, truth.qdd)
    e = oracle_residual(ROBOT, x, rec.tau)
    noise = np.abs(rec.tau - truth.tau_clean)
    assert np.all(e <= noise + 1e-9)         # the true payload is one of the candidates
    std = np.asarray(ScaraParams().noise_std)
    mean = e.mean(axis=0) / std
    assert np.all(mean[:3] > 0.3) and np.all(mean < 0.85)   # E|N(0,1)| ≈ 0.80


def test_oracle_with_wrong_payload_set_is_large(sim):
    _, truth = sim
    x = _x(truth.q, truth.qd, truth.qdd)
    wrong = oracle_residual(ROBOT, x, truth.tau_clean, payloads=(10.0,))
    assert np.median(wrong[:, 2]) > 10


def test_oracle_rejects_bad_shapes():
    with pytest.raises(ValueError):
        oracle_residual(ROBOT, np.zeros((3, 8)), np.zeros((3, 4)))


# ------------------------------------------------------------------ CLI

@pytest.fixture
def cli(monkeypatch):
    """pwmp.cli.main restricted to this module's verbs (others may not exist yet)."""
    monkeypatch.setattr(pwmp.cli, "VERBS", {k: pwmp.cli.VERBS[k]
                                              for k in ("simulate", "inject")})
    return pwmp.cli.main


def test_cli_simulate(cli, tmp_path, capsys):
    out = tmp_path / "sim.csv.gz"
    code = cli(["simulate", str(out), "--trajectories", "3", "--seed", "5",
                "--duration", "4"])
    assert code == 0
    captured = capsys.readouterr()
    assert "3 trajectories" in captured.err
    assert str(out) in captured.out and "3000 rows" in captured.out
    rec = load_recording(out, n_axes=4)
    ref = simulate(n_trajectories=3, duration=4.0, seed=5)
    assert np.array_equal(rec.q, ref.q) and np.array_equal(rec.tau, ref.tau)


def test_cli_simulate_bad_input(cli, tmp_path, capsys):
    code = cli(["simulate", str(tmp_path / "no" / "such" / "dir.csv"),
                "--trajectories", "1", "--duration", "1"])
    assert code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err[-1].startswith("pwmp simulate:") and "cannot write" in err[-1]
    with pytest.raises(SystemExit) as info:
        cli(["simulate", str(tmp_path / "x.csv"), "--trajectories", "0"])
    assert info.value.code == 2
