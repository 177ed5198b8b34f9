"""Cross-fitted calibration of η (pwmp.models.fit.crossfit) and its options on `pwmp fit`.

A real small fit (simulated SCARA, degree 2): every trajectory's calibration residual
comes from a model that was not fitted on it, the kept model is fitted on all of them,
and the rule, its parameters and the folds are stored in the model.
"""

from __future__ import annotations

import numpy as np
import pytest

from pwmp.cli import main
from pwmp.models.core.calibration import calibrate_axis, calibrate_model, eta_rule
from pwmp.models.core.errors import PwmpError
from pwmp.models.core.modelfile import load_model
from pwmp.models.core.polyset import min_candidate
from pwmp.models.core.recording import save_recording
from pwmp.models.core.records import CalibrationConfig
from pwmp.models.fit.crossfit import fold_of, n_folds, out_of_fold
from pwmp.models.fit.fitting import FitConfig, fit_model, training_matrix
from pwmp.models.sim.simulate import simulate

FIT = dict(degree=2, max_iter=150, jobs=1)


@pytest.fixture(scope="module")
def rec():
    return simulate(6, 8.0, seed=5)


@pytest.fixture(scope="module")
def crossfitted(rec):
    """(final model, rows, out-of-fold candidates, [(training ids, fold model)])."""
    cfg = FitConfig(**FIT, calibration={"folds": 3})
    fits = []

    def fit(r, c):
        m = fit_model(r, c)
        fits.append((r.trajectory_ids(), m))
        return m

    model = fit_model(rec, cfg)
    X, tau, traj = training_matrix(rec, model.features)
    cands = out_of_fold(model, rec, X, tau, traj, cfg, 3, fit)
    return model, (X, tau, traj), cands, fits


def test_folds_follow_the_config_and_the_data():
    cfg = FitConfig(calibration={"folds": 4})
    assert (n_folds(cfg, 10), n_folds(cfg, 3), n_folds(cfg, 1)) == (4, 3, 0)
    assert n_folds(FitConfig(calibration={"folds": 1}), 10) == 0
    assert n_folds(FitConfig(), 10) == CalibrationConfig.folds
    assert fold_of(np.array([7, 3, 9, 1, 5]), 2).tolist() == [0, 1, 0, 1, 0]


def test_every_row_is_scored_by_a_model_not_fitted_on_its_trajectory(rec, crossfitted):
    model, (X, tau, traj), cands, fits = crossfitted
    ids = rec.trajectory_ids()
    assert len(fits) == 3
    seen = set()
    for train_ids, fm in fits:
        held = np.setdiff1d(ids, train_ids)
        assert held.size == 2 and not seen & set(held.tolist())
        seen |= set(held.tolist())
        rows = np.isin(traj, held)
        for a, b, c in zip(model.axes, fm.axes, cands):
            own = fm.candidate_errors(X[rows], tau[rows])[a.axis - 1]
            np.testing.assert_allclose(c[rows][:, :own.shape[1]],
                                       own * b.y_scale / a.y_scale)
            assert np.isnan(c[rows][:, own.shape[1]:]).all()   # padding: no candidate
    assert seen == set(ids.tolist())
    # out of fold is out of sample: larger residuals than the kept model's own
    oof = np.nanmean(np.column_stack([min_candidate(c) for c in cands]), axis=0)
    own = np.nanmean(model.residuals(X, tau), axis=0)
    assert (oof > own).all(), (oof, own)
    meta = model.metadata["calibration_data"]
    assert (meta["folds"], meta["n_trajectories"], meta["n_samples"]) == (3, 6, X.shape[0])


def test_fold_models_are_fitted_on_the_kept_models_stencil(rec, crossfitted):
    # the fold models are evaluated on the kept model's X: whatever h the derivative
    # rule would pick on a fold's rows, they get the kept model's
    model, (X, tau, traj), _, _ = crossfitted
    asked = []

    def fit(r, c):
        asked.append(c)
        return model

    out_of_fold(model, rec, X, tau, traj, FitConfig(**FIT), 3, fit)
    assert FitConfig().half_width == 0 and FitConfig().derivative_auto
    assert [c.half_width for c in asked] == [model.features.half_width] * 3


def test_fit_model_calibrates_on_the_out_of_fold_residuals(rec, crossfitted):
    """fit_model with folds: the kept model sees every trajectory, and its η is
    calibrate_model on the out-of-fold candidates (the same records, bit for bit)."""
    model, (X, tau, traj), cands, _ = crossfitted
    cfg = FitConfig(**FIT, calibration={"folds": 3})
    fitted = fit_model(rec, cfg, calibrate=calibrate_model)
    assert fitted.metadata["training"]["n_trajectories"] == 6
    assert fitted.metadata["calibration_data"]["folds"] == 3
    calibrate_model(model, X, tau, traj, CalibrationConfig(folds=3), candidates=cands)
    assert [a.calibration for a in fitted.axes] == [a.calibration for a in model.axes]
    for a in fitted.axes:
        assert a.calibration.calibrated
        assert 0.0 <= a.calibration.train_false_alarm_rate <= 1.0


