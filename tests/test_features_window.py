"""The derivative window in seconds and the τ filter: rule, batch = stream, model file."""

from __future__ import annotations

import numpy as np
import pytest
from numpy.testing import assert_allclose, assert_array_equal

from pwmp.models.core.calibration import calibrate_model
from pwmp.models.core.errors import PwmpError
from pwmp.models.core.features import (
    DERIVATIVE_WINDOW_S,
    FeatureSpec,
    half_width_for,
    savgol_smoother,
)
from pwmp.models.core.modelfile import dumps, loads, model_to_dict
from pwmp.models.core.pipeline import RobotPipeline, detect_recording
from pwmp.models.core.recording import Recording
from pwmp.models.fit.fitting import FitConfig, fit_model
from pwmp.models.sim.simulate import simulate

DT = 0.004


def _rec(lengths=(80, 61), n_axes=2, seed=0, tau=None):
    rng = np.random.default_rng(seed)
    n = sum(lengths)
    t = np.arange(n) * DT
    traj = np.repeat(np.arange(len(lengths)), lengths)
    q = np.sin(np.outer(t, np.arange(1, n_axes + 1)))
    tau = rng.standard_normal((n, n_axes)) if tau is None else tau
    return Recording(t=t, q=q, tau=tau, trajectory=traj)


# ------------------------------------------------------------------------ the rule

@pytest.mark.parametrize("rate, window, expected", [
    (250.0, 0.064, 8), (125.0, 0.064, 4), (1000.0, 0.064, 32), (100.0, 0.064, 3),
    (250.0, 0.001, 2),   # at least ⌈polyorder / 2⌉ = 2 for polyorder 3
])
def test_half_width_for_spans_the_window_at_every_rate(rate, window, expected):
    h = half_width_for(window, 1.0 / rate, 3)
    assert h == expected
    spec = FeatureSpec.from_window(2, 1.0 / rate, window)
    assert spec.half_width == h and spec.lag == h
    assert spec.window_s == pytest.approx(2 * h / rate)


@pytest.mark.parametrize("window", [0.0, -0.1, float("nan"), float("inf")])
def test_half_width_for_refuses_a_bad_window(window):
    with pytest.raises(PwmpError, match="derivative window"):
        half_width_for(window, DT, 3)


def test_explicit_half_width_overrides_the_window():
    spec = FeatureSpec.from_window(2, DT, 0.5, half_width=3)
    assert spec.half_width == 3
    with pytest.raises(PwmpError, match="half_width"):
        FeatureSpec.from_window(2, DT, 0.5, half_width=-1)


def test_fit_config_builds_the_window_per_sample_period():
    assert FitConfig().derivative_window_s == DERIVATIVE_WINDOW_S
    assert FitConfig(half_width=3).feature_spec(3, DT).half_width == 3
    cfg = FitConfig(half_width=0, derivative_auto=False)  # from the window
    for rate in (125.0, 250.0, 1000.0):
        spec = cfg.feature_spec(3, 1.0 / rate)
        assert spec.half_width == half_width_for(DERIVATIVE_WINDOW_S, 1.0 / rate, 3)
        assert spec.tau_filter == cfg.tau_filter
    spec = FitConfig(half_width=5, tau_filter=True).feature_spec(3, DT)
    assert (spec.half_width, spec.tau_filter) == (5, True)


# --------------------------------------------------------------------- the τ filter

def test_smoother_taps_sum_to_one_and_keep_polynomials():
    for h, p in ((3, 2), (8, 3), (12, 4)):
        c0 = savgol_smoother(h, p)
        assert c0.shape == (2 * h + 1,) and c0.sum() == pytest.approx(1.0)
        s = np.arange(-h, h + 1, dtype=float)
        for deg in range(p + 1):
            assert float(c0 @ (0.3 + s) ** deg) == pytest.approx(0.3 ** deg, abs=1e-9)
    assert_allclose(savgol_smoother(1, 2), [0.0, 1.0, 0.0], atol=1e-12)  # identity


def test_torque_is_raw_without_the_filter_and_smoothed_with_it():
    rec = _rec()
    assert FeatureSpec(n_axes=2, dt=DT).torque(rec) is rec.tau
    spec = FeatureSpec(n_axes=2, dt=DT, half_width=8, polyorder=3, tau_filter=True)
    tau = spec.torque(rec)
    _, valid = spec.transform(rec)
    assert_array_equal(np.isfinite(tau).all(axis=1), valid)  # no row across a boundary
    # white noise: variance × Σ c0² (< 1)
    gain = float(np.sum(savgol_smoother(8, 3) ** 2))
    assert np.var(tau[valid]) == pytest.approx(gain * np.var(rec.tau), rel=0.35)
    assert np.var(tau[valid]) < 0.5 * np.var(rec.tau[valid])


def test_filter_leaves_a_cubic_torque_unchanged():
    n = 120
    t = np.arange(n) * DT
    cubic = np.stack([1 + t - 3 * t ** 2 + 5 * t ** 3, 2 - t ** 3], axis=1)
    rec = _rec(lengths=(n,), tau=cubic)
    spec = FeatureSpec(n_axes=2, dt=DT, half_width=6, polyorder=3, tau_filter=True)
    _, valid = spec.transform(rec)
    assert_allclose(spec.torque(rec)[valid], cubic[valid], rtol=0, atol=1e-9)


