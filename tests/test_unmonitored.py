"""Axes without polynomial (n_m = 0): unmonitored, never in alarm; the other axes watched.

The model is fitted on simulated data with a th that no fit of axis 2 can reach (the
situation of the Schunk recording at th ≤ 0.4), or has an axis' polynomials removed
through the public API.
"""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from pwmp.agent import state as state_file
from pwmp.models.core.detector import (
    AxisAlarmState,
    Condition,
    Detector,
    DetectorError,
    Localisation,
    localise,
    next_state,
)
from pwmp.models.core.pipeline import RobotPipeline, detect_recording
from pwmp.models.fit import autotune as at
from pwmp.models.core.calibration import (
    AxisCalibration,
    CalibrationConfig,
    axis_eta,
    axis_metric,
    calibrate_model,
)
from pwmp.cli import main
from pwmp.models.core.errors import PwmpError
from pwmp.models.sim.faults import inject_fault
from pwmp.models.fit.fitting import FitConfig, fit_model
from pwmp.models.core.metrics import make_metric
from pwmp.models.core.modelfile import dumps, loads, save_model
from pwmp.models.core.polyset import PolynomialSet
from pwmp.models.core.recording import save_recording
from pwmp.models.sim.simulate import simulate

FIT = dict(degree=2, max_iter=150, jobs=1)
TH_EMPTY_2 = [0.3, 1e-6, 0.3, 0.3]   # no fit of axis 2 reaches M95 <= 1e-6
FAULT = ("bias", 1.0, 2.0, 6.0)       # kind, size, start s, end s: plain on every axis


@pytest.fixture(scope="module")
def train():
    return simulate(8, 8.0, seed=5)


@pytest.fixture(scope="module")
def test_rec():
    return simulate(2, 8.0, seed=6)


@pytest.fixture(scope="module")
def full(train):
    return fit_model(train, FitConfig(th=0.3, **FIT), calibrate=calibrate_model)


@pytest.fixture(scope="module")
def empty2(train):
    """Axis 2 has no polynomial (the fit only warns); axes 1, 3, 4 have η."""
    return fit_model(train, FitConfig(th=TH_EMPTY_2, **FIT), calibrate=calibrate_model)


def copy_of(model):
    return loads(dumps(model)[0])


def faulty(rec, axis):
    kind, size, start, end = FAULT
    return inject_fault(rec, kind, axis, size, start, end)


# ----------------------------------------------------------------- model and calibration

def test_fit_leaves_axis_2_without_polynomial_nor_eta(empty2):
    assert [a.n_models == 0 for a in empty2.axes] == [False, True, False, False]
    cal = empty2.axes[1].calibration
    assert cal.eta is None and cal.metric is None and not cal.calibrated
    assert "no polynomial" in cal.unmonitored
    assert math.isnan(axis_eta(empty2.axes[1])) and axis_metric(empty2.axes[1]) is None
    for a in (empty2.axes[0], empty2.axes[2], empty2.axes[3]):
        assert axis_eta(a) > 0 and axis_metric(a) is not None


def test_model_file_round_trip_keeps_the_unmonitored_axis(empty2, tmp_path):
    path = tmp_path / "e.pwmp"
    model_id = save_model(copy_of(empty2), path)
    from pwmp.models.core.modelfile import load_model

    back = load_model(path)
    assert back.model_id == model_id
    assert [a.n_models for a in back.axes] == [a.n_models for a in empty2.axes]
    assert [a.calibration for a in back.axes] == [a.calibration for a in empty2.axes]
    assert RobotPipeline(back).detector.unmonitored_axes == [2]


def test_old_file_with_a_calibration_error_on_the_empty_axis_is_watched(empty2):
    """Files written before: the empty axis' calibration was a plain error record."""
    old = copy_of(empty2)
    old.axes[1].calibration = AxisCalibration(
        error="no valid instance of M (all NaN: ...)", config=CalibrationConfig())
    back = loads(dumps(old)[0])
    pipe = RobotPipeline(back)
    assert pipe.detector.unmonitored_axes == [2]
    assert math.isnan(pipe.detector.eta[1]) and np.all(pipe.detector.eta[[0, 2, 3]] > 0)


def test_axis_emptied_through_the_public_api_loads_and_is_unmonitored(full):
    m = copy_of(full)
    lib = m.library
    # an empty validity-domain table: (0, n_x, 2), stored as []
    m.axes[1].polyset = PolynomialSet(lib, [], [], np.zeros((0, lib.n_features_in_, 2)))
    back = loads(dumps(m)[0])
    assert back.axes[1].n_models == 0
    # the stale calibration of the removed polynomials is not used: no polynomial, no η
    assert back.axes[1].calibration.calibrated
    assert RobotPipeline(back).detector.unmonitored_axes == [2]


