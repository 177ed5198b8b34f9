"""η re-set on a commissioning run (``pwmp.models.core.calibration.recalibrate_eta``,
``pwmp.models.fit.commission``, ``pwmp calibrate``): the rule applied to the M the
detector sees on the new rows, everything else as fitted, the alarms before and after
reported, bad input refused in one line."""

from __future__ import annotations

import copy
from dataclasses import replace

import numpy as np
import pytest

from pwmp.cli import main
from pwmp.models.core.calibration import CalibrationConfig, axis_eta, recalibrate_eta
from pwmp.models.core.errors import PwmpError
from pwmp.models.core.modelfile import load_model
from pwmp.models.core.pipeline import detect_recording
from pwmp.models.core.recording import save_recording
from pwmp.models.core.threshold import eta_eq2
from pwmp.models.fit.commission import commission
from pwmp.models.fit.fitting import training_matrix
from pwmp.models.sim.simulate import simulate


@pytest.fixture(scope="module")
def shift():
    """Healthy operation after the fit: 6 × 20 s of another seed."""
    return simulate(6, 20.0, seed=7)


def _eq2_of_the_detectors_M(model, rec):
    """η of eq. (2) per axis from the M the detector itself computes on ``rec``
    (:func:`detect_recording`, buffers reset per trajectory), its out-of-domain rows
    (where the detector holds M) left out as the calibration leaves them."""
    _, M, _, _ = detect_recording(model, rec)
    X, tau, _ = training_matrix(rec, model.features)   # the same rows, in order
    out = []
    for a, cand in enumerate(model.detection_errors(X, tau)):
        ood = np.isnan(cand).any(axis=1)
        assert 0 < ood.sum() < 0.05 * ood.size   # some, to be left out
        out.append(eta_eq2(np.where(ood, np.nan, M[:, a]), 0.01, 2).eta)
    return out


def test_eta_is_the_rule_on_the_new_rows_and_nothing_else_moves(model_file, shift):
    model = load_model(model_file)
    before = copy.deepcopy(model)
    X, tau, traj = training_matrix(shift, model.features)
    kept = recalibrate_eta(model, X, tau, traj)
    assert kept == {}
    moved, expected = 0, _eq2_of_the_detectors_M(before, shift)
    for a, b in zip(model.axes, before.axes):
        assert a.polyset.to_dict() == b.polyset.to_dict()
        assert (a.noise is None) == (b.noise is None)
        assert a.calibration.metric == b.calibration.metric
        assert a.calibration.eta.n_windows > b.calibration.eta.n_windows
        assert a.calibration.eta.eta == pytest.approx(expected[a.axis - 1], rel=1e-9)
        moved += a.calibration.eta.eta != b.calibration.eta.eta
    assert moved == model.n_axes
    np.testing.assert_array_equal(model.x_lo, before.x_lo)


def test_a_rule_given_replaces_each_axis_own(model_file, shift):
    model = load_model(model_file)
    cfg = replace(CalibrationConfig(), method="trajmax", quantile=1.0, margin=1.5)
    recalibrate_eta(model, *training_matrix(shift, model.features), cfg)
    for a in model.axes:
        assert a.calibration.eta.method == "trajmax"
        assert a.calibration.eta.margin == 1.5
        assert a.calibration.train_false_alarm_rate == 0.0   # 1.5 × the largest M


def test_an_axis_without_valid_M_keeps_its_eta_and_says_why(model_file, shift):
    model = load_model(model_file)
    X, tau, _ = training_matrix(shift, model.features)
    short = np.arange(X.shape[0]) % 100   # runs of 1 row: shorter than any window
    eta0 = [axis_eta(a) for a in model.axes]
    kept = recalibrate_eta(model, X, tau, short)
    assert sorted(kept) == [a.axis for a in model.axes]
    assert all("no valid instance of M" in why for why in kept.values())
    assert [axis_eta(a) for a in model.axes] == eta0


def test_commission_records_the_run_and_the_alarms_at_both_etas(model_file, shift):
    model = load_model(model_file)
    eta0 = [axis_eta(a) for a in model.axes]
    cfg = replace(CalibrationConfig(), method="trajmax", quantile=1.0, margin=1.25)
    rec = commission(model, shift, cfg)
    assert model.metadata["commissioning"] is rec
    assert rec["source"] == shift.source and len(rec["digest"]) == 16
    assert rec["n_trajectories"] == 6
    assert rec["seconds"] == pytest.approx(120.0, rel=0.02)
    assert rec["eta_before"] == pytest.approx(eta0)
    assert rec["eta_after"] == pytest.approx([axis_eta(a) for a in model.axes])
    assert rec["alarms_after"] == [0] * model.n_axes   # 1.25 × the largest healthy M
    assert len(rec["alarms_before"]) == model.n_axes and rec["kept"] == {}


def test_commission_refuses_another_rate_or_other_axes(model_file):
    model = load_model(model_file)
    with pytest.raises(PwmpError, match="sampled every 2 ms, the model at 4 ms"):
        commission(model, simulate(2, 10.0, seed=3, rate_hz=500.0))
    rec = simulate(2, 10.0, seed=3)
    rec = replace(rec, q=rec.q[:, :3], tau=rec.tau[:, :3],
                  qd=None if rec.qd is None else rec.qd[:, :3])
    with pytest.raises(PwmpError, match="recording has 3 axes, model expects 4"):
        commission(model, rec)