def test_old_feature_dicts_load_with_raw_torque():
    old = {"n_axes": 2, "dt": DT, "method": "savgol", "half_width": 3, "polyorder": 3,
           "use_measured_qd": True}
    spec = FeatureSpec.from_dict(old)
    assert (spec.half_width, spec.tau_filter) == (3, False)
    assert FeatureSpec.from_dict(old).to_dict() == old  # written as before: same id
    new = FeatureSpec(n_axes=2, dt=DT, half_width=9, tau_filter=True)
    assert FeatureSpec.from_dict(new.to_dict()) == new


# ------------------------------------------------ a fitted model: file, batch = stream

@pytest.fixture(scope="module")
def filtered_model():
    rec = simulate(4, 8.0, seed=5)
    cfg = FitConfig(th=0.3, degree=2, jobs=1, max_iter=100, tau_filter=True, half_width=0,
                    derivative_auto=False, derivative_window_s=0.04)
    return fit_model(rec, cfg, calibrate=calibrate_model), simulate(2, 6.0, seed=6)


def test_model_file_stores_the_window_and_the_filter(filtered_model):
    model, _ = filtered_model
    h = half_width_for(0.04, model.features.dt, 3)
    assert (model.features.half_width, model.features.tau_filter) == (h, True)
    back = loads(dumps(model)[0])
    assert back.features == model.features
    d = model_to_dict(model)
    assert d["features"]["tau_filter"] is True and d["features"]["half_width"] == h


def test_pipeline_stream_equals_detect_recording_with_the_filter(filtered_model):
    model, rec = filtered_model
    _, M_batch, _, rows = detect_recording(model, rec)
    pipe = RobotPipeline(model)
    Ms, ts = [], []
    rng = np.random.default_rng(3)
    for seg in rec.segments():
        pipe.reset()
        k = seg.start
        while k < seg.stop:
            stop = min(seg.stop, k + int(rng.integers(1, 40)))
            out = pipe.update(np.arange(k, stop) * model.features.dt, rec.q[k:stop],
                              rec.tau[k:stop])
            Ms.append(out.M)
            ts.append(out.t)
            k = stop
    M_stream = np.concatenate(Ms)
    assert_array_equal(np.concatenate(ts), rows * model.features.dt)
    assert_allclose(M_stream, M_batch, rtol=1e-12, atol=1e-12, equal_nan=True)
    assert np.isfinite(M_batch).any()


def test_info_and_fit_summary_show_the_window_in_samples_and_seconds(filtered_model):
    from pwmp.cli.fit import format_summary
    from pwmp.cli.info import describe, format_info

    model, _ = filtered_model
    h, ms = model.features.half_width, model.features.window_s * 1e3
    info = describe(model)
    assert info["features"]["window_s"] == pytest.approx(model.features.window_s)
    assert info["features"]["tau_filter"] is True
    text = format_info(info)
    assert f"half width {h} samples = window {ms:.1f} ms" in text
    assert "τ smoothed by the same window" in text
    summary = format_summary(model)
    assert f"features: savgol, half width {h} samples = window {ms:.1f} ms" in summary
    assert "τ raw" in FeatureSpec(n_axes=1, dt=DT).describe()


def test_docs_quote_the_code_defaults():
    import re
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    cfg = FitConfig()
    text = (root / "docs" / "modelling.md").read_text().replace("\n", " ")
    found = re.search(r"\*\*Default: h chosen per recording \(`FitConfig.derivative_auto`, "
                      r"`half_width=(\d+)`\), polyorder (\d+), τ (raw|filtered)\.\*\*", text)
    assert found, "docs/modelling.md no longer states the derivative defaults"
    assert cfg.derivative_auto
    assert (int(found.group(1)), int(found.group(2)), found.group(3) == "filtered") == (
        cfg.half_width, cfg.polyorder, cfg.tau_filter)


def test_exact_features_oracle_keeps_the_logged_torque():
    from pwmp.models.sim.oracle import ExactFeatures

    rec = _rec()
    spec = FeatureSpec(n_axes=2, dt=DT, half_width=5, tau_filter=True)
    n = rec.n_samples
    ex = ExactFeatures(spec, rec.q, np.zeros((n, 2)), np.zeros((n, 2)))
    assert ex.torque(rec) is rec.tau
    assert not np.array_equal(spec.torque(rec), rec.tau, equal_nan=True)


def test_cli_fit_options_set_the_window_and_the_filter():
    import argparse

    from pwmp.cli import fit as cli_fit

    parser = argparse.ArgumentParser()
    cli_fit.add_arguments(parser)
    base = ["data.csv", "-o", "m.pwmp"]
    cfg = cli_fit._config(parser.parse_args(base))
    assert (cfg.half_width, cfg.tau_filter) == (FitConfig().half_width,
                                                FitConfig().tau_filter)
    cfg = cli_fit._config(parser.parse_args(base + ["--derivative-window", "0.08",
                                                    "--tau-filter"]))
    assert (cfg.derivative_window_s, cfg.half_width, cfg.tau_filter) == (0.08, 0, True)
    assert cfg.feature_spec(2, DT).half_width == 10
    cfg = cli_fit._config(parser.parse_args(base + ["--derivative-window", "0.08",
                                                    "--half-width", "5"]))
    assert cfg.feature_spec(2, DT).half_width == 5
