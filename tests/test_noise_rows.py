"""Where σ_a(x) is learned (FitConfig.noise_rows): on the first half of the held-out
trajectories, η on the other half (the default), or on the polynomial-fit rows, η on
every held-out calibration row."""

from __future__ import annotations

import copy

import numpy as np
import pytest
from pwmp.cli import main
from pwmp.models.core.calibration import calibrate_model
from pwmp.models.core.errors import PwmpError
from pwmp.models.core.modelfile import load_model
from pwmp.models.core.recording import save_recording
from pwmp.models.fit.fitting import FitConfig, calibration_split, fit_model, training_matrix
from pwmp.models.sim.simulate import simulate

FIT = {"degree": 2, "max_iter": 60, "jobs": 1, "axes": [1, 2]}


@pytest.fixture(scope="module")
def rec():
    # 16 trajectories of 30 s: 4 held out, 60 windows of 250 rows per half
    return simulate(16, 30.0, seed=4)


@pytest.fixture(scope="module")
def fits(rec):
    return {rows: fit_model(rec, FitConfig(**FIT, noise_rows=rows), calibrate=calibrate_model)
            for rows in ("calibration", "fit")}


def test_default_splits_the_calibration_trajectories(fits):
    assert FitConfig().noise_rows == "calibration"
    model = fits["calibration"]
    assert model.metadata["noise_scale"].startswith(
        "learned on the first half of the calibration trajectories")
    assert all(a.noise is not None for a in model.axes)


def test_fit_rows_learn_sigma_and_every_calibration_row_sets_eta(rec, fits):
    model = fits["fit"]
    assert model.metadata["noise_scale"].startswith("learned on the polynomial-fit rows")
    fit_ids, cal_ids = calibration_split(rec.trajectory_ids(), 0.25)
    Xf, tf, _ = training_matrix(rec.select_trajectories(fit_ids), model.features)
    Xc, tc, trc = training_matrix(rec.select_trajectories(cal_ids), model.features)
    again = calibrate_model(copy.deepcopy(model), Xc, tc, trc, noise_data=(Xf, tf))
    for a, b, c in zip(model.axes, again.axes, fits["calibration"].axes):
        assert np.array_equal(a.noise.table_, b.noise.table_)
        assert a.calibration == b.calibration
        # another σ(x) than the one learned on half the calibration rows
        assert not np.array_equal(a.noise.table_, c.noise.table_)
        # η on every calibration row: every complete window of the held-out rows
        assert a.calibration.eta.n_windows + a.calibration.eta.n_out_of_domain == (
            trc.size - np.unique(trc).size * (a.calibration.metric.window - 1))
        assert c.calibration.eta.n_windows < a.calibration.eta.n_windows


def test_bad_noise_rows_fail_in_one_line(rec):
    with pytest.raises(PwmpError, match="unknown noise_rows 'both'"):
        fit_model(rec, FitConfig(**FIT, noise_rows="both"), calibrate=calibrate_model)
    with pytest.raises(PwmpError, match="needs the calibration holdout"):
        fit_model(rec, FitConfig(**FIT, noise_rows="fit", calibration={"folds": 3}),
                  calibrate=calibrate_model)


def test_cli_fit_names_the_noise_rows(tmp_path, capsys):
    data = tmp_path / "h.csv"
    save_recording(simulate(8, 8.0, seed=5), data)
    out = tmp_path / "m.pwmp"
    assert main(["fit", str(data), "-o", str(out), "--degree", "2", "--max-iter", "60",
                 "--axes", "1"]) == 0
    text = capsys.readouterr().out
    m = load_model(out)
    assert m.metadata["fit_config"]["noise_rows"] == "calibration"
    assert f"noise scale σ(x) {m.metadata['noise_scale']}" in text
    assert main(["fit", str(data), "-o", str(out), "--degree", "2", "--max-iter", "60",
                 "--axes", "1", "--noise-rows", "fit"]) == 0
    assert "noise scale σ(x) learned on the polynomial-fit rows" in capsys.readouterr().out
    assert load_model(out).metadata["fit_config"]["noise_rows"] == "fit"
    with pytest.raises(SystemExit) as info:
        main(["fit", str(data), "-o", str(out), "--noise-rows", "both"])
    assert info.value.code == 2 and "--noise-rows" in capsys.readouterr().err