def test_a_model_without_any_polynomial_is_refused(empty2, test_rec):
    m = copy_of(empty2)
    for a in m.axes:
        a.polyset = PolynomialSet(m.library)
    with pytest.raises(PwmpError, match="nothing to watch"):
        RobotPipeline(m)
    with pytest.raises(PwmpError, match="nothing to watch"):
        detect_recording(m, test_rec)


def test_an_axis_with_polynomials_but_no_eta_is_still_refused(empty2):
    m = copy_of(empty2)
    m.axes[0].calibration = AxisCalibration(error="too short")
    with pytest.raises(PwmpError, match="axis 1: too short"):
        RobotPipeline(m)


# ----------------------------------------------------------------- detection

def test_pipeline_states_say_unmonitored(empty2):
    pipe = RobotPipeline(copy_of(empty2))
    st = pipe.states
    assert st[1].condition is Condition.UNMONITORED
    assert not st[1].in_alarm and not st[1].annunciated
    assert [s.condition for s in (st[0], st[2], st[3])] == [Condition.NORMAL] * 3
    saved = state_file.capture_states(pipe)
    assert [d["condition"] for d in saved] == ["normal", "unmonitored", "normal",
                                               "normal"]
    json.dumps(saved)


def test_fault_on_a_monitored_axis_is_detected_and_localised(empty2, test_rec):
    rec = faulty(test_rec, 3)
    report, M, ratio, _ = detect_recording(copy_of(empty2), rec)
    assert report["unmonitored"] == [2]
    assert report["alarms"] and {a["axis"] for a in report["alarms"]} == {3}
    assert all(a["localised_axis"] == 3 for a in report["alarms"])
    assert np.isnan(M[:, 1]).all() and np.isnan(ratio[:, 1]).all()
    assert np.isfinite(M[:, 2]).any()
    # the localisation ranks the monitored axes only
    pipe = RobotPipeline(copy_of(empty2))
    first = rec.select_trajectories([rec.trajectory_ids()[0]])
    out = pipe.update(np.arange(first.n_samples) * pipe.model.features.dt, first.q,
                      first.tau)
    locs = [e for e in out.events if isinstance(e, Localisation)]
    assert locs and locs[0].faulty_axis == 3
    assert all(sorted(a for a, _ in loc.ranking) == [1, 3, 4] for loc in locs)


def test_fault_on_the_unmonitored_axis_raises_nothing(full, empty2, test_rec):
    rec = faulty(test_rec, 2)
    seen, *_ = detect_recording(copy_of(full), rec)
    assert any(a["axis"] == 2 for a in seen["alarms"])      # plain with a polynomial
    report, M, ratio, _ = detect_recording(copy_of(empty2), rec)
    assert report["alarms"] == []
    assert report["out_of_domain"]["2"] is None
    assert np.isnan(M[:, 1]).all() and np.isnan(ratio[:, 1]).all()
    pipe = RobotPipeline(copy_of(empty2))
    out = pipe.update(np.arange(rec.n_samples) * pipe.model.features.dt, rec.q, rec.tau)
    assert not any(getattr(e, "axis", None) == 2 for e in out.events)
    assert pipe.states[1].condition is Condition.UNMONITORED
    assert not out.in_domain[:, 1].any()


def _event_key(e):
    if isinstance(e, Localisation):
        return ("loc", e.sample, e.faulty_axis, tuple(a for a, _ in e.ranking))
    return (e.axis, e.kind, e.sample, e.state)


def test_batch_and_stream_agree_with_an_unmonitored_axis(empty2, test_rec):
    """Through the whole pipeline, one sample at a time = one batch = ``pwmp detect``:
    the same events and the same M (to the last bits of the single-row matrix
    product; the detector itself is bit-identical, tested below)."""
    rec = faulty(test_rec, 1)
    rec = rec.select_trajectories([rec.trajectory_ids()[0]])
    t = np.arange(rec.n_samples) * empty2.features.dt
    whole = RobotPipeline(copy_of(empty2))
    batch = whole.update(t, rec.q, rec.tau)
    assert any(getattr(e, "axis", None) == 1 for e in batch.events)
    pipe = RobotPipeline(copy_of(empty2))
    parts = [pipe.update(t[i:i + 1], rec.q[i:i + 1], rec.tau[i:i + 1])
             for i in range(rec.n_samples)]
    parts = [p for p in parts if p.t.size]
    for name in ("M", "ratio"):
        np.testing.assert_allclose(np.concatenate([getattr(p, name) for p in parts]),
                                   getattr(batch, name), rtol=1e-12, atol=0,
                                   equal_nan=True)
    assert np.isnan(batch.M[:, 1]).all()
    assert np.array_equal(np.concatenate([p.in_domain for p in parts]), batch.in_domain)
    assert [_event_key(e) for p in parts for e in p.events] == \
        [_event_key(e) for e in batch.events]
    assert [(s.condition, s.acked, s.active_since) for s in pipe.states] == \
        [(s.condition, s.acked, s.active_since) for s in whole.states]
    _, M, _, _ = detect_recording(copy_of(empty2), rec)
    assert np.array_equal(M, batch.M, equal_nan=True)


