"""Pure pieces of the development diagnostics (benchmarks/stencil_pair_benchmark.py,
benchmarks/feature_error_benchmark.py, benchmarks/model_limit_benchmark.py,
benchmarks/residual_budget_benchmark.py, benchmarks/auto_directions_benchmark.py): the
moving mean they score, the share of variance a term explains and the report of
--auto's payload-direction decisions."""

from __future__ import annotations

import math
import sys
from pathlib import Path

import numpy as np
import pytest

BENCH = Path(__file__).resolve().parents[1] / "benchmarks"
sys.path.insert(0, str(BENCH))

pytest.importorskip("pinocchio")   # the benchmarks import the zoo's arms

from auto_directions_benchmark import plot, report  # noqa: E402
from residual_budget_benchmark import explained  # noqa: E402
from zoo_dev_fit import moving_mean  # noqa: E402

from pwmp.models.core.metrics import windowed_metric  # noqa: E402


def test_moving_mean_is_eq1s_mean_metric_on_complete_windows():
    e = np.random.default_rng(0).exponential(0.1, (500, 3))
    ours = moving_mean(e, 50)
    ref = np.column_stack([windowed_metric(e[:, [a]], "mean", 50)[0] for a in range(3)])
    assert ours.shape == (451, 3)
    np.testing.assert_allclose(ours, ref[49:], rtol=1e-12)


def test_moving_mean_counts_out_of_domain_rows_as_zero():
    e = np.ones((10, 1))
    e[3] = np.nan
    assert moving_mean(e, 5)[:, 0].tolist() == [0.8, 0.8, 0.8, 0.8, 1.0, 1.0]


def test_explained_share_of_variance():
    rng = np.random.default_rng(1)
    t = rng.standard_normal(2000)
    r = 2.0 * t + 0.5 + 0.5 * rng.standard_normal(2000)
    assert explained(r, t[:, None]) == pytest.approx(4.0 / 4.25, abs=0.03)
    assert explained(r, rng.standard_normal((2000, 1))) < 0.01
    assert np.isnan(explained(np.ones(10), t[:10, None]))


def _decision(robot, chosen, dets, refused=None):
    cands = [{"directions": k, "detection_rate": d, "n_episodes": 100,
              "false_alarms_per_hour": 0.0, "median_delay": 1.5, "fit_seconds": 9.0}
             for k, d in enumerate(dets, start=1)]
    return {"robot": robot, "rate_hz": 100.0, "n_tools": 2, "candidates": cands,
            "chosen": chosen, "refused": refused}


def test_the_direction_report_marks_the_chosen_row_and_a_refusal(tmp_path):
    rows = [_decision("ur5-5", 2, [0.292, 0.472]), _decision("panda-3", None, [],
                                                             refused="no candidate")]
    text = report(rows, "python benchmarks/auto_directions_benchmark.py")
    lines = [ln for ln in text.splitlines() if ln.startswith("| ur5-5")]
    assert len(lines) == 2
    assert "| 1 | 29.2 |" in lines[0] and "chosen" not in lines[0]
    assert "| 2 | 47.2 |" in lines[1] and lines[1].endswith("**chosen** |")
    assert "| panda-3 |" in text and "refused: no candidate" in text
    plot(rows, tmp_path / "d.png")
    assert (tmp_path / "d.png").stat().st_size > 1000


def test_what_if_report_gives_every_case_per_axis_and_its_mean():
    from what_if_benchmark import CASES
    from what_if_benchmark import report as what_if_report

    ratio = {c: [1.0 + k, 2.0 + k] for k, c in enumerate(CASES)}
    text = what_if_report([{"robot": "ur5-1", "rate_hz": 250.0, "n_tools": 1,
                            "ratio": ratio}], "python benchmarks/what_if_benchmark.py")
    row = next(line for line in text.splitlines() if line.startswith("| ur5-1"))
    assert row == ("| ur5-1 (250, 1) | 1.00 2.00 [1.50] | 2.00 3.00 [2.50] | "
                   "3.00 4.00 [3.50] | 4.00 5.00 [4.50] |")


