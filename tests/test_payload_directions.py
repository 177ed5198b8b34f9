"""A payload range with a second direction of the last link (pwmp.models.core.payload,
PayloadRangeFitter ``directions=2``): the per-row box-constrained estimate of (m, s) on
synthetic residuals, and the fit of a two-tool zoo arm through fit_model, the model
file, the residual plan, the CLI and `pwmp info`."""

from __future__ import annotations

import dataclasses
import sys
import warnings
from pathlib import Path

import numpy as np
import pytest
from pwmp.models.core.errors import PwmpError
from pwmp.models.core.payload import PayloadRange

sys.path.insert(0, str(Path(__file__).parent))
from _payload_models import check_plan_and_file, polynomial_residuals  # noqa: E402

RNG = np.random.default_rng(3)


def _synthetic(n=300, A=4, noise=0.0):
    pr = PayloadRange(0.0, 2.0, (1.0, 2.0, 3.0, 0.5)[:A], second=(-0.1, 1.1))
    g, g2 = RNG.normal(size=(n, A)), RNG.normal(size=(n, A))
    m, s = RNG.uniform(0.0, 2.0, n), RNG.uniform(-0.1, 1.1, n)
    r = m[:, None] * g + s[:, None] * g2 + noise * RNG.normal(size=(n, A))
    return pr, g, g2, r, m, s


def _cost(pr, r, g, g2, m, s):
    w = np.asarray(pr.weights)
    return (((r - m[..., None] * g - s[..., None] * g2) ** 2) * w).sum(-1)


def test_both_latents_of_every_row_are_recovered_inside_the_box():
    pr, g, g2, r, m, s = _synthetic()
    mh, sh = pr.latents(r, g, g2)
    np.testing.assert_allclose(mh, m, atol=1e-9)
    np.testing.assert_allclose(sh, s, atol=1e-9)
    assert np.abs(pr.errors(r, r - g, r - g2)).max() < 1e-9


def test_outside_the_box_the_estimate_is_the_constrained_minimum():
    """Latents drawn far outside the box: (m̂, ŝ) is in the box and no point of a fine
    grid over the box does better (the convex quadratic's minimum on its edges)."""
    pr, g, g2, _, _, _ = _synthetic(n=40)
    r = (RNG.uniform(-3, 5, 40)[:, None] * g + RNG.uniform(-2, 3, 40)[:, None] * g2
         + 0.2 * RNG.normal(size=g.shape))
    mh, sh = pr.latents(r, g, g2)
    assert np.all((mh >= 0.0) & (mh <= 2.0) & (sh >= -0.1) & (sh <= 1.1))
    M, S = np.meshgrid(np.linspace(0, 2, 201), np.linspace(-0.1, 1.1, 121), indexing="ij")
    for i in range(40):
        grid = _cost(pr, r[i], g[i], g2[i], M, S).min()
        assert _cost(pr, r[i], g[i], g2[i], mh[i], sh[i]) <= grid + 1e-12


def test_one_row_and_a_batch_give_the_same_bits_and_nan_rows_stay_nan():
    pr, g, g2, r, _, _ = _synthetic(n=50, noise=0.1)
    r[3, 1] = np.nan                      # axis 2 of row 3 outside its domain
    g[7, :] = np.nan                      # row 7: no axis left
    batch = pr.errors(r, r - g, r - g2)
    rows = np.vstack([pr.errors(r[i:i + 1], r[i:i + 1] - g[i:i + 1],
                                r[i:i + 1] - g2[i:i + 1]) for i in range(50)])
    assert np.array_equal(batch, rows, equal_nan=True)
    assert np.isnan(batch[3, 1]) and np.isfinite(batch[3, [0, 2, 3]]).all()
    assert np.isnan(batch[7]).all()


def test_a_fault_leaves_its_part_outside_the_span_of_the_two_changes():
    """Inside the box, a fault f on one axis leaves e = |(I − P_w) f|, P_w the weighted
    projection onto the span of g and g2: what two latents can absorb, and no more."""
    w = np.array([1.0, 2.0, 1.0, 0.5])
    pr = PayloadRange(-10.0, 10.0, tuple(w), second=(-10.0, 10.0))
    g = np.array([[1.0, 1.0, 1.0, 1.0]])
    g2 = np.array([[0.0, 1.0, 2.0, 3.0]])
    f = np.array([0.4, 0.0, 0.0, 0.0])
    r = 0.5 * g + 0.2 * g2 + f
    G = np.vstack([g, g2]).T
    P = G @ np.linalg.solve(G.T @ (w[:, None] * G), G.T * w)
    np.testing.assert_allclose(pr.errors(r, r - g, r - g2)[0], np.abs(f - P @ f),
                               atol=1e-12)