def test_cli_calibrate_writes_the_model_and_info_says_so(model_file, shift, tmp_path,
                                                          capsys):
    data = tmp_path / "shift.csv"
    save_recording(shift, data)
    out = tmp_path / "commissioned.pwmp"
    code = main(["calibrate", str(model_file), str(data), "-o", str(out),
                 "--eta-method", "trajmax", "--quantile", "1", "--margin", "1.25"])
    text = capsys.readouterr().out
    assert code == 0, text
    assert "η re-set on 0.03 h of healthy data (6 trajectories" in text
    assert "alarms before" in text and "η calibrated on a commissioning run" in text
    m = load_model(out)
    assert m.metadata["commissioning"]["n_trajectories"] == 6
    assert all(a.calibration.eta.method == "trajmax" for a in m.axes)
    assert m.model_id != load_model(model_file).model_id
    assert main(["info", str(out)]) == 0
    assert "η since    η re-set on 0.03 h" in capsys.readouterr().out


@pytest.mark.parametrize("args, message", [
    (["--eta-method", "nope"], "invalid choice"),
    (["-o", "/nonexistent/dir/m.pwmp"], "directory /nonexistent/dir does not exist"),
])
def test_cli_calibrate_fails_in_one_line(model_file, shift, tmp_path, capsys, args,
                                         message):
    data = tmp_path / "shift.csv"
    save_recording(shift, data)
    argv = ["calibrate", str(model_file), str(data)] + (
        args if "-o" in args else ["-o", str(tmp_path / "m.pwmp"), *args])
    try:
        code = main(argv)
    except SystemExit as exc:   # argparse's own usage error
        code = exc.code
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2
    assert message in err[-1] and "Traceback" not in "\n".join(err)


def test_cli_calibrate_refuses_a_recording_of_other_axes(model_file, tmp_path, capsys):
    from pwmp.models.sim.zoo import robot

    rec, _ = robot("ur5-1").simulate(1, 6.0, seed=1)
    data = tmp_path / "six.csv"
    save_recording(rec, data)
    code = main(["calibrate", str(model_file), str(data), "-o", str(tmp_path / "m")])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2, err
    assert err[-1].endswith("six.csv: recording has 6 axes, model expects 4"), err
    assert "Traceback" not in "\n".join(err)


def test_cli_calibrate_warns_when_the_run_is_short(model_file, tmp_path, capsys):
    data = tmp_path / "short.csv"
    save_recording(simulate(1, 12.0, seed=9), data)   # 12 s: 11 windows of 250 rows
    assert main(["calibrate", str(model_file), str(data), "-o",
                 str(tmp_path / "m.pwmp")]) == 0
    out = capsys.readouterr().out
    assert "warning: η rests on 11 complete metric windows (fewer than 20)" in out, out


def test_noise_scale_learned_again_on_the_first_half_and_eta_on_the_rest(model_file,
                                                                         shift):
    """``noise=True``: σ(x) from the first half of the run's trajectories, η on the
    rest (as a fit's calibration splits its held-out trajectories); too short a run
    for two halves is refused, the model untouched."""
    from pwmp.models.core.calibration import NOISE_MIN_WINDOWS, noise_split

    model = load_model(model_file)
    X, tau, traj = training_matrix(shift, model.features)
    recalibrate_eta(model, X, tau, traj, noise=True)
    assert all(a.noise is not None for a in model.axes)
    _, rest = noise_split(traj, 250)
    for a in model.axes:   # η rests on the second half's windows only
        assert a.calibration.eta.n_windows + a.calibration.eta.n_out_of_domain <= \
            rest.sum()
    short = load_model(model_file)
    before = [axis_eta(a) for a in short.axes]
    with pytest.raises(PwmpError, match=f"must hold {NOISE_MIN_WINDOWS} complete"):
        recalibrate_eta(short, X[:3000], tau[:3000], traj[:3000], noise=True)
    assert [axis_eta(a) for a in short.axes] == before
    assert all(a.noise is None for a in short.axes)


def test_cli_calibrate_noise_scale_says_the_units_changed(model_file, shift, tmp_path,
                                                          capsys):
    data = tmp_path / "shift.csv"
    save_recording(shift, data)
    out = tmp_path / "s.pwmp"
    assert main(["calibrate", str(model_file), str(data), "-o", str(out),
                 "--noise-scale"]) == 0
    text = capsys.readouterr().out
    assert "σ(x) learned again on its first half" in text
    assert "η after is in the new σ's units" in text
    m = load_model(out)
    assert m.metadata["commissioning"]["noise_scale"] is True
    assert all(a.noise is not None for a in m.axes)


def test_a_fit_of_some_axes_reports_each_robot_axis_in_its_place():
    """A fit of ``--axes 2,3``: η and the alarm counts line up per robot axis (1 … 4),
    the axes left out of the model shown as not monitored."""
    import warnings

    from pwmp.cli.calibrate import format_commissioning
    from pwmp.models.core.calibration import calibrate_model
    from pwmp.models.fit.fitting import FitConfig, fit_model

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        model = fit_model(simulate(6, 20.0, seed=1),
                          FitConfig(th=0.3, degree=2, jobs=1, max_iter=300, axes=[2, 3]),
                          calibrate=calibrate_model)
    eta2 = model.axis(2).calibration.eta.eta
    rec = commission(model, simulate(6, 20.0, seed=7))
    assert len(rec["eta_before"]) == len(rec["alarms_before"]) == 4
    assert rec["eta_before"][0] is None and rec["eta_before"][3] is None
    assert rec["eta_before"][1] == pytest.approx(eta2)
    assert rec["eta_after"][1] == pytest.approx(model.axis(2).calibration.eta.eta)
    lines = format_commissioning(rec).splitlines()
    assert lines[2].split()[:2] == ["1", "-"] and "not monitored" in lines[2]
    assert lines[3].split()[:2] == ["2", f"{eta2:.4g}"]
    assert "not monitored" in lines[5]
