"""A payload range with tools (pwmp.models.core.payload ``tools``, PayloadRangeFitter
``tools``): each row picks the tool, of its own offset and payload direction, whose
clipped mass leaves the least weighted error over every axis; the fit of a two-tool zoo
arm through fit_model, the residual plan, the model file, the CLI and `pwmp info`."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest
from pwmp.models.core.errors import PwmpError
from pwmp.models.core.payload import PayloadRange

sys.path.insert(0, str(Path(__file__).parent))
from _payload_models import check_plan_and_file, polynomial_residuals  # noqa: E402

RNG = np.random.default_rng(5)
W = (1.0, 2.0, 3.0, 0.5)


def _synthetic(n=400, noise=0.0):
    """Three tools: row i is tool k_i with mass m_i along its own change g_k (the
    residuals y − P_j of the tools' pairs)."""
    pr = PayloadRange(0.0, 2.0, W, tools=((0.0, 1.0), (-0.5, 3.0)))
    k = RNG.integers(0, 3, n)
    m = np.where(k == 0, RNG.uniform(0, 2, n), np.where(k == 1, RNG.uniform(0, 1, n),
                                                        RNG.uniform(-0.5, 3.0, n)))
    offset = RNG.normal(size=(3, 4)) * 3.0   # tool k's P_k0 against the truth
    g = RNG.normal(size=(3, n, 4))
    d = []
    for j in range(3):   # y − P_j0 = (truth − P_j0): the row's own tool leaves m·g
        own = (k == j)[:, None]
        r = np.where(own, m[:, None] * g[j], offset[j] + m[:, None] * g[j]
                     + RNG.normal(size=(n, 4)))
        r = r + noise * RNG.normal(size=(n, 4))
        d += [r, r - g[j]]
    return pr, d, k, m


def _brute(pr, d):
    """Per row, the tool of least Σ w e² over a fine grid of each tool's mass range."""
    w = np.asarray(pr.weights)
    best, tool = np.full(d[0].shape[0], np.inf), np.zeros(d[0].shape[0], int)
    for j, (lo, hi) in enumerate(((pr.lo, pr.hi), *pr.tools)):
        r, g = d[2 * j], d[2 * j] - d[2 * j + 1]
        grid = np.linspace(lo, hi, 2001)
        cost = (((r[:, None, :] - grid[None, :, None] * g[:, None, :]) ** 2) * w).sum(-1)
        c = cost.min(axis=1)
        tool = np.where(c < best, j, tool)
        best = np.minimum(c, best)
    return tool, best


def test_every_row_picks_its_own_tool_and_mass():
    pr, d, k, m = _synthetic()
    assert pr.n_tools == 3 and pr.n_polynomials == 6 and pr.n_directions == 1
    assert np.array_equal(pr.tool_of(*d), k)
    assert np.abs(pr.errors(*d)).max() < 1e-9


def test_the_choice_is_the_least_weighted_error_over_every_tools_range():
    """Noisy rows: the tool picked and its cost match a grid search over each tool's
    range (the clipped mass is the 1-D minimum), to the grid's resolution."""
    pr, d, _, _ = _synthetic(n=60, noise=0.5)
    tool, best = _brute(pr, d)
    e = pr.signed(*d)
    cost = ((e ** 2) * np.asarray(W)).sum(-1)
    assert np.all(cost <= best + 1e-9)
    np.testing.assert_allclose(cost, best, rtol=1e-4, atol=1e-9)
    assert np.mean(pr.tool_of(*d) == tool) > 0.95


def test_one_row_and_a_batch_give_the_same_bits_and_nan_rows_stay_nan():
    pr, d, _, _ = _synthetic(n=50, noise=0.1)
    d[0][3, 1] = np.nan                    # axis 2 of row 3 outside its domain
    for x in d:
        x[7, :] = np.nan                   # row 7: no axis left
    batch = pr.errors(*d)
    rows = np.vstack([pr.errors(*(x[i:i + 1] for x in d)) for i in range(50)])
    assert np.array_equal(batch, rows, equal_nan=True)
    assert np.isnan(batch[7]).all() and np.isfinite(batch[3, [0, 2, 3]]).all()


def test_a_fault_on_one_axis_does_not_pick_a_tool_for_that_axis_alone():
    """One tool for every axis: a bias on axis 1 of a tool-0 row cannot be hidden by
    tool 1 unless tool 1 explains every axis better."""
    pr = PayloadRange(0.0, 1.0, (1.0, 1.0, 1.0), tools=((0.0, 1.0),))
    g0, g1 = np.array([[1.0, 1.0, 1.0]]), np.array([[0.0, 1.0, -1.0]])
    r0 = 0.5 * g0 + np.array([[0.3, 0.0, 0.0]])          # tool 0, a fault on axis 1
    r1 = r0 + np.array([[-0.3, 2.0, 2.0]])                # tool 1 fits axis 1 only
    e = pr.errors(r0, r0 - g0, r1, r1 - g1)
    assert pr.tool_of(r0, r0 - g0, r1, r1 - g1)[0] == 0
    assert e[0, 0] > 0.15


def test_the_map_round_trips_and_maps_without_tools_stay_as_they_were():
    pr = _synthetic(n=2)[0]
    assert PayloadRange.from_dict(pr.to_dict()) == pr
    plain = PayloadRange(0.0, 1.0, (1.0,))
    assert "tools" not in plain.to_dict() and plain.n_polynomials == 2


@pytest.mark.parametrize("kw, match", [
    ({"tools": ()}, "one per tool"),
    ({"tools": ((1.0, 0.0),)}, "not"),
    ({"tools": ((0.0, np.inf),)}, "not"),
    ({"tools": ((0.0, 1.0),), "second": (0.0, 1.0)}, "do not mix"),
])
def test_bad_tools_fail_in_one_line(kw, match):
    with pytest.raises(PwmpError, match=match):
        PayloadRange(0.0, 1.0, (1.0, 1.0), **kw)


def test_the_residuals_must_be_one_per_polynomial():
    pr, d, _, _ = _synthetic(n=5)
    with pytest.raises(PwmpError, match="5 residuals for 6 polynomials"):
        pr.errors(*d[:5])


# -------------------------------------------------------------- a two-tool arm, fitted
@pytest.fixture(scope="module")
def arm(two_tool_fit):
    """conftest's ``two_tool_arm`` (ur5-5, 8 × 12 s) fitted with one and with two
    tools."""
    return two_tool_fit(payload_tools=2)


def test_the_fit_keeps_both_tools_and_the_rows_pick_the_true_one(arm):
    """Two tools kept (their gain over the 8 % that keeps them, both used), and the
    tool each row picks is the true tool on ≥ 75 % of the rows (measured 81 %; the
    tools look alike where the arm rests)."""
    fit = arm.two.metadata["payload_fit"]
    assert fit["tools"] == fit["tools_asked"] == 2 and fit["second_gain"] >= 0.08
    assert min(fit["tool_shares"]) > 0.2
    pr = arm.two.payload
    assert pr.n_tools == 2 and {a.n_models for a in arm.two.axes} == {4}
    d, valid = polynomial_residuals(arm.two, arm.rec)
    X = arm.two.features.transform(arm.rec)[0][valid]
    signed = np.hstack(arm.two._candidate_errors_generic(
        X, arm.two.features.torque(arm.rec)[valid], signed=True))
    for x in d:   # out of an axis' domain, as the model's
        x[~np.isfinite(signed)] = np.nan
    np.testing.assert_allclose(pr.signed(*d), signed, rtol=1e-9, atol=1e-12)
    assert np.isfinite(signed).mean() > 0.9
    tool = np.asarray(arm.truth.tool)[valid]
    picked = pr.tool_of(*d)
    assert max(np.mean(picked == tool), np.mean(picked != tool)) >= 0.75


def test_the_tools_explain_what_one_direction_leaves(arm):
    """The fit's residual variance 1/w_a is lower with the tools on most axes."""
    w1, w2 = np.array(arm.one.payload.weights), np.array(arm.two.payload.weights)
    assert np.median(w2 / w1) > 1.1, (w1, w2)
    assert np.all(w2 >= 0.9 * w1)


def test_the_residual_plan_and_the_model_file_hold_a_pair_per_tool(arm, tmp_path):
    from pwmp.models.core.modelfile import SCHEMA_LOAD, SCHEMA_VERSION, SCHEMA_WARMUP

    assert arm.two.payload.n_polynomials == 4
    check_plan_and_file(arm.two, arm.rec, tmp_path, SCHEMA_VERSION)
    assert SCHEMA_VERSION == 5
    check_plan_and_file(arm.one, arm.rec, tmp_path,
                        SCHEMA_WARMUP if arm.one.warmup is not None else SCHEMA_LOAD)


def test_tools_that_remove_too_little_are_not_kept(arm):
    """Above the gain the fit removes, one tool stays, and the summary says why."""
    from pwmp.models.fit.payload_range import PayloadRangeFitter, describe_tools

    model = arm.one
    X, valid = model.features.transform(arm.rec)
    Xn, Y = model.normalise(X[valid]), model.features.torque(arm.rec)[valid]
    scale = [a.y_scale for a in model.axes]
    f = PayloadRangeFitter(model.library, block_rows=25, tools=2, min_tool_gain=0.99
                           ).fit(Xn, Y / scale, arm.rec.trajectory[valid], y_scale=scale)
    assert f.tools_ == 1 and f.payload_.tools is None and 0 < f.gain_ < 0.99
    assert {p.n_models for p in f.polysets_.values()} == {2}
    line = describe_tools({"tools": 1, "tools_asked": 2, "second_gain": f.gain_,
                           "min_tool_gain": 0.99})
    assert line.startswith("1 kept: 2 removed") and "under the 99 %" in line


@pytest.mark.parametrize("kw, match", [
    ({"tools": 0}, "tools is an integer in 1..4"),
    ({"tools": 5}, "tools is an integer in 1..4"),
    ({"tools": True}, "tools is an integer"),
    ({"tools": 2, "directions": 2}, "tools need one payload direction"),
    ({"tools": 2, "min_tool_gain": 1.0}, "min_tool_gain must be in"),
])
def test_the_fitter_refuses_bad_tools(arm, kw, match):
    from pwmp.models.fit.payload_range import PayloadRangeFitter

    model = arm.one
    X, valid = model.features.transform(arm.rec)
    with pytest.raises(PwmpError, match=match):
        PayloadRangeFitter(model.library, **kw).fit(
            model.normalise(X[valid]), model.features.torque(arm.rec)[valid])


def test_cli_fits_tools_and_info_reports_them(arm, tmp_path, capsys):
    from pwmp.cli import main
    from pwmp.models.core.recording import save_recording

    data = tmp_path / "fit.csv.gz"
    save_recording(arm.rec, data)
    out = tmp_path / "tools.pwmp"
    rc = main(["fit", str(data), "-o", str(out), "--urdf", arm.cfg.urdf,
               "--payload-tools", "2", "--jobs", "1", "--resample"])
    got = capsys.readouterr()
    assert rc == 0, got.err
    assert "up to 2 tools" in got.out + got.err, got
    assert "tools: 2 kept (they remove" in got.out + got.err, got
    assert main(["info", str(out)]) == 0
    text = capsys.readouterr().out
    assert "payload    2 tools, each sample picking one" in text
    assert "tools      2 kept" in text
    for extra, flag in ((["--mode", "merged"], "--payload-tools applies to the continuous"),
                        (["--payload-directions", "2"], "tools need one payload direction"),
                        (["--auto"], "drop --auto or --payload-tools")):
        rc = main(["fit", str(data), "-o", str(tmp_path / "m.pwmp"), "--urdf",
                   arm.cfg.urdf, "--payload-tools", "2", "--jobs", "1", "--resample",
                   *extra])
        last = capsys.readouterr().err.strip().splitlines()[-1]
        assert rc != 0 and flag in last, last


def test_a_fit_stopped_by_its_iteration_cap_says_so(arm):
    """converged_ is False when an alternation ends on max_iter, and the fit's warning
    line names the cap; the default fit of the arm settles."""
    from pwmp.models.fit.fitting import unsettled_payload_fit
    from pwmp.models.fit.payload_range import PayloadRangeFitter

    assert arm.one.metadata["payload_fit"]["converged"] is True
    assert arm.two.metadata["payload_fit"]["converged"] is True
    model = arm.one
    X, valid = model.features.transform(arm.rec)
    Xn, Y = model.normalise(X[valid]), model.features.torque(arm.rec)[valid]
    scale = [a.y_scale for a in model.axes]
    f = PayloadRangeFitter(model.library, block_rows=25, tools=2, max_iter=2).fit(
        Xn, Y / scale, arm.rec.trajectory[valid], y_scale=scale)
    assert f.converged_ is False and f.n_iter_ == 4
    assert unsettled_payload_fit({"converged": True, "max_iter": 2}) == []
    (line,) = unsettled_payload_fit({"converged": False, "max_iter": 2})
    assert line.startswith("the payload fit stopped at its 2 alternating steps")
