"""The metric window of eq. (1) may be given as a time: ``CalibrationConfig.window_s``
seconds at the recording's rate instead of ``window`` samples (250 samples are 0.25 s
at 1 kHz and 2.5 s at 100 Hz)."""

from __future__ import annotations

import numpy as np
import pytest
from pwmp.cli import main
from pwmp.models.core.calibration import calibrate_axis, calibrate_model
from pwmp.models.core.errors import PwmpError
from pwmp.models.core.modelfile import load_model
from pwmp.models.core.recording import save_recording
from pwmp.models.core.records import AxisCalibration, CalibrationConfig
from pwmp.models.fit.fitting import FitConfig, fit_model, training_matrix
from pwmp.models.sim.simulate import simulate


@pytest.mark.parametrize("rate, samples", [(100.0, 100), (250.0, 250), (1000.0, 1000),
                                           (333.0, 333)])
def test_a_window_in_seconds_is_converted_at_every_rate(rate, samples):
    cfg = CalibrationConfig(window_s=1.0).resolved(1.0 / rate)
    assert (cfg.window, cfg.window_s) == (samples, 0.0)


def test_samples_stand_without_a_time_and_bad_values_fail_in_one_line():
    d = CalibrationConfig()
    assert d.window_s == 0.0 and d.resolved(0.001) is d
    assert CalibrationConfig(window=40, window_s=0.5).resolved(0.004).window == 125
    assert CalibrationConfig(window_s=1e-6).resolved(0.004).window == 1   # at least one
    with pytest.raises(PwmpError, match="positive time"):
        CalibrationConfig(window_s=-1.0).resolved(0.004)
    with pytest.raises(PwmpError, match="sample period"):
        CalibrationConfig(window_s=1.0).resolved(0.0)


def test_file_map_keeps_old_files_and_drops_the_time_once_resolved():
    old = {"metric": "mean", "window": 250, "fa": 0.01, "r": 2, "method": "eq2",
           "quantile": 0.999, "noise_scale": True}
    assert CalibrationConfig.from_dict(old).to_dict() == old      # same map, same id
    assert CalibrationConfig().to_dict() == old
    assert CalibrationConfig(window_s=2.0).to_dict()["window_s"] == 2.0
    assert "window_s" not in CalibrationConfig(window_s=2.0).resolved(0.01).to_dict()
    rec = AxisCalibration(config=CalibrationConfig(window_s=2.0))
    assert AxisCalibration.from_dict(rec.to_dict()) == rec


def test_an_unresolved_window_is_a_callers_slip_not_a_calibration_error():
    cand = np.random.default_rng(0).exponential(0.1, (600, 1))
    with pytest.raises(ValueError, match="resolved"):
        calibrate_axis(cand, np.zeros(600), CalibrationConfig(window_s=1.0))


def test_calibration_converts_the_time_at_the_models_rate():
    rec = simulate(4, 8.0, seed=3, rate_hz=125.0)
    model = fit_model(rec, FitConfig(degree=2, max_iter=60, jobs=1, axes=[1, 2]))
    X, tau, traj = training_matrix(rec, model.features)
    calibrate_model(model, X, tau, traj, CalibrationConfig(window_s=0.4))
    assert {a.calibration.metric.window for a in model.axes} == {50}
    assert {a.calibration.config.window for a in model.axes} == {50}
    calibrate_model(model, X, tau, traj)          # the model's own config: 250 samples
    assert {a.calibration.metric.window for a in model.axes} == {250}


def test_cli_fit_takes_the_window_in_seconds(tmp_path, capsys):
    data = tmp_path / "h.csv"
    save_recording(simulate(4, 8.0, seed=5), data)
    out = tmp_path / "m.pwmp"
    assert main(["fit", str(data), "-o", str(out), "--degree", "2", "--max-iter", "60",
                 "--axes", "1", "--window-s", "0.2"]) == 0
    capsys.readouterr()
    m = load_model(out)
    assert m.metadata["fit_config"]["calibration"] == {"window_s": 0.2}
    assert m.axes[0].calibration.metric.window == 50       # 0.2 s at 250 Hz
    assert main(["fit", str(data), "-o", str(out), "--degree", "2", "--max-iter", "60",
                 "--axes", "1", "--window", "50", "--window-s", "0.4"]) == 0
    capsys.readouterr()
    assert load_model(out).axes[0].calibration.metric.window == 100   # the time wins
    with pytest.raises(SystemExit) as info:
        main(["fit", str(data), "-o", str(out), "--window-s", "-1"])
    assert info.value.code == 2 and "--window-s" in capsys.readouterr().err


def test_a_bad_window_in_the_fit_config_fails_before_the_fit():
    rec = simulate(4, 8.0, seed=5)
    for bad in (-1.0, "half a second"):
        with pytest.raises(PwmpError, match="positive time"):
            fit_model(rec, FitConfig(degree=2, max_iter=60, axes=[1],
                                     calibration={"window_s": bad}),
                      calibrate=calibrate_model)


def test_auto_scoring_converts_the_time_at_the_models_rate():
    from pwmp.models.fit.autotune import calibrate_metrics

    rec = simulate(4, 8.0, seed=3, rate_hz=125.0)
    model = fit_model(rec, FitConfig(degree=2, max_iter=60, jobs=1, axes=[1]))
    cals = calibrate_metrics(model, rec, ["mean", "count"], CalibrationConfig(window_s=0.4))
    assert {c.metric.window for v in cals.values() for c in v} == {50}
