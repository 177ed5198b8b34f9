"""The drives' warm-up tracked online (pwmp.models.core.warmup, pwmp.models.fit.warmup,
FitConfig.warmup_tracking): the recursion, its record, the fit on a zoo arm whose
simulator warms its drives over a shift, the model file (schema 4), the streaming
pipeline against the offline detection, and the CLI."""

from __future__ import annotations

import dataclasses
import math
import warnings

import msgpack
import numpy as np
import pytest

from pwmp.models.core.errors import PwmpError
from pwmp.models.core.warmup import (WARMUP_PRIOR_S, WARMUP_TIME_CONSTANT_S,
                                     WarmupState, WarmupTracker)


def _tracker(**kw):
    base = dict(terms=((3, 4), (5,)), directions=((0.5, -1.0), (2.0,)),
                weights=(1.0, 4.0), gg_mean=2.0)
    return WarmupTracker(**(base | kw))


def test_the_estimate_is_the_forgetting_least_squares_before_each_row():
    """ŝ_i = b_{i−1}/N_{i−1} with N, b the exponentially forgetting sums from the prior:
    the closed form, row by row."""
    rng = np.random.default_rng(0)
    g = rng.normal(size=(50, 2))
    r = rng.normal(size=(50, 2))
    w = np.array([1.0, 4.0])
    lam, prior = 0.9, 3.0
    s = WarmupState(lam, prior).track(g, r, w)
    for i in range(50):
        p = lam ** np.arange(i - 1, -1, -1)   # weights of rows 0..i−1 at row i
        N = lam ** i * prior + np.sum(p * (w * g[:i] ** 2).sum(axis=1))
        b = np.sum(p * (w * g[:i] * r[:i]).sum(axis=1))
        assert s[i] == pytest.approx(b / N, rel=1e-12, abs=1e-15)


def test_a_batch_and_row_by_row_give_the_same_bits():
    rng = np.random.default_rng(1)
    g, r = rng.normal(size=(40, 3)), rng.normal(size=(40, 3))
    r[5, 1] = np.nan   # an axis out of its domain on one row: left out of that row
    w = [1.0, 0.5, 2.0]
    whole = WarmupState(0.99, 1.0)
    one = WarmupState(0.99, 1.0)
    s_whole = whole.track(g, r, w)
    s_rows = np.concatenate([one.track(g[i:i + 1], r[i:i + 1], w) for i in range(40)])
    assert np.array_equal(s_whole, s_rows)
    assert (whole.N, whole.b, whole.n_rows) == (one.N, one.b, one.n_rows) == (
        whole.N, whole.b, 40)
    assert np.all(np.isfinite(s_whole))