@pytest.mark.parametrize("h", [2, 4, 15, 25])
def test_the_matched_kernel_is_what_the_qdd_stencil_applies_to_qdd(h):
    """benchmarks/feature_error_benchmark.py: c = Δ²w for the q̈ taps c, so the stencil
    on q equals w on the second difference of q; w is a symmetric smoothing kernel
    (sums to 1, zero at both ends)."""
    from feature_error_benchmark import matched_taps

    from pwmp.models.core.features import apply_stencil, savgol_stencils

    w = matched_taps(h, 3)
    q = np.random.default_rng(h).standard_normal((200, 1)).cumsum(axis=0)
    d2 = np.zeros_like(q)
    d2[1:-1] = q[2:] - 2 * q[1:-1] + q[:-2]
    np.testing.assert_allclose(apply_stencil(q, savgol_stencils(h, 3)[1]),
                               apply_stencil(d2, w), rtol=1e-9, atol=1e-9)
    assert w.sum() == pytest.approx(1.0)
    assert abs(w[0]) < 1e-12 and abs(w[-1]) < 1e-12
    np.testing.assert_allclose(w, w[::-1], atol=1e-12)


def test_the_feature_error_report_gives_ratios_to_the_exact_motion():
    from feature_error_benchmark import VARIANTS
    from feature_error_benchmark import report as fe_report

    var = {v: {"floor": [1.0 + k, 2.0 + 2 * k], "tail": [2.0 * (1 + k), 4.0 * (1 + k)]}
           for k, v in enumerate(VARIANTS)}
    text = fe_report([{"robot": "ur5-1", "rate_hz": 250.0, "h": 15, "window": 250,
                       "variants": var, "qdd_slope": [1.01, 1.02]}], "cmd")
    row = next(line for line in text.splitlines() if line.startswith("| ur5-1 (250, 15)"))
    assert row.startswith("| ur5-1 (250, 15) | 2.00, 2.00 | 3.00, 3.00 |")
    assert row.endswith("| 1.010–1.020 |")


def test_the_tradeoff_pools_every_robot_of_a_run():
    """benchmarks/zoo_tradeoff.py: detected over excited and onsets over hours summed
    over the robots; a model one robot lacks is not pooled; the σ variant is no rule."""
    from zoo_tradeoff import pooled, rules_of

    def robot(det, onsets, hours):
        eps = {f"fitted|{k}|{s:g}": {"detected": det, "excited": 10, "detectable": 0,
                                     "rel_rate": float("nan"), "loc_ok": det - 1,
                                     "loc_n": det}
               for k, s in (("relative", 0.1), ("friction", 0.1), ("bias", 0.12))}
        return {"episodes": eps, "false_alarms": {
            "fitted": {"onsets": onsets, "hours": hours},
            "fitted+c:eq2": {"onsets": 0, "hours": hours},
            "fitted+c:eq2σ": {"onsets": 0, "hours": hours}}}
    run = [robot(9, 3, 1.0), robot(3, 1, 3.0)]
    # (27 + 9) of 60 detected; (24 + 6) of the 36 localised
    got = pooled(run, "fitted")
    assert got[:4] == (60.0, 1.0, 4, 4.0) and got[4] == pytest.approx(100 * 30 / 36)
    assert math.isnan(got[5])                      # no relative 5 % episodes here
    assert pooled(run, "oracle") is None
    assert rules_of(run) == ["eq2"]


def test_the_tool_gain_report_gives_the_gain_the_shares_and_the_sensitivities():
    from tool_gain_benchmark import report as tool_report

    sens = {"one tool": [0.2, 0.4], "tools": [0.5, 0.7], "oracle": [1.0, 0.8]}
    rows = [{"robot": "ur5-5", "rate_hz": 100.0, "n_tools": 2, "gain": 0.126, "kept": 2,
             "shares": [0.58, 0.42], "agreement": 0.7, "sensitivity": sens},
            {"robot": "ur5-1", "rate_hz": 250.0, "n_tools": 1, "gain": 0.05, "kept": 1,
             "shares": None, "agreement": None, "sensitivity": sens}]
    lines = tool_report(rows, "cmd").splitlines()
    assert "| ur5-5 (100, 2) | 12.6 % | 2 (58 / 42 %) | 70 % | 0.30 | 0.60 | 0.90 |" \
        in lines
    assert "| ur5-1 (250, 1) | 5.0 % | 1 | – | 0.30 | 0.60 | 0.90 |" in lines


