"""The floor of the noise scale σ(x) as a calibration setting (``CalibrationConfig.
noise_floor``): stored, read back, and applied by ``calibrate_model``."""

import numpy as np
import pytest
from pwmp.models.core.calibration import NOISE_MIN_WINDOWS, calibrate_model, noise_split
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
    # windows of 50 rows: each half of the 4 trajectories holds enough of them
    calibrate_model(model, X, tau, traj, CalibrationConfig(window=50, noise_floor=floor))
    assert model.metadata["noise_scale"].startswith("learned")
    learned = [a.noise for a in model.axes if a.noise is not None]
    assert learned, "no axis learned a noise scale"
    for ns in learned:
        assert ns.floor == floor
        assert ns.table_.min() >= floor * ns.global_ * (1 - 1e-12)
    if floor == 1.0:    # σ never below the global scale: no bin amplifies e
        assert all(np.all(ns.table_ >= ns.global_ * (1 - 1e-12)) for ns in learned)


def test_noise_split_needs_enough_windows_in_each_half():
    window = 10
    enough = np.repeat(np.arange(4), NOISE_MIN_WINDOWS * window // 2)  # 2 trajs a half
    first, rest = noise_split(enough, window)
    assert set(enough[first]) == {0, 1} and set(enough[rest]) == {2, 3}
    short = enough[enough != 3]           # the second half loses a trajectory
    assert noise_split(short, window) is None
    one = np.zeros(NOISE_MIN_WINDOWS * window, dtype=int)
    first, rest = noise_split(one, window)   # one trajectory: both on it
    assert first.all() and rest.all()
    assert noise_split(one[:-1], window) is None


def test_short_calibration_data_calibrate_eta_on_e_itself(fitted):
    model, X, tau, traj = fitted
    # windows of 250 rows: 8 per 8 s trajectory at 250 Hz, 16 per half: too few
    calibrate_model(model, X, tau, traj, CalibrationConfig())
    assert all(a.noise is None for a in model.axes)
    assert model.metadata["noise_scale"].startswith("not learned")
    # η from every row: as many M instants as the rows minus each warm-up
    cal = next(a.calibration for a in model.axes if a.calibration.calibrated)
    n_traj = np.unique(traj).size
    assert cal.eta.n_windows + cal.eta.n_out_of_domain >= traj.size - n_traj * 250