def test_detector_refuses_inconsistent_unmonitored_axes():
    m = make_metric("mean", 5)
    with pytest.raises(DetectorError, match="nothing to watch"):
        Detector(2, [None, None], [None, None])
    with pytest.raises(DetectorError, match="axis 2"):
        Detector(2, [m, None], [1.0, 2.0])        # no metric but an η
    with pytest.raises(DetectorError, match="finite and > 0"):
        Detector(2, [m, make_metric("mean", 5)], [1.0, float("nan")])


def test_unmonitored_condition_is_fixed_and_out_of_the_ranking():
    u = AxisAlarmState(condition=Condition.UNMONITORED)
    assert next_state(u, 50.0, 1.0, Detector(1, [make_metric("mean", 1)], [1.0]).params) \
        is u
    st = [AxisAlarmState(Condition.ACTIVE), u, AxisAlarmState()]
    loc = localise(2.0, [3.0, float("nan"), 0.5], st)
    assert loc.faulty_axis == 1 and loc.active == [1] and not loc.several
    assert [a for a, _ in loc.ranking] == [1, 3]


def test_restored_states_keep_the_model_s_monitoring(empty2):
    pipe = RobotPipeline(copy_of(empty2))
    saved = state_file.capture_states(pipe)
    saved[0] = dict(saved[1])                        # "unmonitored" on a watched axis
    saved[1] = {"condition": "active", "acked": False, "latched": False, "severity": 2,
                "since": None, "active_since": 1.0, "peak_ratio": 2.0}
    doc = state_file.loads_state(state_file.dumps_state(
        {"robots/r1": {"model_id": pipe.model_id, "axes": saved}}))
    state_file.restore_states(pipe, doc["robots/r1"]["axes"])
    assert pipe.states[0] == AxisAlarmState()        # watched now: starts normal
    assert pipe.states[1].condition is Condition.UNMONITORED
    assert pipe.detector.active_axes == []


# ----------------------------------------------------------------- scoring helpers

def test_autotune_scoring_skips_the_unmonitored_axis(empty2, test_rec):
    cals = at.calibrate_metrics(empty2, test_rec, ["mean"],
                                CalibrationConfig(window=100))["mean"]
    assert cals[1].unmonitored is not None and cals[0].calibrated
    assert math.isnan(at.etas(cals)[1])
    fa = at.false_alarms(empty2, test_rec, {"mean": cals})["mean"]
    assert fa["onsets_per_axis"][1] == 0
    tr = next(at.trajectories(empty2, test_rec))
    M_h, ind_h = at.healthy_metric(cals, tr)
    assert np.isnan(M_h[:, 1]).all() and not ind_h[:, 1].any()
    tau_f = tr.tau[:, 2].copy()
    tau_f[200:1200] += empty2.axis(3).y_scale
    r = at.run_episode(empty2, cals, M_h, ind_h, tr, 3, tau_f, 200, 1200, 100)
    assert r.detected and r.localised == 3
    with pytest.raises(PwmpError, match="axis 2 is not monitored"):
        at.run_episode(empty2, cals, M_h, ind_h, tr, 2, tr.tau[:, 1], 200, 1200, 100)


# ----------------------------------------------------------------- command line

