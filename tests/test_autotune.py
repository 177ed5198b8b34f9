"""Detectability scoring and the automatic choice of (th, degree) on tiny data."""

from __future__ import annotations

import contextlib
import io

import numpy as np
import pytest

from pwmp.models.core.pipeline import detect_recording
from pwmp.models.fit import autotune as at
from pwmp.models.core.calibration import CalibrationConfig
from pwmp.cli import main
from pwmp.models.core.errors import PwmpError
from pwmp.models.sim.faults import inject_fault
from pwmp.models.fit.fitting import FitConfig
from pwmp.models.core.modelfile import load_model
from pwmp.models.sim.oracle import OracleModel
from pwmp.models.core.recording import save_recording
from pwmp.models.sim.simulate import simulate

WINDOW = 100


@pytest.fixture(scope="module")
def tiny():
    return simulate(5, 6.0, seed=11)


def test_split_ids():
    tr, cal, te = at.split_ids(np.arange(10), 0.2, 0.2)
    assert tr.tolist() == list(range(6)) and cal.tolist() == [6, 7]
    assert te.tolist() == [8, 9]
    tr, cal, te = at.split_ids(np.arange(3), 0.2, 0.2)
    assert (tr.size, cal.size, te.size) == (1, 1, 1)
    with pytest.raises(PwmpError):
        at.split_ids(np.arange(2), 0.2, 0.2)


def test_predictions_reproduce_candidate_errors(tiny):
    oracle = OracleModel.from_recording(tiny)
    tr = next(at.trajectories(oracle, tiny))
    assert tr.pred is not None
    y = tr.tau / np.array([a.y_scale for a in oracle.axes])
    for k, (c, p) in enumerate(zip(tr.cand, tr.pred)):
        np.testing.assert_allclose(np.abs(y[:, k:k + 1] - p), c, atol=1e-9)


def test_run_episode_matches_detect_recording(tiny):
    """The episode shortcut gives the onset the full offline detector gives."""
    oracle = OracleModel.from_recording(tiny)
    cal_rec = tiny.select_trajectories([0, 1, 2])
    test = tiny.select_trajectories([3])
    cfg = CalibrationConfig(window=WINDOW)
    cals = at.calibrate_metrics(oracle, cal_rec, ["mean"], cfg)["mean"]
    for a, c in zip(oracle.axes, cals):
        a.calibration = c
    tr = next(at.trajectories(oracle, test))
    M_h, ind_h = at.healthy_metric(cals, tr)
    dt = oracle.features.dt
    s, e = 600, 1100  # positions among the rows with features
    axis = 2
    faulty = inject_fault(test, "relative", axis, 0.05, tr.rows[s] * dt,
                          (tr.rows[e - 1] + 1) * dt)
    tau_f = faulty.tau[tr.rows, axis - 1]
    res = at.run_episode(oracle, cals, M_h, ind_h, tr, axis, tau_f, s, e, WINDOW)
    report, *_ = detect_recording(oracle, faulty)
    onsets = [iv for iv in report["alarms"] if iv["axis"] == axis
              and tr.rows[s] <= iv["start"] < tr.rows[min(e + WINDOW, tr.rows.size) - 1]]
    assert res.detected == bool(onsets)
    assert res.detected  # a 5 % torque error is plain to the exact dynamics
    assert res.delay == pytest.approx((onsets[0]["start"] - tr.rows[s]) * dt)
    assert res.localised == onsets[0]["localised_axis"] == axis


def test_false_alarms_counts_onsets(tiny):
    oracle = OracleModel.from_recording(tiny)
    cals = at.calibrate_metrics(oracle, tiny.select_trajectories([0, 1]),
                                ["mean", "cusum"], CalibrationConfig(window=WINDOW))
    fa = at.false_alarms(oracle, tiny.select_trajectories([2, 3, 4]), cals)
    assert set(fa) == {"mean", "cusum"}
    for v in fa.values():
        assert v["hours"] == pytest.approx(3 * (6.0 * 250 - 6) / 250 / 3600)
        assert v["onsets"] == sum(v["onsets_per_axis"]) >= 0


def test_excitation_rule(tiny):
    exc = at.Excitation(tiny)
    assert exc("bias", 1, np.zeros(10), np.zeros(10))
    assert not exc("friction", 1, np.ones(10), np.zeros(10))
    assert exc("friction", 1, np.ones(10), np.full(10, 1e3))
    assert not exc("relative", 1, np.zeros(10), np.zeros(10))


FAST = FitConfig(degree=2, max_iter=40, n_min=60, jobs=1,
                 calibration={"window": WINDOW},
                 coverage_target=0.0)  # th as the search chose it (coverage: warn only)


def test_autotune_picks_the_most_detecting_pair(tiny):
    err = io.StringIO()
    auto = at.AutoConfig(th=(0.3, 0.6), degree=(1, 2),
                         faults=(("relative", 0.3), ("bias", 0.3)))
    model = at.autotune(tiny, FAST, auto, stream=err)
    meta = model.metadata["auto"]
    cands = meta["candidates"]
    assert len(cands) == 4
    best = max(c["detection_rate"] for c in cands)
    chosen = next(c for c in cands if (c["th"], c["degree"]) == (meta["chosen"]["th"],
                                                          meta["chosen"]["degree"]))
    assert chosen["detection_rate"] == best
    assert chosen["n_coeffs"] == min(c["n_coeffs"] for c in cands
                                     if c["detection_rate"] == best)
    assert model.metadata["fit_config"]["th"] == chosen["th"]
    assert all(a.calibration.calibrated for a in model.axes)
    assert "chosen" in err.getvalue()


def test_cli_fit_auto(tiny, tmp_path):
    data = tmp_path / "d.csv"
    save_recording(tiny, data)
    out = tmp_path / "m.pwmp"
    so, se = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(so), contextlib.redirect_stderr(se):
        rc = main(["fit", str(data), "-o", str(out), "--auto", "--auto-th", "0.5",
                   "--auto-degree", "1,2", "--max-iter", "30", "--jobs", "1"])
    assert rc == 0, se.getvalue()
    model = load_model(out)
    assert model.metadata["auto"]["chosen"]["degree"] in (1, 2)
    assert "det %" in se.getvalue()


def test_a_pair_that_leaves_an_axis_without_polynomial_is_excluded(tiny):
    """th far below every axis' noise floor: no polynomial anywhere; it is reported as
    excluded (not scored, not chosen), and a grid of only such pairs is an error."""
    err = io.StringIO()
    auto = at.AutoConfig(th=(1e-6, 0.6), degree=(1,), faults=(("bias", 0.3),))
    model = at.autotune(tiny, FAST, auto, stream=err)
    cands = {c["th"]: c for c in model.metadata["auto"]["candidates"]}
    assert cands[1e-6]["excluded"].startswith("no polynomial on axes")
    assert cands[0.6]["excluded"] is None
    assert model.metadata["auto"]["chosen"]["th"] == 0.6
    assert "excluded" in err.getvalue()
    with pytest.raises(PwmpError, match="no \\(th, degree\\) of the grid"):
        at.autotune(tiny, FAST, at.AutoConfig(th=(1e-6,), degree=(1,),
                                              faults=(("bias", 0.3),)),
                    stream=io.StringIO())
