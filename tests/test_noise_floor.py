"""The floor of the noise scale σ(x) as a calibration setting (``CalibrationConfig.
noise_floor``): stored, read back, and applied by ``calibrate_model``."""

import numpy as np
import pytest

from pwmp.models.core.calibration import calibrate_model
from pwmp.models.core.records import CalibrationConfig
from pwmp.models.fit.fitting import FitConfig, fit_model, training_matrix
from pwmp.models.sim.simulate import simulate


def test_noise_floor_round_trips_and_old_files_mean_the_old_floor():
    cfg = CalibrationConfig(noise_floor=0.6)
    assert CalibrationConfig.from_dict(cfg.to_dict()) == cfg
    # a file written before the key: the floor it was calibrated with, 0.25
    legacy = {k: v for k, v in cfg.to_dict().items() if k != "noise_floor"}
    assert CalibrationConfig.from_dict(legacy).noise_floor == 0.25
    assert "noise_floor" not in CalibrationConfig(noise_floor=0.25).to_dict()


@pytest.fixture(scope="module")
def fitted():
    rec = simulate(4, 8.0, seed=3)
    model = fit_model(rec, FitConfig(th=0.4))
    X, tau, traj = training_matrix(rec, model.features)
    return model, X, tau, traj


@pytest.mark.parametrize("floor", [0.25, 1.0])
def test_calibrate_model_applies_the_floor(fitted, floor):
    model, X, tau, traj = fitted
    calibrate_model(model, X, tau, traj, CalibrationConfig(noise_floor=floor))
    learned = [a.noise for a in model.axes if a.noise is not None]
    assert learned, "no axis learned a noise scale"
    for ns in learned:
        assert ns.floor == floor
        assert ns.table_.min() >= floor * ns.global_ * (1 - 1e-12)
    if floor == 1.0:    # σ never below the global scale: no bin amplifies e
        assert all(np.all(ns.table_ >= ns.global_ * (1 - 1e-12)) for ns in learned)