def test_the_map_round_trips_and_one_direction_maps_stay_as_they_were():
    pr = PayloadRange(-0.2, 3.5, (2.0, 5.0), second=(-0.1, 1.1))
    assert pr.n_directions == 2 and PayloadRange.from_dict(pr.to_dict()) == pr
    one = PayloadRange(-0.2, 3.5, (2.0, 5.0))
    assert one.n_directions == 1 and "second" not in one.to_dict()


@pytest.mark.parametrize("second", [(1.0, 0.0), (0.0, np.inf), (0.0,)])
def test_a_bad_second_range_fails_in_one_line(second):
    with pytest.raises(PwmpError, match="second direction"):
        PayloadRange(0.0, 1.0, (1.0,), second=second)


def test_a_second_direction_needs_the_third_residual():
    pr, g, g2, r, _, _ = _synthetic(n=5)
    with pytest.raises(PwmpError, match="P_2"):
        pr.errors(r, r - g)
    with pytest.raises(PwmpError, match="no second direction"):
        PayloadRange(0.0, 1.0, (1.0,) * 4).latents(r, g, g2)


# ------------------------------------------------------------- a two-tool arm, fitted
@pytest.fixture(scope="module")
def two_tools(two_tool_fit):
    """conftest's ``two_tool_arm`` (ur5-5, 8 × 12 s) fitted with one and with two
    directions."""
    return two_tool_fit(payload_directions=2)


def test_the_mass_still_follows_the_payload_beside_the_second_direction(two_tools):
    """m̂ of every row (from all axes at once, beside ŝ): with each tool, the median per
    payload lies within 10 % of the payload span of its true offset from the lightest
    payload: the second direction does not take the payload's place."""
    u = two_tools
    pr = u.two.payload
    assert pr.n_directions == 2 and pr.second == (-0.1, 1.1)
    assert {a.n_models for a in u.two.axes} == {3}
    (d0, d1, d2), valid = polynomial_residuals(u.two, u.rec)
    m, s = pr.latents(d0, d0 - d1, d0 - d2)
    assert np.all((s >= -0.1) & (s <= 1.1))
    tool, held = np.asarray(u.truth.tool)[valid], np.asarray(u.truth.payload_kg)[valid]
    span = max(u.bot.payloads) - min(u.bot.payloads)
    for t in (0, 1):
        pays = np.unique(held[tool == t])
        assert pays.size >= 2
        med = np.array([np.median(m[(tool == t) & (held == p)]) for p in pays])
        np.testing.assert_allclose(med - med[0], pays - pays[0], atol=0.1 * span)


def test_the_second_direction_explains_what_the_mass_leaves(two_tools):
    """The residual variance 1/w_a falls on the wrist axes, where a tool's own inertia
    shows, and the fit summary's share of cost removed is recorded."""
    u = two_tools
    w1, w2 = np.array(u.one.payload.weights), np.array(u.two.payload.weights)
    assert np.all(w2 >= 0.95 * w1)                  # no axis worse
    assert np.median(w2[3:] / w1[3:]) > 1.5, (w1, w2)
    assert u.two.metadata["fit_config"]["payload_directions"] == 2


def test_the_residual_plan_and_the_model_file_hold_three_polynomials(two_tools, tmp_path):
    from pwmp.models.core.modelfile import SCHEMA_LOAD, SCHEMA_PAYLOAD, SCHEMA_WARMUP

    model = two_tools.two
    assert model.payload.n_polynomials == 3
    check_plan_and_file(model, two_tools.rec, tmp_path,
                        SCHEMA_WARMUP if model.warmup is not None else
                        SCHEMA_LOAD if model.load_friction else SCHEMA_PAYLOAD)


def test_the_fitter_refuses_a_third_direction(two_tools):
    from pwmp.models.fit.payload_range import PayloadRangeFitter

    model = two_tools.one
    X, valid = model.features.transform(two_tools.rec)
    with pytest.raises(PwmpError, match="directions is 1 or 2"):
        PayloadRangeFitter(model.library, directions=3).fit(
            model.normalise(X[valid]), model.features.torque(two_tools.rec)[valid])


