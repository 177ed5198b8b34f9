"""A continuous payload range (pwmp.models.core.payload, pwmp.models.fit.payload_range):
the per-row mass estimate on synthetic residuals, and the fit of a zoo arm with its URDF
through fit_model, the model file, the CLI and `pwmp info`."""

from __future__ import annotations

import dataclasses
import warnings

import msgpack
import numpy as np
import pytest

from pwmp.models.core.errors import PwmpError
from pwmp.models.core.payload import PayloadRange
from pwmp.models.fit.fitting import fit_model

RNG = np.random.default_rng(0)


def _synthetic(n=200, m_true=1.3, weights=(1.0, 4.0, 2.0)):
    g = RNG.uniform(0.2, 1.0, (n, len(weights))) * RNG.choice([-1, 1], (n, len(weights)))
    return PayloadRange(0.0, 3.0, weights), g, m_true * g   # r = m·g: no noise


def test_the_mass_of_every_row_is_recovered_and_the_residual_vanishes():
    pr, g, r = _synthetic()
    np.testing.assert_allclose(pr.mass(r, g), 1.3, rtol=1e-12)
    e = pr.errors(r, r - g)      # d0 = r, d1 = r − g
    assert np.abs(e).max() < 1e-12


def test_a_mass_outside_the_range_is_clipped_and_leaves_a_residual():
    pr, g, _ = _synthetic()
    r = 5.0 * g
    assert np.all(pr.mass(r, g) == 3.0)
    np.testing.assert_allclose(pr.errors(r, r - g), 2.0 * np.abs(g), rtol=1e-12)


def test_an_axis_out_of_its_domain_is_left_out_and_an_empty_row_is_nan():
    pr, g, r = _synthetic(n=4)
    r[0, 1] = np.nan                     # axis 2 of row 0 outside its domain
    r[1, 1] += 10.0 * g[1, 1]            # a fault on axis 2 of row 1
    g[3, :] = np.nan                     # row 3: no axis left
    m = pr.mass(r, g)
    assert m[0] == pytest.approx(1.3) and m[2] == pytest.approx(1.3)
    assert np.isnan(m[3])
    e = pr.errors(r, r - g)
    assert np.isnan(e[0, 1]) and np.isfinite(e[0, [0, 2]]).all()
    assert np.isnan(e[3]).all()


def test_a_fault_on_one_axis_moves_the_mass_by_its_weight_share_only():
    """e_a = |f|·(1 − w_a g_a² / Σ_b w_b g_b²) on the faulty axis: the other axes keep
    the mass, where eq. (5)'s min over per-axis polynomials could absorb it whole."""
    pr = PayloadRange(-10.0, 10.0, (1.0, 1.0, 1.0))
    g = np.array([[1.0, 1.0, 1.0]])
    r = 1.0 * g
    r[0, 0] += 0.3                                   # fault 0.3 on axis 1
    e = pr.errors(r, r - g)
    assert e[0, 0] == pytest.approx(0.3 * (1 - 1 / 3))
    assert e[0, 1] == pytest.approx(0.1) and e[0, 2] == pytest.approx(0.1)


@pytest.mark.parametrize("args, msg", [((2.0, 1.0, (1.0,)), "not a range"),
                                       ((0.0, 1.0, ()), "weights"),
                                       ((0.0, 1.0, (1.0, 0.0)), "weights"),
                                       ((0.0, np.inf, (1.0,)), "not a range")])
def test_a_bad_range_fails_in_one_line(args, msg):
    with pytest.raises(PwmpError, match=msg):
        PayloadRange(*args)


def test_the_map_round_trips_and_a_broken_one_fails_in_one_line():
    pr = PayloadRange(-0.2, 3.5, (2.0, 5.0))
    assert PayloadRange.from_dict(pr.to_dict()) == pr
    with pytest.raises(PwmpError, match="payload range"):
        PayloadRange.from_dict({"lo": 0.0})


# ---------------------------------------------------------------- a zoo arm, fitted
@pytest.fixture(scope="module")
def continuous(ur5_pick_place_data):
    """The default fit with the arm's URDF: a continuous payload range."""
    u = ur5_pick_place_data
    cfg = u.cfg
    assert cfg.fit_context_terms == "continuous" and cfg.fit_mode == "clustered"
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        model = fit_model(u.fit, cfg)
    return u, cfg, model


def test_the_payload_range_spans_the_payloads_held(continuous):
    u, _, model = continuous
    assert model.metadata["fit_config"]["context_terms"] == "continuous"
    assert {a.n_models for a in model.axes} == {2}
    pays = sorted(u.bot.payloads)
    pr = model.payload
    span = pays[-1] - pays[0]
    # the range's ends are the lightest and heaviest blocks, padded by 10 % of the span
    assert pr.lo < 0 < pr.hi
    assert pr.hi - pr.lo == pytest.approx(1.2 * span, rel=0.15)


