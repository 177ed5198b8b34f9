"""The oracle residual generator: exact dynamics, PwmpModel's candidate_errors contract."""

from __future__ import annotations

import numpy as np
import pytest

from pwmp.models.core.pipeline import detect_recording
from pwmp.models.core.calibration import CalibrationConfig, calibrate_model
from pwmp.models.core.errors import PwmpError
from pwmp.models.core.features import FeatureSpec
from pwmp.models.fit.fitting import training_matrix
from pwmp.models.sim.oracle import OracleModel
from pwmp.models.sim.simulate import PAYLOADS_KG, oracle_residual, simulate_with_truth


@pytest.fixture(scope="module")
def sim():
    return simulate_with_truth(3, 4.0, seed=7)


def _oracle(rec):
    return OracleModel.from_recording(rec)


def test_exact_noise_free_data_min_candidate_is_zero(sim):
    rec, truth = sim
    oracle = _oracle(rec)
    X = np.hstack([truth.q, truth.qd, truth.qdd])
    cand = oracle.candidate_errors(X, truth.tau_clean)
    for c in cand:
        e = np.nanmin(c, axis=1)
        assert np.max(e) < 1e-9
    # the candidate of the true payload is the zero one
    true_p = truth.payload_kg[rec.trajectory]
    for c in cand:
        k = np.array([PAYLOADS_KG.index(p) for p in true_p])
        assert np.max(c[np.arange(c.shape[0]), k]) < 1e-9


def test_shapes_and_contract(sim):
    rec, _ = sim
    oracle = _oracle(rec)
    X, tau, _ = training_matrix(rec, oracle.features)
    cand = oracle.candidate_errors(X, tau)
    assert len(cand) == 4 == oracle.n_axes
    for c in cand:
        assert c.shape == (X.shape[0], len(PAYLOADS_KG))
        assert np.all(np.isfinite(c)) and np.all(c >= 0)
    assert oracle.residuals(X, tau).shape == (X.shape[0], 4)
    Xbad = X.copy()
    Xbad[0, 3] = np.nan
    assert np.all(np.isnan(oracle.candidate_errors(Xbad, tau)[2][0]))
    with pytest.raises(PwmpError):
        oracle.candidate_errors(X[:, :5], tau)
    with pytest.raises(PwmpError):
        oracle.candidate_errors(X, tau[:, :2])


def test_units_normalised_torque(sim):
    rec, truth = sim
    oracle = _oracle(rec)
    X = np.hstack([truth.q, truth.qd, truth.qdd])
    shift = np.array([0.05, 0.1, 0.2, 0.3])
    tau = truth.tau_clean + shift * np.array([a.y_scale for a in oracle.axes])
    e = oracle.residuals(X, tau)
    # min over payloads can only be smaller than the true-payload error
    assert np.all(e <= shift + 1e-9)
    # on the axes whose torque does not depend on the payload much, close to the shift
    cand = oracle.candidate_errors(X, tau)
    true_k = np.array([PAYLOADS_KG.index(p) for p in truth.payload_kg[rec.trajectory]])
    for a, c in enumerate(cand):
        np.testing.assert_allclose(c[np.arange(c.shape[0]), true_k], shift[a],
                                   rtol=1e-9)
    # agrees with the simulator's oracle_residual up to the scale
    raw = oracle_residual(oracle.robot, X, tau)
    scale = np.array([a.y_scale for a in oracle.axes])
    np.testing.assert_allclose(e, raw / scale, rtol=1e-12)


def test_from_model_shares_scale_and_features(sim):
    _rec, _ = sim

    class _Axis:
        def __init__(self, axis, y_scale):
            self.axis, self.y_scale = axis, y_scale

    class _Model:
        def __init__(self):
            self.features = FeatureSpec(n_axes=4, dt=0.004)
            self.axes = [_Axis(k, 1.0 + k) for k in range(1, 5)]
            self.n_axes = 4
            self.model_id = "abc"

    model = _Model()
    o = OracleModel.from_model(model)
    assert [a.y_scale for a in o.axes] == [2.0, 3.0, 4.0, 5.0]
    assert o.features is model.features
    assert o.model_id == "oracle:abc"


def test_scored_by_the_same_calibration_and_detector(sim):
    rec, _ = sim
    oracle = _oracle(rec)
    X, tau, traj = training_matrix(rec, oracle.features)
    calibrate_model(oracle, X, tau, traj, CalibrationConfig(window=100))
    assert all(a.calibration.calibrated for a in oracle.axes)
    report, M, _ratio, rows = detect_recording(oracle, rec)
    assert M.shape == (rows.size, 4)
    assert report["model_id"] == oracle.model_id
