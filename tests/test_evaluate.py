"""Evaluation report: eq. (6), the percentiles of eq. (22), sensitivity (eq. 30)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from pwmp.models.core.errors import PwmpError
from pwmp.models.fit.evaluate import (
    PERCENTILES,
    TRIVIAL_PERCENTILES,
    axis_scores,
    evaluate,
    BASELINES,
    format_table,
    trivial_percentile,
)
from pwmp.models.core.features import FeatureSpec, Normalizer
from pwmp.models.fit.fitting import FitConfig, fit_model
from pwmp.models.core.library import MonomialLibrary
from pwmp.models.core.model import AxisModel, PwmpModel
from pwmp.models.core.polyset import PolynomialSet
from pwmp.models.core.recording import Recording
from pwmp.models.sim.simulate import simulate

# ------------------------------------------------------------------- eq. (6)


def test_trivial_percentile_formula_by_hand():
    y = np.array([-1.0, 0.5, 3.0, 2.0])  # Δy = 4
    assert trivial_percentile(90, y, 3) == pytest.approx(0.9 * 4 / (2 * 2))
    assert trivial_percentile(50, y, 2) == pytest.approx(0.5 * 4 / 2)
    assert trivial_percentile(99, y, 11) == pytest.approx(0.99 * 4 / 20)
    assert trivial_percentile(50, y, 1) == float("inf")
    assert trivial_percentile(50, y, 0) == float("inf")


@pytest.mark.parametrize("n_m", [2, 3, 5, 9])
@pytest.mark.parametrize("q", TRIVIAL_PERCENTILES)
def test_trivial_percentile_is_the_error_of_n_m_constants(n_m, q):
    # Remark 1: n_m constants evenly spread over uniform y reach eq. (6).
    y = np.random.default_rng(n_m).uniform(-2.0, 5.0, 200_000)
    levels = np.linspace(y.min(), y.max(), n_m)
    e = np.min(np.abs(y[:, None] - levels[None, :]), axis=1)
    assert np.percentile(e, q) == pytest.approx(trivial_percentile(q, y, n_m), rel=0.01)


def test_axis_scores_by_hand():
    e = np.array([0.0, 0.1, 0.2, 0.3, np.nan])
    y = np.array([1.0, -2.0, 2.0, -4.0, 100.0])
    s = axis_scores(e, y, n_m=2)
    y_med = 2.0  # median |y| of the rows with a residual
    for q in PERCENTILES:
        assert s["percentiles"][str(q)] == pytest.approx(
            np.percentile(e[:4], q) / y_med)
    assert s["trivial"]["50"] == pytest.approx(0.5 * 6.0 / 2 / y_med)
    assert s["mae"] == pytest.approx(0.15)
    assert s["mse"] == pytest.approx(np.mean(e[:4] ** 2))
    assert s["coverage"] == pytest.approx(0.8) and s["n_samples"] == 5
    # nothing in the domain (or n_m = 0): NaN scores and zero coverage, no crash
    empty = axis_scores(np.full(3, np.nan), np.ones(3), 2)
    assert empty["coverage"] == 0.0 and np.isnan(empty["mae"])
    assert all(np.isnan(v) for v in empty["percentiles"].values())


# ------------------------------------------------------------- evaluate()

@pytest.fixture(scope="module")
def fitted():
    rec = simulate(3, 10.0, seed=21)
    model = fit_model(rec, FitConfig(th=0.3, degree=2, jobs=1, max_iter=200))
    return model, rec


@pytest.fixture(scope="module")
def report(fitted):
    model, _ = fitted
    return evaluate(model, simulate(2, 10.0, seed=22))


def test_report_keys_and_types(report, fitted):
    model, _ = fitted
    assert set(report) == {"axes"}
    assert list(report["axes"]) == [str(a.axis) for a in model.axes] == \
        ["1", "2", "3", "4"]
    for axis, s in report["axes"].items():
        assert set(s) == {"percentiles", "trivial", "mae", "mse", "coverage",
                          "n_samples", "sensitivity", "n_models", "n_coeffs",
                          "fit_seconds", "baselines"}
        assert set(s["baselines"]) == {*BASELINES, "n_samples"}
        for b in BASELINES:
            assert list(s["baselines"][b]) == [str(q) for q in PERCENTILES]
            assert all(type(v) is float for v in s["baselines"][b].values())
        assert list(s["percentiles"]) == [str(q) for q in PERCENTILES]
        assert list(s["trivial"]) == [str(q) for q in TRIVIAL_PERCENTILES]
        assert all(type(v) is float for v in s["percentiles"].values())
        assert all(type(v) is float for v in s["trivial"].values())
        for k in ("mae", "mse", "coverage", "sensitivity", "fit_seconds"):
            assert type(s[k]) is float, k
        for k in ("n_samples", "n_models", "n_coeffs"):
            assert type(s[k]) is int, k
        a = model.axis(int(axis))
        assert (s["n_models"], s["n_coeffs"]) == (a.n_models, a.n_coeffs)
        assert 0.0 < s["coverage"] <= 1.0 and s["mse"] >= s["mae"] ** 2
    json.dumps(report)  # plain data


def test_percentiles_are_monotone(report):
    for s in report["axes"].values():
        p = [s["percentiles"][str(q)] for q in PERCENTILES]
        t = [s["trivial"][str(q)] for q in TRIVIAL_PERCENTILES]
        assert all(np.isfinite(p)) and p == sorted(p)
        assert t == sorted(t)


def test_sensitivity_of_the_fitted_model_exceeds_one(report):
    # A tiny model (3 trajectories of 10 s): a 10 % torque error must raise the mean
    # residual on most axes; one axis of such a small fit may be indifferent.
    sens = [s["sensitivity"] for s in report["axes"].values()]
    assert np.median(sens) > 1.0 and sum(v > 1.0 for v in sens) >= 3


def test_evaluate_axis_mismatch(fitted):
    model, _ = fitted
    rec = simulate(1, 2.0, seed=0)
    two = Recording(t=rec.t, q=rec.q[:, :2], tau=rec.tau[:, :2],
                    trajectory=rec.trajectory)
    with pytest.raises(PwmpError, match="model expects 4"):
        evaluate(model, two)


def test_format_table(report):
    text = format_table(report)
    lines = text.splitlines()
    assert len(lines) == 2 + len(report["axes"])
    assert "M95" in lines[0] and "triv99" in lines[0] and "sens" in lines[0]
    assert "zero95" in lines[0] and "sngl95" in lines[0]
    assert [ln.split()[0] for ln in lines[2:]] == list(report["axes"])


# ---------------------------------------------------------- a model of exact data

def _exact_model_and_recording(scale, offset=0.0):
    """τ1 = 2 + 3 q1 + 0.5 q2², τ2 = −1 + q2: the model holds exactly these."""
    n = 400
    t = np.arange(n) * 0.01
    q = np.column_stack([np.sin(1.3 * t) + 0.5 * np.sin(3.1 * t), np.cos(0.7 * t)])
    tau = np.column_stack([2 + 3 * q[:, 0] + 0.5 * q[:, 1] ** 2, -1 + q[:, 1]])
    rec = Recording(t=t, q=q, tau=tau, trajectory=np.zeros(n, dtype=np.int64))
    spec = FeatureSpec(n_axes=2, dt=0.01)
    norm = Normalizer.from_dict({"percentile": 99.0, "scale": list(scale)})
    lib = MonomialLibrary(degree=2).fit(6)
    idx = {tuple(int(v) for v in e): j for j, e in enumerate(lib.exponents_)}
    s = norm.scale_

    def term(**powers):
        e = [0] * 6
        for k, p in powers.items():
            e[int(k[1:]) - 1] = p
        return idx[tuple(e)]

    axes = [
        AxisModel(axis=1, polyset=PolynomialSet(
            lib, [np.array([term(), term(x1=1), term(x2=2)])],
            [np.array([2.0 + offset, 3.0 * s[0], 0.5 * s[1] ** 2])]),
            y_scale=1.0, y_ref=1.0),
        AxisModel(axis=2, polyset=PolynomialSet(
            lib, [np.array([term(), term(x2=1)]), np.array([term()])],
            [np.array([-1.0, s[1]]), np.array([5.0])]), y_scale=1.0, y_ref=1.0),
    ]
    model = PwmpModel(features=spec, normalizer=norm, library=lib, axes=axes,
                      x_lo=np.full(6, -np.inf), x_hi=np.full(6, np.inf))
    return model, rec


def test_sensitivity_exceeds_one_for_a_model_of_exact_data():
    model, rec = _exact_model_and_recording(scale=[1.7, 0.9, 1, 1, 1, 1])
    rep = evaluate(model, rec)
    for s in rep["axes"].values():
        assert s["percentiles"]["99"] < 1e-12 and s["mae"] < 1e-12
        assert s["sensitivity"] > 1e6
    # a model 0.5 below the data: e = 0.5, e with the fault = |0.1 τ + 0.5|
    off, rec = _exact_model_and_recording(scale=[1.7, 0.9, 1, 1, 1, 1], offset=-0.5)
    s1 = evaluate(off, rec)["axes"]["1"]
    _, valid = off.features.transform(rec)
    want = np.mean(np.abs(0.1 * rec.tau[valid, 0] + 0.5)) / 0.5
    assert s1["sensitivity"] == pytest.approx(want, rel=1e-9)
    assert 1.0 < s1["sensitivity"] < 1e3


def test_sensitivity_of_a_zero_residual_model_is_not_nan():
    # unit scales: P(x) and τ are computed by the very same float operations
    model, rec = _exact_model_and_recording(scale=[1, 1, 1, 1, 1, 1])
    rep = evaluate(model, rec)
    assert rep["axes"]["2"]["mae"] == 0.0
    assert rep["axes"]["2"]["sensitivity"] > 1.0


# ------------------------------------------------------------- baselines
def test_baselines_are_on_the_model_rows_and_ordered(report, fitted):
    """Same rows as M_q (n_samples = the finite residuals); the zero predictor's M50 is
    1 by construction (median |y| / median |y|); one least-squares fit of the library
    on these rows beats predicting zero."""
    for s in report["axes"].values():
        base = s["baselines"]
        assert base["n_samples"] == round(s["coverage"] * s["n_samples"])
        assert base["zero"]["50"] == pytest.approx(1.0)
        for b in BASELINES:
            p = [base[b][str(q)] for q in PERCENTILES]
            assert all(np.isfinite(p)) and p == sorted(p)
        assert base["single"]["95"] < base["zero"]["95"]


def test_single_regressor_recovers_a_planted_polynomial():
    """y exactly in the span of the degree-2 terms: the single fit's residual is ~0;
    a degree-3 term outside it is left in the residual."""
    from pwmp.models.core.library import MonomialLibrary
    from pwmp.models.fit.evaluate import single_regressor_residual

    rng = np.random.default_rng(3)
    X = rng.uniform(-1, 1, size=(5000, 3))
    lib = MonomialLibrary(degree=3).fit(3)
    y = 0.5 + X[:, 0] - 2.0 * X[:, 1] * X[:, 2]
    assert np.max(single_regressor_residual(lib, X, y, max_rows=1000)) < 1e-6
    e = single_regressor_residual(lib, X, y + X[:, 0] ** 3)
    assert np.percentile(e, 95) > 0.05


def test_an_axis_with_one_polynomial_still_has_a_comparison(report):
    """eq. (6) is inf for n_m = 1; the baselines are finite there."""
    ones = [s for s in report["axes"].values() if s["n_models"] == 1]
    for s in ones:
        assert s["trivial"]["99"] == float("inf")
        assert np.isfinite(s["baselines"]["single"]["95"])


def test_evaluate_without_baselines_scores_any_candidate_model(fitted):
    """baselines=False: no ``baselines`` key, the table still prints (nan columns); the
    zoo benchmark scores its peers and oracles, which have no library, this way."""
    from pwmp.models.fit.evaluate import evaluate, format_table

    model, test = fitted
    rep = evaluate(model, test, baselines=False)
    assert all("baselines" not in s for s in rep["axes"].values())
    assert "nan" in format_table(rep)
    full = evaluate(model, test)
    assert all("baselines" in s for s in full["axes"].values())


def test_evaluate_scores_a_duck_typed_model_without_a_payload_attribute(fitted):
    """The zoo benchmark's oracles and peers have candidate errors but no ``payload``:
    evaluate(..., baselines=False) scores them with eq. (6) over their candidates."""
    from pwmp.models.fit.evaluate import evaluate
    from pwmp.models.sim.oracle import OracleModel

    model, test = fitted
    oracle = OracleModel.from_model(model)
    assert not hasattr(oracle, "payload")
    rep = evaluate(oracle, test, baselines=False)
    n_payloads = oracle.axes[0].n_models
    assert n_payloads >= 2
    assert all(np.isfinite(v) for s in rep["axes"].values() for v in s["trivial"].values())