def test_the_estimate_finds_a_constant_drift_and_forgets_an_old_one():
    """r = s·g + noise: ŝ reaches s; after s changes it follows within a few time
    constants; the copy carries the state on without touching the original."""
    rng = np.random.default_rng(2)
    n = 6000
    g = rng.normal(size=(n, 2))
    s_true = np.where(np.arange(n) < n // 2, 0.7, -0.3)
    r = s_true[:, None] * g + 0.1 * rng.normal(size=(n, 2))
    state = WarmupState(math.exp(-1 / 300), 10.0)
    s = state.track(g, r, [1.0, 1.0])
    assert abs(s[n // 2 - 1] - 0.7) < 0.02
    assert abs(s[-1] + 0.3) < 0.02
    before = (state.N, state.b)
    copy = state.copy()
    copy.track(g[:10], r[:10], [1.0, 1.0])
    assert (state.N, state.b) == before and copy.N != state.N


def _coordinates_data(outlier=False):
    rng = np.random.default_rng(2)
    n, traj = 3000, np.repeat(np.arange(10), 300)
    F = [rng.normal(size=(n, 3)), rng.normal(size=(n, 2))]
    c = [np.array([1.0, -0.5, 0.2]), np.array([0.3, 0.8])]
    s = rng.uniform(0, 1, 10)
    r = np.column_stack([s[traj] * (Fa @ ca) for Fa, ca in zip(F, c)])
    r += 0.01 * rng.normal(size=r.shape)
    if outlier:   # one trajectory with a large residual of its own along F_1
        sel = traj == 4
        r[sel, 0] += 30.0 * F[0][sel] @ np.array([0.0, 0.3, 1.0])
    return F, r, traj, s


def test_the_direction_recovers_the_trajectories_coordinates():
    from pwmp.models.fit.warmup import warmup_direction

    F, r, traj, s = _coordinates_data()
    _, got = warmup_direction(F, r, traj, np.array([1.0, 1.0]))
    est = np.array([got[k] for k in range(10)])
    assert abs(np.corrcoef(est, s)[0, 1]) > 0.99
    assert abs(est.mean()) < 1e-9   # centred


def test_one_trajectory_of_its_own_is_left_out_of_the_direction():
    """Untrimmed, the alternating least squares follows the outlier trajectory; trimmed,
    it is left out and the others' coordinates are found again."""
    from pwmp.models.fit.warmup import trimmed_direction, warmup_direction

    F, r, traj, s = _coordinates_data(outlier=True)
    w = np.array([1.0, 1.0])
    _, plain = warmup_direction(F, r, traj, w)
    others = [k for k in range(10) if k != 4]
    assert abs(np.corrcoef([plain[k] for k in others], s[others])[0, 1]) < 0.9
    _, got, out = trimmed_direction(F, r, traj, w)
    assert out == [4] and sorted(got) == others
    assert abs(np.corrcoef([got[k] for k in others], s[others])[0, 1]) > 0.99


def test_the_tracker_round_trips_and_its_state_starts_at_the_prior():
    t = _tracker()
    assert WarmupTracker.from_dict(t.to_dict()) == t
    assert (t.time_constant_s, t.prior_s) == (WARMUP_TIME_CONSTANT_S, WARMUP_PRIOR_S)
    st = t.state(0.004)
    assert st.lam == pytest.approx(math.exp(-0.004 / WARMUP_TIME_CONSTANT_S))
    assert st.N == pytest.approx(2.0 * WARMUP_PRIOR_S / 0.004) and st.value == 0.0


@pytest.mark.parametrize("kw, match", [
    ({"weights": (1.0,)}, "one entry per axis"),
    ({"directions": ((0.5,), (2.0,))}, "one direction coefficient per term"),
    ({"directions": ((np.nan, 1.0), (2.0,))}, "finite"),
    ({"weights": (1.0, -1.0)}, "weights >= 0"),
    ({"gg_mean": 0.0}, "gg_mean must be positive"),
    ({"time_constant_s": -1.0}, "time_constant_s must be positive"),
    ({"prior_s": -1.0}, "prior_s must be >= 0"),
    ({"lo": 0.5}, "must hold 0")])
def test_a_bad_tracker_fails_in_one_line(kw, match):
    with pytest.raises(PwmpError, match=match):
        _tracker(**kw)


def test_the_correction_is_held_to_the_trained_range():
    t = _tracker(lo=-2.0, hi=3.0)
    assert t.held(np.array([-5.0, -1.0, 0.0, 2.5, 9.0])).tolist() == [-2.0, -1.0, 0.0, 2.5,
                                                                         3.0]
    assert WarmupTracker.from_dict(t.to_dict()) == t
    assert np.isinf(_tracker().lo) and np.isinf(_tracker().hi)


def test_a_bad_record_or_period_fails_in_one_line():
    with pytest.raises(PwmpError, match="warm-up"):
        WarmupTracker.from_dict({"terms": [[1]]})
    with pytest.raises(PwmpError, match="sample period"):
        _tracker().state(0.0)


# ------------------------------------------------------------------ a fitted zoo arm
@pytest.fixture(scope="module")
def arm(warm_arm):
    """The session's warm-up arm (tests/conftest.py, shared with the agent's restart
    test in tests/integration)."""
    return warm_arm


def test_the_fit_tracks_the_warmup_and_its_coordinates_follow_the_warmth(arm):
    """Tracked, with a gain of at least the rule's 2 % on the calibration trajectories;
    the fit trajectories' coordinates correlate with the simulator's warmth (either
    sign: the direction's sign is free)."""
    from pwmp.models.fit.fitting import calibration_split
    from pwmp.models.fit.warmup import WARMUP_MIN_GAIN

    meta = arm.model.metadata["warmup"]
    assert arm.model.warmup is not None and meta["tracked"] is True, meta
    assert meta["gain"] >= WARMUP_MIN_GAIN
    fit_ids, _ = calibration_split(arm.rec.trajectory_ids(), arm.cfg.calibration_holdout)
    kept = [k for k in fit_ids if k not in meta["trimmed_trajectories"]]
    warmth = [arm.truth.warmth[k] for k in kept]
    assert abs(np.corrcoef(meta["fit_coordinates"], warmth)[0, 1]) > 0.8, (
        meta["fit_coordinates"], warmth)
    lo, hi = arm.model.warmup.lo, arm.model.warmup.hi   # the span, widened by a tenth
    span = max(meta["fit_coordinates"]) - min(meta["fit_coordinates"])
    assert lo == pytest.approx(min(meta["fit_coordinates"]) - 0.1 * span)
    assert hi == pytest.approx(max(meta["fit_coordinates"]) + 0.1 * span)


def test_tracking_lowers_the_residual_of_a_shift_it_did_not_see(arm):
    """On the other seed's shift (read in order, as the agent would), the weighted
    squared signed residual falls."""
    X, valid = arm.model.features.transform(arm.test)
    tau = arm.model.features.torque(arm.test)[valid]
    X = X[valid]
    w = np.array(arm.model.warmup.weights)
    r0 = arm.model.signed_residuals(X, tau)
    r1 = arm.model.signed_residuals(X, tau, warmup=arm.model.warmup.state(
        arm.model.features.dt))
    sse = [float(np.nansum(r ** 2 * w)) for r in (r0, r1)]
    assert sse[1] < 0.98 * sse[0], sse


def test_a_fault_on_one_axis_moves_the_estimate_by_a_share_of_it(arm):
    """A 10 % relative fault on the shoulder over the last half of the shift: the mean
    |e| of the shoulder inside it, tracked, keeps at least 80 % of the untracked rise."""
    m = arm.model
    X, valid = m.features.transform(arm.test)
    X, tau = X[valid], m.features.torque(arm.test)[valid]
    faulty = tau.copy()
    half = tau.shape[0] // 2
    faulty[half:, 1] *= 1.10
    raw = [np.nanmean(m.residuals(X, t)[half:, 1]) for t in (tau, faulty)]
    seen = [np.nanmean(m.candidate_errors(X, t, warmup=m.warmup.state(m.features.dt))[1][
        half:, 0]) for t in (tau, faulty)]
    assert seen[1] - seen[0] > 0.8 * (raw[1] - raw[0]), (raw, seen)


def test_the_model_file_is_schema_4_and_round_trips(arm, tmp_path):
    from pwmp.models.core.modelfile import SCHEMA_LOAD, SCHEMA_WARMUP, load_model, save_model

    path = tmp_path / "m.pwmp"
    save_model(arm.model, path)
    assert msgpack.unpackb(path.read_bytes(), raw=False)["schema"] == SCHEMA_WARMUP == 4
    assert SCHEMA_LOAD == 3
    back = load_model(path)
    assert back.warmup == arm.model.warmup
    X, valid = back.features.transform(arm.test)
    tau = back.features.torque(arm.test)[valid]
    dt = back.features.dt
    assert np.array_equal(back.signed_residuals(X[valid], tau, warmup=back.warmup.state(dt)),
                          arm.model.signed_residuals(X[valid], tau,
                                                     warmup=arm.model.warmup.state(dt)),
                          equal_nan=True)
    plain = dataclasses.replace(arm.model, warmup=None)
    save_model(plain, path)
    assert msgpack.unpackb(path.read_bytes(), raw=False)["schema"] == SCHEMA_LOAD


def test_the_streaming_pipeline_and_the_offline_detection_agree(arm):
    """The agent's pipeline fed sample batches over one trajectory gives the ratios of
    ``detect_recording`` to rounding (the streaming features' tolerance,
    tests/test_features_window.py): the estimate runs over the rows in order in both."""
    from pwmp.models.core.pipeline import RobotPipeline, detect_recording

    one = arm.test.select_trajectories([arm.test.trajectory_ids()[0]])
    _, _, ratio, _ = detect_recording(arm.model, one)
    pipe = RobotPipeline(arm.model)
    assert pipe.warmup is not None
    dt = arm.model.features.dt
    outs = [pipe.update(np.arange(i, min(i + 37, one.n_samples)) * dt, one.q[i:i + 37],
                        one.tau[i:i + 37]) for i in range(0, one.n_samples, 37)]
    streamed = np.concatenate([o.ratio for o in outs])
    assert streamed.shape == ratio.shape
    np.testing.assert_allclose(streamed, ratio, rtol=1e-9, atol=1e-12, equal_nan=True)
    assert np.isfinite(ratio).any()
    assert pipe.warmup.n_rows == ratio.shape[0]


def test_the_agent_status_reports_the_estimate(arm):
    """``agent/status`` carries ``warmup`` {estimate, samples} of a tracking model's
    pipeline, and nothing for a pipeline without one."""
    from types import SimpleNamespace

    from pwmp.agent.status import WarmupStatus
    from pwmp.models.core.pipeline import RobotPipeline

    pipe = RobotPipeline(arm.model)
    assert WarmupStatus.of(pipe).to_dict() == {"estimate": 0.0, "samples": 0}
    one = arm.test.select_trajectories([arm.test.trajectory_ids()[0]])
    pipe.update(np.arange(one.n_samples) * arm.model.features.dt, one.q, one.tau)
    d = WarmupStatus.of(pipe).to_dict()
    assert d["samples"] == pipe.warmup.n_rows > 0
    assert d["estimate"] == pipe.warmup.value != 0.0
    assert WarmupStatus.of(SimpleNamespace()) is None


def test_without_a_payload_range_the_fit_records_why_it_does_not_track():
    from pwmp.models.fit.fitting import FitConfig, fit_model
    from pwmp.models.sim.simulate import simulate

    assert FitConfig().warmup_tracking is True   # the default (with a URDF)
    rec = simulate(n_trajectories=4, duration=4.0, seed=3)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        model = fit_model(rec, FitConfig(jobs=1))
    assert model.warmup is None
    assert model.metadata["warmup"] == {
        "tracked": False, "time_constant_s": WARMUP_TIME_CONSTANT_S,
        "reason": "needs a continuous payload range (a URDF, mode clustered)"}


def test_fit_summary_and_info_say_alike_why_the_warmup_is_not_tracked(tmp_path, capsys):
    from pwmp.cli import main
    from pwmp.models.core.recording import save_recording
    from pwmp.models.sim.simulate import simulate

    data = tmp_path / "scara.csv.gz"
    save_recording(simulate(n_trajectories=4, duration=4.0, seed=3), data)
    out = tmp_path / "scara.pwmp"
    assert main(["fit", str(data), "-o", str(out), "--jobs", "1"]) == 0
    summary = capsys.readouterr().out
    assert main(["info", str(out)]) == 0
    info = capsys.readouterr().out
    why = "not tracked: needs a continuous payload range (a URDF, mode clustered)"
    assert f"warm-up: {why}" in summary
    assert f"warm-up    {why}" in info


def test_cli_tracks_the_warmup_and_info_reports_it(arm, tmp_path, capsys):
    from pwmp.cli import main
    from pwmp.models.core.recording import save_recording

    data = tmp_path / "fit.csv.gz"
    save_recording(arm.rec, data)
    out = tmp_path / "warm.pwmp"
    rc = main(["fit", str(data), "-o", str(out), "--urdf", arm.cfg.urdf,
               "--jobs", "1", "--resample"])
    out_text, err = capsys.readouterr()
    assert rc == 0, err
    assert "warm-up tracked" in err     # the mode line, on stderr; the summary on stdout
    assert "warm-up: tracked online (time constant 300 s" in out_text
    assert main(["info", str(out)]) == 0
    text = capsys.readouterr().out
    assert "warm-up    tracked online (time constant 300 s; removes " in text
    off = tmp_path / "off.pwmp"
    rc = main(["fit", str(data), "-o", str(off), "--urdf", arm.cfg.urdf,
               "--no-warmup-tracking", "--jobs", "1", "--resample"])
    out_text, err = capsys.readouterr()
    assert rc == 0 and "warm-up" not in err + out_text, err
    assert main(["info", str(off)]) == 0
    assert "warm-up" not in capsys.readouterr().out
    rc = main(["fit", str(data), "-o", str(tmp_path / "m.pwmp"), "--urdf", arm.cfg.urdf,
               "--mode", "merged", "--warmup-tracking", "--jobs", "1", "--resample"])
    last = capsys.readouterr().err.strip().splitlines()[-1]
    assert rc != 0 and "--warmup-tracking applies to the continuous" in last


def test_the_plan_and_the_definition_track_alike_and_one_row_is_a_batch(arm):
    """The residual plan's tracked errors are the axis-by-axis definition's, bit for
    bit; fed one row at a time with one estimate they are the batch's (to rounding), and
    the estimate ends in the same state."""
    m = arm.model
    one = arm.test.select_trajectories([arm.test.trajectory_ids()[0]])
    X, valid = m.features.transform(one)
    X, tau = X[valid][:300], m.features.torque(one)[valid][:300]
    dt = m.features.dt
    plan = m.candidate_errors(X, tau, warmup=m.warmup.state(dt))
    generic = m._candidate_errors_generic(X, tau, warm=m.warmup.state(dt))
    for p, g in zip(plan, generic):
        assert np.array_equal(p, g, equal_nan=True)
    whole, rows = m.warmup.state(dt), m.warmup.state(dt)
    batch = m.detection_errors(X, tau, warmup=whole)
    single = [m.detection_errors(X[i:i + 1], tau[i:i + 1], warmup=rows) for i in range(300)]
    for k, b in enumerate(batch):
        np.testing.assert_allclose(np.concatenate([s[k] for s in single]), b, rtol=1e-12,
                                   atol=1e-15, equal_nan=True)
    assert whole.N == pytest.approx(rows.N, rel=1e-12)
    assert whole.b == pytest.approx(rows.b, rel=1e-9, abs=1e-12)
    untracked = m.detection_errors(X, tau)
    assert not all(np.array_equal(u, b, equal_nan=True) for u, b in zip(untracked, batch))


def test_commissioning_sees_the_estimate_the_detector_carries(arm):
    """η re-set on a healthy shift (``recalibrate_eta``) is eq. (2) of the M the
    detector computes there, the warm-up estimate carried over every row in order;
    the estimate restarted per trajectory would give another η."""
    import copy

    from pwmp.models.core.calibration import recalibrate_eta
    from pwmp.models.core.pipeline import detect_recording
    from pwmp.models.core.threshold import eta_eq2
    from pwmp.models.fit.fitting import training_matrix

    m = copy.deepcopy(arm.model)
    X, tau, traj = training_matrix(arm.test, m.features)
    _, M, _, _ = detect_recording(arm.model, arm.test)
    restarted = arm.model.steady(arm.model.detection_errors, X, tau, traj)
    assert recalibrate_eta(m, X, tau, traj) == {}
    for a, cand, cand_r in zip(m.axes, arm.model.detection_errors(
            X, tau, warmup=arm.model.warmup.state(arm.model.features.dt)), restarted):
        ood = np.isnan(cand).any(axis=1)
        carried = eta_eq2(np.where(ood, np.nan, M[:, a.axis - 1]), 0.01, 2).eta
        assert a.calibration.eta.eta == pytest.approx(carried, rel=1e-9)
        assert not np.allclose(cand, cand_r, equal_nan=True)


def test_errors_in_chunks_equal_one_batch(arm, monkeypatch):
    """A long recording is evaluated in chunks of ``ERROR_CHUNK_ROWS`` rows (memory
    bounded); the estimate carries over them row by row, so the errors are those of one
    batch for all three error methods (to the last bits of BLAS, which rounds a chunk's
    last row its own way)."""
    import pwmp.models.core.model as model_mod
    from pwmp.models.fit.fitting import training_matrix

    m = arm.model
    X, tau, _ = training_matrix(arm.test, m.features)

    def run():
        st = [m.warmup.state(m.features.dt) for _ in range(3)]
        return (m.detection_errors(X, tau, warmup=st[0]),
                m.candidate_errors(X, tau, warmup=st[1]),
                m.signed_residuals(X, tau, warmup=st[2]), [s.value for s in st])

    monkeypatch.setattr(model_mod, "ERROR_CHUNK_ROWS", 10 ** 9)
    whole = run()
    monkeypatch.setattr(model_mod, "ERROR_CHUNK_ROWS", 997)   # not a divisor
    assert X.shape[0] > 5 * 997
    chunked = run()
    for a, b in zip([*whole[0], *whole[1], whole[2]], [*chunked[0], *chunked[1],
                                                      chunked[2]]):
        np.testing.assert_array_equal(np.isnan(a), np.isnan(b))
        np.testing.assert_allclose(a, b, rtol=1e-12, atol=1e-15)
    assert chunked[3] == pytest.approx(whole[3], rel=1e-12)


# ----------------------------------------------------------- kept across restarts


def test_a_snapshot_resumes_the_same_estimate_and_a_gap_forgets_it():
    """``WarmupTracker.snapshot``/``resume``: no gap, the same N, b and rows; a gap of
    age s forgets as the recursion does, towards a new estimate's prior:
    N = f·N_s + (1 − f)·N_0, b = f·b_s with f = exp(−age/τ_w); hours start afresh."""
    tr, dt = _tracker(), 0.004
    st = tr.state(dt)
    rng = np.random.default_rng(4)
    st.track(rng.normal(size=(500, 2)), rng.normal(0.3, 1.0, size=(500, 2)), tr.weights)
    snap = tr.snapshot(st)
    assert snap["tracker"] == tr.digest() and snap["n_rows"] == 500
    same = tr.resume(snap, dt)
    assert (same.N, same.b, same.n_rows, same.lam) == (st.N, st.b, st.n_rows, st.lam)
    n0 = tr.state(dt).N
    f = math.exp(-60.0 / WARMUP_TIME_CONSTANT_S)
    aged = tr.resume(snap, dt, age_s=60.0)
    assert aged.N == pytest.approx(f * st.N + (1 - f) * n0, rel=1e-12)
    assert aged.b == pytest.approx(f * st.b, rel=1e-12)
    assert 0 < abs(aged.value) < abs(st.value)
    assert abs(tr.resume(snap, dt, age_s=8 * 3600.0).value) < 1e-12 * abs(st.value)
    assert tr.resume(snap, dt, age_s=-5.0).value == st.value     # a clock set back


@pytest.mark.parametrize("change, match", [
    (dict(tracker="0" * 16), "another fit"),
    (dict(N=-1.0), "N must be >= 0"),
    (dict(b=float("nan")), "b finite"),
    (dict(n_rows=True), "n_rows a count"),
    (dict(N="x"), "bad field"),
    (dict(N=10 ** 400), "bad field"),          # an integer beyond any float
])
def test_a_snapshot_that_does_not_fit_is_refused_in_one_line(change, match):
    tr = _tracker()
    snap = tr.snapshot(tr.state(0.004)) | change
    with pytest.raises(PwmpError, match=match):
        tr.resume(snap, 0.004)


def test_a_snapshot_of_another_tracker_or_an_overflowed_estimate():
    tr = _tracker()
    with pytest.raises(PwmpError, match="another fit"):     # other directions
        _tracker(directions=((0.5, -1.0), (2.5,))).resume(tr.snapshot(tr.state(0.004)),
                                                           0.004)
    st = tr.state(0.004)
    st.b = math.inf                             # an absurd torque overflowed the sums
    assert tr.snapshot(st) is None
    st = tr.state(0.004)
    st.track(np.ones((3, 2)), np.full((3, 2), 0.5), tr.weights)
    for age in (math.nan, math.inf):            # an unknown time down: start afresh
        back = tr.resume(tr.snapshot(st), 0.004, age)
        assert back.value == 0.0 and back.N == tr.state(0.004).N and back.n_rows == 3


def test_a_pipeline_resumed_from_a_snapshot_continues_the_estimate(arm):
    """Split a run in two at a row: the second half in a pipeline resumed from the
    first's snapshot gives the errors and estimate of one run (a restart loses
    nothing of the estimate); a model recalibrated without a refit shares the tracker,
    a pipeline of a model without one refuses it."""
    from pwmp.models.core.pipeline import RobotPipeline
    from pwmp.models.fit.fitting import training_matrix

    m = arm.model
    X, tau, _ = training_matrix(arm.test, m.features)
    whole = m.warmup.state(m.features.dt)
    e_whole = m.detection_errors(X, tau, warmup=whole)
    first = RobotPipeline(m)
    k = X.shape[0] // 2
    e_first = m.detection_errors(X[:k], tau[:k], warmup=first.warmup)
    snap = first.warmup_snapshot()
    second = RobotPipeline(m)
    assert second.resume_warmup(snap) == first.warmup.value != 0.0
    e_second = m.detection_errors(X[k:], tau[k:], warmup=second.warmup)
    for a, b1, b2 in zip(e_whole, e_first, e_second):
        np.testing.assert_allclose(a, np.concatenate([b1, b2]), rtol=1e-12, atol=1e-15,
                                   equal_nan=True)
    assert second.warmup.value == pytest.approx(whole.value, rel=1e-12)
    assert second.warmup.n_rows == whole.n_rows
    from pwmp.models.core.modelfile import dumps, loads

    def copy():
        return loads(dumps(m)[0])
    assert copy().warmup.digest() == m.warmup.digest()     # a file round trip
    other = copy()
    other.warmup = dataclasses.replace(m.warmup, hi=m.warmup.hi + 1.0)
    with pytest.raises(PwmpError, match="another fit"):
        RobotPipeline(other).resume_warmup(snap)
    none = copy()
    none.warmup = None
    with pytest.raises(PwmpError, match="tracks no warm-up"):
        RobotPipeline(none).resume_warmup(snap)


def _agent_worker(model_path):
    from pwmp.agent.config import parse_config
    from pwmp.agent.runtime import default_pipeline_factory
    from pwmp.agent.worker import AgentWorker

    cfg = parse_config({"zenoh": {"mode": "client", "connect": ["tcp/127.0.0.1:9"]},
                        "robots": [{"name": "r1", "model": str(model_path)}]})
    return AgentWorker(cfg, [default_pipeline_factory(cfg.robots[0], cfg)])


def test_the_agent_saves_the_estimate_and_resumes_it_after_a_restart(arm, tmp_path):
    """The state file carries a tracking model's estimate: offered every
    ``warmup_period`` s while rows arrive (not when idle), resumed at start forgotten
    over the time the agent was down, ``state_file.restored_warmup`` in the status; a
    file of another tracker is refused with the reason, the alarm states restored
    still."""
    from pwmp.agent import state as state_file
    from pwmp.agent.persist import StatePersister
    from pwmp.models.core.modelfile import save_model

    save_model(arm.model, tmp_path / "arm.pwmp")
    path = tmp_path / "agent-state.json"
    clock, wall = [100.0], [5000.0]
    worker = _agent_worker(tmp_path / "arm.pwmp")
    pipe = worker.robots[0].pipeline
    one = arm.test.select_trajectories([arm.test.trajectory_ids()[0]])
    dt = arm.model.features.dt

    def feed(lo, hi):
        pipe.update(np.arange(lo, hi) * dt, one.q[lo:hi], one.tau[lo:hi])

    saver = StatePersister(path, warmup_period=30.0, clock=lambda: clock[0],
                           wall=lambda: wall[0])
    feed(0, 1500)
    saver.offer(worker)
    saver.flush()
    assert saver.saves == 1
    saved = state_file.load_state(path)["robots/r1"]
    assert saved["warmup"]["n_rows"] == pipe.warmup.n_rows > 0
    feed(1500, 2500)
    clock[0] += 10.0
    saver.offer(worker)                 # rows, but within the period: not yet
    saver.flush()
    assert saver.saves == 1
    clock[0] += 25.0
    saver.offer(worker)
    saver.flush()
    assert saver.saves == 2
    clock[0] += 60.0
    saver.offer(worker)                 # idle since: nothing new to write
    saver.flush()
    assert saver.saves == 2
    s_saved = pipe.warmup.value
    assert s_saved != 0.0

    wall[0] = state_file.load_state(path)["robots/r1"]["saved_at"] + 60.0
    again = _agent_worker(tmp_path / "arm.pwmp")
    loader = StatePersister(path, wall=lambda: wall[0])
    loader.restore(again.robots[0], loader.load())
    want = arm.model.warmup.resume(pipe.warmup_snapshot(), dt, 60.0).value
    assert again.robots[0].pipeline.warmup.value == pytest.approx(want, rel=1e-6)
    assert 0 < abs(want) < abs(s_saved)
    assert again.robots[0].counters.restored_warmup is True
    assert again.robots[0].counters.restored_axes == arm.model.n_axes
    assert not loader.errors

    # a save time that is no time (hand-edited, foreign): resumed as from long ago
    import json as json_mod
    raw = json_mod.loads(path.read_text())
    for bad in ("Infinity", "NaN", "1" + "0" * 400, '"12:00"'):
        text = json_mod.dumps(raw).replace(f'"saved_at": {raw["saved_at"]}',
                                           f'"saved_at": {bad}')
        assert bad in text
        path.write_text(text)
        fresh = _agent_worker(tmp_path / "arm.pwmp")
        loader = StatePersister(path)
        loader.restore(fresh.robots[0], loader.load())
        assert fresh.robots[0].pipeline.warmup.value == 0.0, bad
        assert fresh.robots[0].counters.restored_axes == arm.model.n_axes
        assert not loader.errors
    path.write_text(json_mod.dumps(raw))

    doc = state_file.load_state(path)
    entry = doc["robots/r1"]
    entry["warmup"] = entry["warmup"] | {"tracker": "0" * 16}
    state_file.save_state(path, {"robots/r1": {k: entry[k] for k in
                                                ("model_id", "axes", "warmup")}})
    third = _agent_worker(tmp_path / "arm.pwmp")
    loader = StatePersister(path)
    loader.restore(third.robots[0], loader.load())
    assert third.robots[0].pipeline.warmup.value == 0.0
    assert third.robots[0].counters.restored_warmup is False
    assert third.robots[0].counters.restored_axes == arm.model.n_axes
    assert loader.errors == ["warm-up: warm-up estimate of another fit (its tracker "
                             "differs)"]


def test_the_last_estimate_is_offered_at_stop_and_an_overflowed_one_is_left_out(
        arm, tmp_path):
    """``offer(final=True)`` (the agent's stop) writes the estimate of rows seen within
    the period; an estimate whose sums overflowed is left out of the file and the
    alarm states are still written."""
    from pwmp.agent import state as state_file
    from pwmp.agent.persist import StatePersister
    from pwmp.models.core.modelfile import save_model

    save_model(arm.model, tmp_path / "arm.pwmp")
    path = tmp_path / "agent-state.json"
    worker = _agent_worker(tmp_path / "arm.pwmp")
    pipe = worker.robots[0].pipeline
    one = arm.test.select_trajectories([arm.test.trajectory_ids()[0]])
    dt = arm.model.features.dt
    clock = [0.0]
    saver = StatePersister(path, clock=lambda: clock[0])
    pipe.update(np.arange(800) * dt, one.q[:800], one.tau[:800])
    saver.offer(worker)
    saver.flush()
    pipe.update(np.arange(800, 1600) * dt, one.q[800:1600], one.tau[800:1600])
    clock[0] += 1.0
    saver.offer(worker)                       # within the period: nothing
    saver.flush()
    assert state_file.load_state(path)["robots/r1"]["warmup"]["n_rows"] < \
        pipe.warmup.n_rows
    saver.offer(worker, final=True)
    saver.flush()
    assert state_file.load_state(path)["robots/r1"]["warmup"]["n_rows"] == \
        pipe.warmup.n_rows
    pipe.warmup.b = math.inf
    pipe.update(np.arange(1600, 1700) * dt, one.q[1600:1700], one.tau[1600:1700])
    saver.offer(worker, final=True)
    saver.flush()
    assert saver.saves == 3 and not saver.errors
    saved = state_file.load_state(path)["robots/r1"]
    assert "warmup" not in saved or saved["warmup"] is None
    assert len(saved["axes"]) == arm.model.n_axes


def test_a_reload_carries_the_estimate_to_a_model_with_the_same_tracker(arm, tmp_path):
    """SIGHUP after ``pwmp calibrate`` (η re-set, no refit): the new pipeline goes on
    from the old estimate; a model with another tracker starts afresh."""
    from pwmp.models.core.modelfile import dumps, loads, save_model
    from pwmp.models.core.pipeline import RobotPipeline
    from pwmp.models.fit.commission import commission

    save_model(arm.model, tmp_path / "arm.pwmp")
    worker = _agent_worker(tmp_path / "arm.pwmp")
    one = arm.test.select_trajectories([arm.test.trajectory_ids()[0]])
    pipe = worker.robots[0].pipeline
    pipe.update(np.arange(one.n_samples) * arm.model.features.dt, one.q, one.tau)
    recal = loads(dumps(arm.model)[0])
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        commission(recal, arm.test)          # what pwmp calibrate writes
    recal = loads(dumps(recal)[0])
    assert recal.model_id != arm.model.model_id
    worker.swap(0, RobotPipeline(recal))
    assert worker.robots[0].pipeline.warmup.value == pipe.warmup.value != 0.0
    other = loads(dumps(arm.model)[0])
    other.warmup = dataclasses.replace(other.warmup, hi=other.warmup.hi + 1.0)
    worker.swap(0, RobotPipeline(other))
    assert worker.robots[0].pipeline.warmup.value == 0.0
