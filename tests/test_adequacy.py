"""Too little data is said at fit time: in the model, the fit summary and ``pwmp info``."""

from __future__ import annotations

import contextlib
import io

import pytest

from pwmp.cli import main
from pwmp.models.core.calibration import calibrate_model
from pwmp.models.fit.adequacy import (
    MIN_CALIBRATION_WINDOWS,
    MIN_FIT_SECONDS,
    MIN_TRAJECTORIES_HOLDOUT,
    InsufficientDataWarning,
    data_warnings,
)
from pwmp.models.fit.fitting import FitConfig, fit_model
from pwmp.models.sim.simulate import simulate

DT, WINDOW = 0.004, 250


def _rows(seconds):
    return int(round(seconds / DT))


def test_enough_data_says_nothing():
    enough = MIN_CALIBRATION_WINDOWS * WINDOW
    assert data_warnings({"n_trajectories": 12, "n_samples": _rows(MIN_FIT_SECONDS)},
                         {"n_trajectories": 4, "n_samples": enough},
                         dt=DT, window=WINDOW) == []


def test_each_shortfall_is_one_line_naming_what_to_add():
    lines = data_warnings({"n_trajectories": 1, "n_samples": _rows(8.0)}, None,
                          dt=DT, window=WINDOW)
    assert len(lines) == 3
    assert f"at least {MIN_TRAJECTORIES_HOLDOUT} healthy trajectories" in lines[0]
    assert "(8.00 s) of calibration data" in lines[1] and "at least 12 s more" in lines[1]
    assert "fitted on 8.0 s" in lines[2]
    assert all("\n" not in line for line in lines)
    short_cal = data_warnings({"n_trajectories": 12, "n_samples": _rows(120)},
                              {"n_trajectories": 4, "n_samples": WINDOW * 5},
                              dt=DT, window=WINDOW)
    assert len(short_cal) == 1 and "5 complete metric windows" in short_cal[0]


def test_fit_on_one_short_trajectory_warns_and_records_it():
    with pytest.warns(InsufficientDataWarning) as record:
        model = fit_model(simulate(1, 8.0, seed=3),
                          FitConfig(degree=2, jobs=1, max_iter=100),
                          calibrate=calibrate_model)
    assert len(record) == 3
    assert model.metadata["data_warnings"] == [str(w.message) for w in record]


def test_fit_with_enough_data_has_no_warnings(recwarn):
    model = fit_model(simulate(8, 30.0, seed=3), FitConfig(degree=2, jobs=1, max_iter=100),
                      calibrate=calibrate_model)
    assert "data_warnings" not in model.metadata
    assert not [w for w in recwarn if issubclass(w.category, InsufficientDataWarning)]


def _run(argv):
    out = io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(io.StringIO()):
        assert main(argv) == 0
    return out.getvalue()


def test_fit_summary_and_info_say_it(tmp_path):
    from pwmp.models.core.recording import save_recording

    save_recording(simulate(1, 8.0, seed=3), tmp_path / "small.csv")
    summary = _run(["fit", str(tmp_path / "small.csv"), "-o", str(tmp_path / "m.pwmp"),
                    "--degree", "2", "--max-iter", "100", "--jobs", "1"])
    assert "η calibrated on the same rows" in summary
    assert summary.count("warning: ") == 3
    info = _run(["info", str(tmp_path / "m.pwmp")])
    assert info.count("warning: ") == 3 and "η from     the training rows" in info


def test_short_calibration_names_what_is_missing_never_a_target_already_reached():
    # 20 s at 250 Hz minus the stencil's edges: 4 994 rows, 19 windows of 250
    lines = data_warnings({"n_trajectories": 6, "n_samples": 20000},
                          {"n_trajectories": 1, "n_samples": 4994}, dt=0.004, window=250)
    assert len(lines) == 1
    assert "4994 rows (19.98 s)" in lines[0] and "19 complete metric windows" in lines[0]
    assert "record at least 0.1 s more" in lines[0]