def test_a_mass_per_row_segment_is_the_models_own_residual(warm_arm):
    """benchmarks/model_limit_benchmark.py: with every row its own segment the pooled
    mass is the model's per-row m̂, so e is the model's own; one segment for the whole
    trajectory pools it (another e, finite where the model's is)."""
    from model_limit_benchmark import segment_mass_errors

    model, test = warm_arm.model, warm_arm.test
    sub = test.select_trajectories(test.trajectory_ids()[:1])
    X, valid = model.features.transform(sub)
    X, tau = X[valid], sub.tau[valid]
    own = np.column_stack([c[:, 0] for c in model.candidate_errors(X, tau)])
    per_row = segment_mass_errors(model, X, tau, np.arange(X.shape[0]))
    np.testing.assert_allclose(per_row, own, rtol=1e-9, atol=1e-12)
    pooled = segment_mass_errors(model, X, tau, np.zeros(X.shape[0], dtype=int))
    assert np.isfinite(pooled[np.isfinite(own)]).all()
    assert not np.allclose(pooled[np.isfinite(own)], own[np.isfinite(own)])
    assert model.payload.__class__.__name__ == "PayloadRange"   # put back


def test_exact_rows_give_the_truth_of_whole_trajectories(warm_arm):
    from model_limit_benchmark import ExactRows

    rec, truth, spec = warm_arm.rec, warm_arm.truth, warm_arm.model.features
    exact = ExactRows(spec, rec, truth)
    ids = rec.trajectory_ids()[[1, 3]]
    sub = rec.select_trajectories(ids)
    X, valid = exact.transform(sub)
    rows = np.isin(rec.trajectory, ids)
    np.testing.assert_array_equal(X[:, :rec.n_axes], truth.q[rows])
    np.testing.assert_array_equal(X[:, 2 * rec.n_axes:], truth.qdd[rows])
    np.testing.assert_array_equal(valid, spec.transform(sub)[1])
    assert exact.half_width == spec.half_width and exact.torque(sub) is sub.tau
    with pytest.raises(SystemExit, match="not whole trajectories"):
        exact.transform(warm_arm.test)


def test_the_model_limit_report_gives_each_ratio_and_its_mean():
    from model_limit_benchmark import VARIANTS
    from model_limit_benchmark import report as ml_report

    ratio = {v: [1.0 + k, 3.0 + k] for k, v in enumerate(VARIANTS)}
    text = ml_report([{"robot": "panda-2", "rate_hz": 200.0, "n_tools": 2,
                       "rms_ratio": ratio, "tail_ratio": ratio}], "cmd")
    row = next(line for line in text.splitlines() if line.startswith("| panda-2 (200, 2)"))
    assert row == "| panda-2 (200, 2) | " + " | ".join(
        f"{1.0 + k:.2f} {3.0 + k:.2f} [{2.0 + k:.2f}]" for k in range(len(VARIANTS))) + " |"
    assert row.startswith("| panda-2 (200, 2) | 1.00 3.00 [2.00] | 2.00 4.00 [3.00] |")


def test_the_slow_second_coordinate_converges_to_a_constant_tool(monkeypatch):
    """benchmarks/model_limit_benchmark.py: rows made of a per-row mass along g and a
    constant second coordinate s along g2 are explained once ŝ has converged (e → 0),
    and the state carries ŝ to the next call, which then explains its rows at once."""
    from types import SimpleNamespace

    import model_limit_benchmark as ml

    from pwmp.models.core.payload import PayloadRange

    rng = np.random.default_rng(0)
    n, A, s_true = 4000, 3, 0.7
    g, g2 = rng.normal(size=(n, A)), rng.normal(size=(n, A))
    m = rng.uniform(0.0, 2.0, size=n)
    d0 = m[:, None] * g + s_true * g2
    monkeypatch.setattr(ml, "signed_parts", lambda model, X, tau: (d0, d0 - g, d0 - g2))
    model = SimpleNamespace(payload=PayloadRange(-0.1, 2.1, (1.0, 2.0, 1.0), (-0.1, 1.1)),
                            features=SimpleNamespace(dt=0.01))
    state = {}
    e = ml.slow_second_errors(model, None, None, 1.0, state)
    assert e[:10].max() > 1e-3                    # ŝ starts mid-range
    assert e[-100:].max() < 1e-9 and state["s"] == pytest.approx(s_true, abs=1e-9)
    again = ml.slow_second_errors(model, None, None, 1.0, state)
    assert again.max() < 1e-9