def test_detect_and_info_name_the_unmonitored_axes(empty2, test_rec, tmp_path, capsys):
    model = tmp_path / "e.pwmp"
    save_model(copy_of(empty2), model)
    data = tmp_path / "f.csv"
    save_recording(faulty(test_rec, 3), data)
    assert main(["detect", str(model), str(data)]) == 0
    out = capsys.readouterr().out
    assert "not monitored (no polynomial): axis 2" in out
    assert "axis 2: -" in out
    assert main(["detect", str(model), str(data), "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert report["unmonitored"] == [2] and report["out_of_domain"]["2"] is None
    assert {a["axis"] for a in report["alarms"]} == {3}
    assert main(["info", str(model)]) == 0
    text = capsys.readouterr().out
    line = next(ln for ln in text.splitlines() if ln.strip().startswith("2 "))
    assert "not monitored" in line and " 1e-06 " in line      # the axis' own th
    assert main(["info", str(model), "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    assert [a["monitored"] for a in info["axes"]] == [True, False, True, True]


def test_the_agent_status_shows_the_unmonitored_axis(empty2, test_rec, tmp_path):
    """The runtime's status and alarm-state replies read the detector's states: the
    empty axis says "unmonitored", and its out-of-domain count is null (as in
    ``pwmp detect``) while the watched axes count theirs."""
    import msgpack

    from pwmp.agent.config import parse_config
    from pwmp.agent.runtime import default_pipeline_factory
    from pwmp.agent.status import BusFigures, robot_status
    from pwmp.agent.worker import AgentWorker

    path = tmp_path / "e.pwmp"
    save_model(copy_of(empty2), path)
    cfg = parse_config({"zenoh": {"mode": "client", "connect": ["tcp/127.0.0.1:9"]},
                        "robots": [{"name": "r1", "model": str(path)}]})
    pipe = default_pipeline_factory(cfg.robots[0], cfg)
    worker = AgentWorker(cfg, [pipe])
    states = [out.message for out in worker.current_states(0)]
    assert [m["state"] for m in states] == ["normal", "unmonitored", "normal", "normal"]
    assert [m["axis"] for m in states] == [1, 2, 3, 4]
    assert [a["state"] for a in robot_status(worker, 0, BusFigures.idle()).to_dict()[
        "axes"]] == ["normal", "unmonitored", "normal", "normal"]

    n = 12                                   # shorter than the window: no event
    q = test_rec.q[:n] * 50.0
    worker.step([worker.message(0, "robots/r1/joint_samples", msgpack.packb(
        {"t": 0.004 * i, "q": q[i].tolist(), "tau": test_rec.tau[i].tolist()}))
        for i in range(n)], 0.0)
    assert worker.robots[0].counters.processed == n
    ood = robot_status(worker, 0, BusFigures.idle()).to_dict()["samples"][
        "out_of_domain"]
    assert ood[1] is None and all(isinstance(v, int) for v in ood[:1] + ood[2:])
    assert max(ood[:1] + ood[2:]) > 0        # q far outside the training domain


# ----------------------------------------------------------------- detection benchmark

def test_detection_benchmark_reports_the_unmonitored_axis(empty2, test_rec):
    """benchmarks/detection_benchmark.py evaluates the watched axes and names the
    unmonitored one: its faults are "not monitored", not misses."""
    import sys
    from pathlib import Path

    bench = str(Path(__file__).resolve().parents[1] / "benchmarks")
    if bench not in sys.path:
        sys.path.insert(0, bench)
    import detection_benchmark as db

    from pwmp.models.core.detector import AlarmParams

    res, text = db.run_block("tiny", {"fitted": copy_of(empty2)}, test_rec, test_rec,
                             test_rec, ("mean",), CalibrationConfig(window=100),
                             AlarmParams(), db.SPAN, 0.4, at.Excitation(test_rec))
    assert res["unmonitored"] == {"fitted": [2]}
    summ = res["summary"]
    two = [v for k, v in summ.items() if k[4] == 2]
    assert two and all(not v["monitored"] and math.isnan(v["rate"]) for v in two)
    assert all(v["monitored"] for k, v in summ.items() if k[4] != 2)
    bias = summ[("fitted", "mean", "bias", 0.2, 3)]
    assert bias["excited"] and bias["rate"] == 1.0
    assert math.isnan(res["eta"]["fitted"]["mean"][1])
    assert "not monitored" in text
    rows = [ln for ln in text.splitlines() if ln.split()[:3] == ["bias", "0.2", "2"]]
    assert rows and all("not monitored" in ln for ln in rows)


# ----------------------------------------------------------------- the live demo

def test_demo_metric_window_skips_the_unmonitored_axis(empty2):
    """agent/demo_live read every axis' metric window and raised KeyError on an axis
    without polynomial; the window of the axes that have a metric is the answer."""
    from pwmp.agent.demo_live import metric_window

    assert empty2.axes[1].calibration.metric is None
    assert metric_window(empty2) == CalibrationConfig().window
    none = copy_of(empty2)
    for a in none.axes:
        a.calibration = AxisCalibration(unmonitored="no polynomial")
    assert metric_window(none) == 0