def test_each_row_estimates_the_payload_it_holds(continuous):
    """m̂ of every row (from all axes at once) against the simulator's payload: the
    median per payload lies within 10 % of the span of its true offset."""
    u, _, model = continuous
    X, valid = model.features.transform(u.fit)
    tau = model.features.torque(u.fit)[valid]
    d = [tau[:, a.axis - 1:a.axis] / a.y_scale - a.polyset.predict_all(
        model.normalise(X[valid])) for a in model.axes]
    d0 = np.column_stack([x[:, 0] for x in d])
    d1 = np.column_stack([x[:, 1] for x in d])
    m = model.payload.mass(d0, d0 - d1)
    held = np.asarray(u.truth.payload_kg)[valid]
    pays = sorted(u.bot.payloads)
    med = [np.median(m[held == p]) for p in pays]
    span = pays[-1] - pays[0]
    np.testing.assert_allclose(np.array(med) - med[0], np.array(pays) - pays[0],
                               atol=0.1 * span)


def _theta_misfit(model) -> float:
    """Relative misfit of one θ for every axis: the least squares of w_a·s_a = L_a θ
    over all axes' regressor coefficients (both polynomials: P_1 − P_0 is the payload's
    own change of θ_n, so P_0 alone is tested)."""
    lib = model.library
    rows, rhs = [], []
    for a in model.axes:
        terms = a.polyset.terms[0]
        L, free = lib.parameter_map(a.axis, terms)
        reg = np.setdiff1d(np.arange(terms.size), free)
        rows.append(L[reg])
        rhs.append(a.polyset.coefs[0][reg] * a.y_scale)
    A, b = np.vstack(rows), np.concatenate(rhs)
    theta = np.linalg.lstsq(A, b, rcond=None)[0]
    return float(np.linalg.norm(A @ theta - b) / np.linalg.norm(b))


def test_every_axis_shares_one_set_of_inertial_parameters(continuous, ur5_pick_place_data):
    """By default the axes' regressor coefficients are one θ of every link (each link
    identified by every torque it enters); with shared_parameters off each axis has
    its own, which no single θ reproduces."""
    _, cfg, model = continuous
    assert cfg.shared_parameters and model.metadata["fit_config"]["shared_parameters"]
    assert _theta_misfit(model) < 1e-6
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        free = fit_model(ur5_pick_place_data.fit,
                         dataclasses.replace(cfg, shared_parameters=False))
    assert _theta_misfit(free) > 1e-3


def test_the_fitters_parameters_are_its_payload_0_polynomials(continuous):
    """PayloadRangeFitter.parameters_ (θ of every link at payload 0) gives P_0's
    regressor coefficients of every axis through the library's parameter map."""
    from pwmp.models.fit.payload_range import PayloadRangeFitter

    u, _, model = continuous
    X, valid = model.features.transform(u.fit)
    scale = np.array([a.y_scale for a in model.axes])
    Y = model.features.torque(u.fit)[valid] / scale
    fit = PayloadRangeFitter(model.library, block_rows=62).fit(
        model.normalise(X[valid]), Y, u.fit.trajectory[valid], None, scale)
    assert fit.parameters_.shape == (10 * model.n_axes,)
    for k, a in enumerate(fit.axes_):
        ps = fit.polysets_[a]
        L, free = model.library.parameter_map(a, ps.terms[0])
        reg = np.setdiff1d(np.arange(ps.terms[0].size), free)
        np.testing.assert_allclose(L[reg] @ fit.parameters_ / scale[k], ps.coefs[0][reg],
                                   rtol=1e-8, atol=1e-10 * np.abs(ps.coefs[0]).max())
    free_fit = PayloadRangeFitter(model.library, block_rows=62, shared_parameters=False)
    assert free_fit.fit(model.normalise(X[valid]), Y, u.fit.trajectory[valid], None,
                        scale).parameters_ is None


def test_the_residual_plan_is_the_axis_by_axis_definition(continuous):
    """The residual plan of PwmpModel gives the bits of the axis-by-axis definition, on
    a batch and on the streaming agent's one-row calls."""
    u, _, model = continuous
    X, valid = model.features.transform(u.fit)
    X, tau = X[valid][:300], model.features.torque(u.fit)[valid][:300]
    batch = model.detection_errors(X, tau)
    generic = model._detection_errors_generic(X, tau)
    assert all(np.array_equal(a, b, equal_nan=True) for a, b in zip(batch, generic))
    assert all(c.shape == (300, 1) for c in batch)
    for i in (0, 17, 299):
        one = model.detection_errors(X[i:i + 1], tau[i:i + 1])
        ref = model._detection_errors_generic(X[i:i + 1], tau[i:i + 1])
        assert all(np.array_equal(o, r, equal_nan=True) for o, r in zip(one, ref))
        np.testing.assert_allclose(np.hstack(one)[0], np.hstack(batch)[i], rtol=1e-12)