def test_cli_fits_two_directions_and_info_reports_them(two_tools, tmp_path, capsys):
    from pwmp.cli import main
    from pwmp.models.core.recording import save_recording

    u = two_tools
    data = tmp_path / "fit.csv.gz"
    save_recording(u.rec, data)
    out = tmp_path / "two.pwmp"
    rc = main(["fit", str(data), "-o", str(out), "--urdf", u.cfg.urdf,
               "--payload-directions", "2", "--jobs", "1", "--resample"])
    err = capsys.readouterr().err
    assert rc == 0, err
    assert "a continuous payload range, one set of inertial parameters, a second " \
           "direction" in err
    assert main(["info", str(out)]) == 0
    assert "a second direction of the last link" in capsys.readouterr().out
    rc = main(["fit", str(data), "-o", str(tmp_path / "m.pwmp"), "--urdf", u.cfg.urdf,
               "--mode", "merged", "--payload-directions", "2", "--jobs", "1",
               "--resample"])
    last = capsys.readouterr().err.strip().splitlines()[-1]
    assert rc != 0 and "--payload-directions applies to the continuous" in last


def test_cli_auto_compares_the_payload_directions(two_tools, tmp_path, capsys):
    """`pwmp fit --auto` with a URDF: one candidate per payload direction count (th and
    degree do not shape the fit), the table names them and the model kept is the one
    chosen, its polynomials and file saying so."""
    from pwmp.cli import main
    from pwmp.models.core.modelfile import load_model
    from pwmp.models.core.recording import save_recording

    u = two_tools
    data = tmp_path / "fit.csv.gz"
    save_recording(u.rec, data)
    out = tmp_path / "auto.pwmp"
    rc = main(["fit", str(data), "-o", str(out), "--urdf", u.cfg.urdf, "--auto",
               "--auto-max-fa", "1e9", "--auto-th", "0.1", "--jobs", "1", "--resample"])
    err = capsys.readouterr().err
    assert rc == 0, err
    assert "--auto-th/--auto-degree ignored" in err
    assert "the candidates are its payload directions 1, 2" in err
    assert "payload directions 1: detection" in err and "payload directions 2: detection" in err
    auto = load_model(out).metadata["auto"]
    assert [c["directions"] for c in auto["candidates"]] == [1, 2]
    k = auto["chosen"]["payload_directions"]
    assert f"chose payload directions {k} " in err
    model = load_model(out)
    assert model.payload.n_directions == k
    assert {a.n_models for a in model.axes} == {1 + k}


def test_th_and_degree_do_not_shape_a_continuous_fit(two_tools):
    """Why `--auto` compares payload directions under a continuous range: two (th,
    degree) pairs of its former grid give the very same polynomials."""
    from pwmp.models.fit.fitting import fit_model

    u = two_tools
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        a = fit_model(u.rec, dataclasses.replace(u.cfg, th=0.1, degree=2))
    for x, y in zip(a.axes, u.one.axes):
        assert all(np.array_equal(c, d) for c, d in zip(x.polyset.coefs, y.polyset.coefs))
        assert all(np.array_equal(c, d) for c, d in zip(x.polyset.terms, y.polyset.terms))
    assert a.payload == u.one.payload


def test_the_second_direction_carries_no_mass(two_tools):
    """v_0 = 0 and u_0 = 1 (PayloadRangeFitter._massless): m stays in kilograms and s
    changes the centre of mass and inertia alone, so the two latents do not trade
    mass between them."""
    from pwmp.models.fit.payload_range import PayloadRangeFitter

    model = two_tools.two
    X, valid = model.features.transform(two_tools.rec)
    scale = np.array([a.y_scale for a in model.axes])
    f = PayloadRangeFitter(model.library, block_rows=25, directions=2).fit(
        model.normalise(X[valid]), model.features.torque(two_tools.rec)[valid] / scale,
        two_tools.rec.trajectory[valid], None, scale)
    assert f.direction_[0] == pytest.approx(1.0)
    assert abs(f.second_direction_[0]) < 1e-12 * np.linalg.norm(f.second_direction_)
    assert 0.0 < f.gain_ < 1.0
    one = PayloadRangeFitter(model.library, block_rows=25)
    one.fit(model.normalise(X[valid]), model.features.torque(two_tools.rec)[valid] / scale,
            two_tools.rec.trajectory[valid], None, scale)
    assert one.gain_ == 0.0 and one.second_direction_ is None and one.second_ is None
