"""The automatic derivative half width (models/core/derivative_window.py): the noise
estimate, the MSE rule against the exact q̈, and its use by fit_model and pwmp fit."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from pwmp.models.core.derivative_window import auto_half_width, mse_curves, noise_std
from pwmp.models.core.errors import PwmpError
from pwmp.models.core.features import apply_stencil, savgol_stencils
from pwmp.models.fit.fitting import FitConfig

DT = 0.004


def _motion(n_traj=4, seconds=8.0, amp=1.0, freq=0.4, quantum=0.0, seed=0, velocity=False):
    """Smooth multi-sine positions (2 axes; ``velocity``: their q̇ instead), optionally
    quantised, with the exact q̈."""
    rng = np.random.default_rng(seed)
    t = np.arange(round(seconds / DT)) * DT
    w = 2 * np.pi * freq * np.array([1.0, 1.7, 2.9])          # rad/s of three sines
    gain = 1.0 / (1.0 + np.arange(3))
    qs, qdds, traj = [], [], []
    for k in range(n_traj):
        ph = rng.uniform(0, 2 * np.pi, (3, 2))                 # per sine and axis
        arg = w[None, :, None] * t[:, None, None] + ph[None]   # (T, 3, 2)
        q = (amp * np.einsum("j,tja->ta", gain * w, np.cos(arg)) if velocity
             else amp * np.einsum("j,tja->ta", gain, np.sin(arg)))
        qdd = -amp * np.einsum("j,tja->ta", gain * w ** 2, np.sin(arg))
        qs.append(np.round(q / quantum) * quantum if quantum else q)
        qdds.append(qdd)
        traj.append(np.full(t.size, k))
    return np.vstack(qs), np.concatenate(traj), np.vstack(qdds)


def _true_best(q, traj, qdd, hs, derivative=2):
    rel = []
    for h in hs:
        c2 = savgol_stencils(int(h), 3)[derivative - 1] / DT ** derivative
        err = []
        for k in np.unique(traj):
            m = traj == k
            est = apply_stencil(q[m], c2)
            err.append((est - qdd[m][h:h + est.shape[0]]) ** 2)
        rel.append(np.mean(np.vstack(err), axis=0))
    rel = np.array(rel)
    return int(hs[np.argmin((rel / rel.min(axis=0)).sum(axis=1))])


def test_noise_estimate_recovers_white_noise_on_a_smooth_motion():
    q, traj, _ = _motion()
    rng = np.random.default_rng(1)
    sigma = np.array([1e-4, 3e-4])
    est = noise_std(q + rng.normal(0, 1, q.shape) * sigma, traj)
    np.testing.assert_allclose(est, sigma, rtol=0.05)


def test_coarser_encoders_get_a_longer_stencil():
    fine = auto_half_width(*_motion(quantum=1e-6)[:2], DT)
    coarse = auto_half_width(*_motion(quantum=1e-4)[:2], DT)
    assert coarse > fine


@pytest.mark.parametrize("quantum", [2e-5, 1e-4, 4e-4])
def test_auto_half_width_is_near_the_exact_optimum(quantum):
    q, traj, qdd = _motion(quantum=quantum)
    hs, mse = mse_curves(q, traj, DT)
    h = auto_half_width(q, traj, DT)
    best = _true_best(q, traj, qdd, hs)
    assert abs(h - best) <= max(1, round(0.25 * best))


@pytest.mark.parametrize("noise", [1e-4, 1e-3])
def test_auto_half_width_from_measured_velocities_is_near_the_exact_optimum(noise):
    qd, traj, qdd = _motion(velocity=True)
    qd = qd + np.random.default_rng(2).normal(0, noise, qd.shape)
    hs, _ = mse_curves(qd, traj, DT, derivative=1)
    h = auto_half_width(qd, traj, DT, derivative=1)
    best = _true_best(qd, traj, qdd, hs, derivative=1)
    assert abs(h - best) <= max(1, round(0.25 * best))


def test_auto_half_width_stays_inside_its_bounds():
    q, traj, _ = _motion(quantum=5e-3)      # very coarse: the longest stencil allowed
    assert auto_half_width(q, traj, DT, max_half_s=0.05) <= round(0.05 / DT)
    assert auto_half_width(q, traj, DT) >= 2


def test_too_short_trajectories_are_refused_in_one_line():
    q, traj, _ = _motion(seconds=0.1)
    with pytest.raises(PwmpError, match="shorter than"):
        auto_half_width(q, traj, DT)


def test_fit_config_chooses_h_from_the_recording_by_default():
    from pwmp.models.sim.simulate import simulate

    cfg = FitConfig()
    assert cfg.derivative_auto and cfg.half_width == 0
    rec = simulate(3, 10.0, seed=0)
    spec = cfg.feature_spec(rec.n_axes, 0.004, rec)
    assert spec.half_width == auto_half_width(rec.q, rec.trajectory, 0.004)
    with_qd = replace(rec, qd=np.gradient(rec.q, 0.004, axis=0))   # a measured q̇
    assert cfg.feature_spec(rec.n_axes, 0.004, with_qd).half_width == auto_half_width(
        with_qd.qd, rec.trajectory, 0.004, derivative=1)
    with pytest.raises(PwmpError, match="needs the recording"):
        cfg.feature_spec(rec.n_axes, 0.004)
    assert FitConfig(half_width=5).feature_spec(4, 0.004).half_width == 5   # samples win
    off = FitConfig(derivative_auto=False, derivative_window_s=0.04)
    assert off.feature_spec(4, 0.004).half_width == 5                     # then seconds


def test_pwmp_fit_derivative_window_auto_sets_the_auto_rule():
    import argparse

    from pwmp.cli import fit as fit_cli

    parser = argparse.ArgumentParser()
    fit_cli.add_arguments(parser)
    args = parser.parse_args(["x.csv", "-o", "m.pwmp", "--derivative-window", "auto"])
    assert fit_cli._features_given(args) == {"half_width": 0, "derivative_auto": True}
    args = parser.parse_args(["x.csv", "-o", "m.pwmp", "--derivative-window", "0.05"])
    assert fit_cli._features_given(args) == {"half_width": 0, "derivative_window_s": 0.05,
                                             "derivative_auto": False}