def test_the_model_file_is_schema_2_or_3_and_round_trips(continuous, tmp_path):
    from pwmp.models.core.modelfile import SCHEMA_LOAD, SCHEMA_PAYLOAD, SCHEMA_VERSION, load_model, save_model

    u, _, model = continuous
    path = tmp_path / "c.pwmp"
    save_model(model, path)
    outer = msgpack.unpackb(path.read_bytes(), raw=False)
    assert outer["schema"] == (SCHEMA_LOAD if model.load_friction else SCHEMA_PAYLOAD)
    assert SCHEMA_PAYLOAD == 2 < SCHEMA_VERSION   # a schema-1 reader refuses both
    back = load_model(path)
    assert back.payload == model.payload
    assert back.load_friction == model.load_friction
    X, valid = model.features.transform(u.fit)
    X, tau = X[valid][:500], model.features.torque(u.fit)[valid][:500]
    assert all(np.array_equal(a, b, equal_nan=True) for a, b in
               zip(back.candidate_errors(X, tau), model.candidate_errors(X, tau)))


def test_a_payload_range_needs_two_polynomials_on_every_axis(continuous):
    _, _, model = continuous
    with pytest.raises(PwmpError, match="weights for"):
        dataclasses.replace(model, payload=PayloadRange(0.0, 1.0, (1.0,)))
    one = dataclasses.replace(model.axes[0], polyset=type(model.axes[0].polyset)(
        model.library, model.axes[0].polyset.terms[:1], model.axes[0].polyset.coefs[:1]))
    with pytest.raises(PwmpError, match="axis 1 holds 1 polynomials"):
        dataclasses.replace(model, axes=[one] + model.axes[1:])


def test_cli_fits_a_continuous_range_and_info_reports_it(continuous, tmp_path, capsys):
    from pwmp.cli import main
    from pwmp.models.core.recording import save_recording

    u, cfg, _ = continuous
    data = tmp_path / "fit.csv.gz"
    save_recording(u.fit, data)
    out = tmp_path / "c.pwmp"
    rc = main(["fit", str(data), "-o", str(out), "--library", "rigid_body", "--urdf",
               cfg.urdf, "--context-terms", "continuous", "--jobs", "1", "--resample"])
    err = capsys.readouterr().err
    assert rc == 0, err
    assert "clustered, a continuous payload range, one set of inertial parameters" in err
    assert main(["info", str(out)]) == 0
    text = capsys.readouterr().out
    assert "payload    a continuous range" in text and " kg " in text
    free = tmp_path / "free.pwmp"
    rc = main(["fit", str(data), "-o", str(free), "--library", "rigid_body", "--urdf",
               cfg.urdf, "--no-shared-parameters", "--jobs", "1", "--resample"])
    err = capsys.readouterr().err
    assert rc == 0, err
    assert "a continuous payload range, free coefficients per axis" in err
    from pwmp.models.core.modelfile import load_model
    assert load_model(free).metadata["fit_config"]["shared_parameters"] is False
    assert load_model(out).metadata["fit_config"]["shared_parameters"] is True


def test_without_a_urdf_continuous_fails_in_one_line(tmp_path, capsys):
    from pwmp.cli import main
    from pwmp.models.core.recording import save_recording
    from pwmp.models.sim.simulate import simulate

    data = tmp_path / "s.csv"
    save_recording(simulate(2, 6.0, seed=1), data)
    rc = main(["fit", str(data), "-o", str(tmp_path / "m.pwmp"), "--mode", "clustered",
               "--context-terms", "continuous", "--jobs", "1"])
    err = capsys.readouterr().err
    assert rc != 0 and "Traceback" not in err
    last = err.strip().splitlines()[-1]
    assert "continuous" in last and "rigid_body library" in last, err


def test_a_fault_episode_recomputes_every_axis_under_a_payload_range(continuous):
    """One mass from all axes: a fault on the shoulder moves the other axes' residuals,
    so a fault episode (pwmp.models.fit.autotune.run_episode, `--auto` and the zoo)
    scores every axis' M under the fault, not the healthy M of the others."""
    import copy
    from dataclasses import replace

    from pwmp.models.core.calibration import calibrate_model
    from pwmp.models.fit import autotune as at
    from pwmp.models.fit.fitting import training_matrix

    u, _, model = continuous
    m = copy.deepcopy(model)
    calibrate_model(m, *training_matrix(u.fit, m.features))
    cals = [a.calibration for a in m.axes]
    tr = next(at.trajectories(m, u.fit.select_trajectories([1]), with_pred=False))
    M_h, ind_h = at.healthy_metric(cals, tr)
    L = tr.rows.size
    a0, a1 = L // 3, 2 * L // 3
    tau_f = tr.tau[:, 1].copy()
    tau_f[a0:a1] *= 1.3
    tau = tr.tau.copy()
    tau[:, 1] = tau_f
    M_f, _ = at.healthy_metric(cals, replace(tr, cand=m.detection_errors(tr.X, tau)))
    others = [j for j in range(m.n_axes) if j != 1]
    moved = np.nanmax(np.abs(M_f[a0:a1, others] - M_h[a0:a1, others]) / M_h[a0:a1, others])
    assert moved > 0.05                       # the mass moved the other axes
    r = at.run_episode(m, cals, M_h, ind_h, tr, 2, tau_f, a0, a1, 250)
    assert r.detected and r.first_axis is not None