def test_folds_0_keeps_the_single_holdout(rec):
    m = fit_model(rec, FitConfig(**FIT, calibration={"folds": 0}),
                  calibrate=calibrate_model)
    assert m.metadata["training"]["n_trajectories"] == 5   # every 4th held out
    assert "folds" not in m.metadata["calibration_data"]
    assert m.metadata["calibration_data"]["n_trajectories"] == 1


def test_out_of_domain_rows_are_left_out_of_M_and_counted():
    rng = np.random.default_rng(0)
    cand = rng.exponential(0.1, (400, 2))
    cand[100:130] = np.nan     # no polynomial covers these rows
    cand[200, 0] = np.nan      # one candidate still covers this one
    traj = np.repeat([0, 1], 200)
    cal = calibrate_axis(cand, traj, CalibrationConfig(window=20))
    assert cal.eta.n_out_of_domain == 30
    assert cal.eta.n_windows == 400 - 2 * 19 - 30


@pytest.mark.parametrize("method", ["eq2", "quantile", "trajmax"])
def test_every_rule_bounds_the_calibration_false_alarms(method):
    rng = np.random.default_rng(1)
    cand = rng.exponential(0.1, (3000, 1))
    traj = np.repeat(np.arange(6), 500)
    cfg = CalibrationConfig(window=25, method=method, quantile=0.999, margin=1.0)
    cal = calibrate_axis(cand, traj, cfg)
    assert cal.eta.method == method
    assert cal.train_false_alarm_rate <= {"eq2": cfg.fa, "quantile": 0.001 + 1e-3,
                                          "trajmax": 0.01}[method]
    assert calibrate_axis(cand, traj, CalibrationConfig(
        window=25, method=method, margin=2.0)).eta.eta > cal.eta.eta or method == "eq2"
    with pytest.raises(PwmpError, match="unknown η method"):
        eta_rule(np.ones(3), np.zeros(3), CalibrationConfig(method="nope"))


def test_cli_fit_exposes_and_stores_the_calibration(tmp_path, capsys):
    data = tmp_path / "h.csv"
    save_recording(simulate(3, 8.0, seed=5), data)
    out = tmp_path / "m.pwmp"
    assert main(["fit", str(data), "-o", str(out), "--degree", "2", "--max-iter", "60",
                 "--axes", "1,2", "--folds", "2", "--eta-method", "trajmax",
                 "--margin", "1.5", "--window", "100", "--quantile", "1"]) == 0
    text = capsys.readouterr().out
    assert "η calibrated on out-of-fold residuals (2 folds)" in text
    assert "FA asked" in text and "FA on cal." in text and "trajmax x1.5" in text
    m = load_model(out)
    assert m.metadata["fit_config"]["calibration"] == {
        "folds": 2, "method": "trajmax", "margin": 1.5, "window": 100, "quantile": 1.0}
    for a in m.axes:
        c = a.calibration
        assert (c.config.method, c.config.margin, c.metric.window) == ("trajmax", 1.5, 100)
        assert c.eta.n_trajectories >= 1
    with pytest.raises(SystemExit) as info:   # argparse: usage and a one-line reason
        main(["fit", str(data), "-o", str(out), "--fa", "0"])
    err = capsys.readouterr().err
    assert info.value.code == 2 and "--fa: '0' is not in (0, 1]" in err


def test_calibration_split_holds_out_every_kth_trajectory():
    """fit_model's η holdout (one definition, also the zoo benchmark's): every
    round(1/holdout)-th trajectory, none below 4 trajectories or at holdout 0."""
    from pwmp.models.fit.fitting import calibration_split

    fit, cal = calibration_split(np.arange(8), 0.25)
    assert cal.tolist() == [3, 7] and fit.tolist() == [0, 1, 2, 4, 5, 6]
    assert calibration_split(np.arange(8), 0.5)[1].tolist() == [1, 3, 5, 7]
    assert calibration_split(np.arange(8), 0.9)[1].tolist() == [1, 3, 5, 7]  # every 2nd
    for ids, holdout in ((np.arange(3), 0.25), (np.arange(8), 0.0)):
        fit, cal = calibration_split(ids, holdout)
        assert cal is None and fit.tolist() == ids.tolist()
