"""Load-dependent friction (pwmp.models.core.load_friction, FitConfig.load_friction, on
by default with a URDF):
the term and its map, the bounded joint fit on a zoo arm whose simulator draws a
friction growing with the load, the residual plan, the model file (schema 3), the CLI
and `pwmp info`."""

from __future__ import annotations

import dataclasses
import warnings

import msgpack
import numpy as np
import pytest

from pwmp.models.core.errors import PwmpError
from pwmp.models.core.load_friction import LOAD_FRICTION_EPS, LoadFriction


def test_the_term_is_mu_times_the_load_times_the_smooth_sign():
    lf = LoadFriction((0.0, 0.02, 0.05), eps=0.01)
    X = np.zeros((3, 9))
    X[:, 3 + 1] = [-1.0, 0.0, 0.005]           # q̇_2
    p0 = np.array([2.0, -3.0, -4.0])
    np.testing.assert_allclose(lf.term(p0, X, 2),
                               0.02 * np.abs(p0) * np.tanh(X[:, 4] / 0.01))
    assert np.all(lf.term(p0, X, 1) == 0.0)
    assert LoadFriction.from_dict(lf.to_dict()) == lf
    assert LoadFriction((0.01,)).eps == LOAD_FRICTION_EPS


@pytest.mark.parametrize("kw, match", [({"mu": ()}, "one finite value"),
                                       ({"mu": (np.nan,)}, "one finite value"),
                                       ({"mu": (0.1,), "eps": 0.0}, "eps must be positive")])
def test_a_bad_load_friction_fails_in_one_line(kw, match):
    with pytest.raises(PwmpError, match=match):
        LoadFriction(**kw)
    with pytest.raises(PwmpError, match="load friction"):
        LoadFriction.from_dict({"mu": [0.1]})


# ------------------------------------------------------------------ a fitted zoo arm
@pytest.fixture(scope="module")
def arm():
    """ur5-1 (one tool, three payloads, 250 Hz; its simulator draws μ_l 0.002–0.028 per
    joint): 8 × 12 s of pick-and-place, fitted with and without load friction, and 4
    healthy trajectories of another seed."""
    pytest.importorskip("pinocchio")
    from types import SimpleNamespace

    from pwmp.models.fit.fitting import FitConfig, fit_model
    from pwmp.models.sim.arms import urdf_path
    from pwmp.models.sim.zoo import Context, robot

    bot = robot("ur5-1")
    pays = sorted(bot.payloads)
    ctx = [Context(pays[k % len(pays)], 0, None) for k in range(8)]
    rec, _ = bot.simulate(8, 12.0, seed=11, motion="pick-place", contexts=ctx)
    test, _ = bot.simulate(4, 12.0, seed=12, motion="pick-place",
                           contexts=[Context(pays[k % len(pays)], 0, None)
                                     for k in range(4)])
    cfg = FitConfig(library="rigid_body", urdf=str(urdf_path(bot.kind)), jobs=1)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        plain = fit_model(rec, dataclasses.replace(cfg, load_friction=False))
        load = fit_model(rec, cfg)   # the default
    return SimpleNamespace(bot=bot, rec=rec, test=test, cfg=cfg, plain=plain, load=load)


def _rows(model, rec):
    X, valid = model.features.transform(rec)
    return X[valid], model.features.torque(rec)[valid]


def test_the_fit_finds_the_simulated_friction_of_the_loaded_joints(arm):
    """The shoulder's μ within 0.005 of the simulator's μ_l, the elbow's (axis 4 here)
    within half to one and a half times it (the load is the model's |P_0|, not the
    simulator's rigid-body |τ_r|, and 96 s of data); every μ in the bound [0, MU_MAX];
    the fit records them."""
    from pwmp.models.fit.payload_range import MU_MAX

    mu = np.array(arm.load.load_friction.mu)
    assert np.all((mu >= 0.0) & (mu <= MU_MAX))
    true = arm.bot.effects.load
    assert abs(mu[1] - true[1]) < 0.005, (mu, true)
    assert 0.5 * true[3] < mu[3] < 1.5 * true[3], (mu, true)
    assert arm.load.metadata["payload_fit"]["load_friction"] == pytest.approx(list(mu))
    assert arm.load.metadata["fit_config"]["load_friction"] is True
    assert arm.plain.load_friction is None


def test_load_friction_lowers_the_held_out_residual_of_the_shoulder(arm):
    """On healthy trajectories of another seed, the shoulder's mean |e| falls and no
    axis' rises by more than 5 %."""
    X, tau = _rows(arm.plain, arm.test)
    e0 = np.nanmean(arm.plain.residuals(X, tau), axis=0)
    e1 = np.nanmean(arm.load.residuals(X, tau), axis=0)
    assert e1[1] < 0.97 * e0[1], (e0, e1)
    assert np.all(e1 <= 1.05 * e0), (e0, e1)


def test_the_residual_plan_the_generic_path_and_the_file_agree(arm, tmp_path):
    from pwmp.models.core.modelfile import SCHEMA_LOAD, load_model, save_model

    model = arm.load
    X, tau = _rows(model, arm.test)
    X, tau = X[:300], tau[:300]
    batch = model.detection_errors(X, tau)
    generic = model._detection_errors_generic(X, tau)
    assert all(np.array_equal(a, b, equal_nan=True) for a, b in zip(batch, generic))
    one = model.detection_errors(X[17:18], tau[17:18])
    np.testing.assert_allclose(np.hstack(one)[0], np.hstack(batch)[17], rtol=1e-12)
    # the term is in the residual: without it the errors differ
    bare = dataclasses.replace(model, load_friction=None)
    assert not np.allclose(np.hstack(bare.candidate_errors(X, tau)),
                           np.hstack(model.candidate_errors(X, tau)))
    path = tmp_path / "load.pwmp"
    save_model(model, path)
    assert msgpack.unpackb(path.read_bytes(), raw=False)["schema"] == SCHEMA_LOAD == 3
    back = load_model(path)
    assert back.load_friction == model.load_friction
    assert all(np.array_equal(a, b, equal_nan=True) for a, b in
               zip(back.candidate_errors(X, tau), model.candidate_errors(X, tau)))
    with pytest.raises(PwmpError, match="needs a payload range"):
        dataclasses.replace(arm.plain, payload=None, axes=arm.plain.axes[:0],
                            load_friction=model.load_friction)
    with pytest.raises(PwmpError, match="holds 2 joints, the model 6"):
        dataclasses.replace(model, load_friction=LoadFriction((0.0, 0.0)))


def test_load_friction_is_the_default_of_the_continuous_payload_range_only(arm):
    """Without a continuous payload range (merged mode, no URDF) the default has nothing
    to offset: the model holds no term; a bad ε fails in one line."""
    from pwmp.models.fit.fitting import FitConfig, fit_model

    assert FitConfig().load_friction is True
    merged = fit_model(arm.rec.select_trajectories(arm.rec.trajectory_ids()[:4]),
                       dataclasses.replace(arm.cfg, library="manipulator", urdf="",
                                           mode="merged", max_iter=20))
    assert merged.load_friction is None and merged.payload is None
    with pytest.raises(PwmpError, match="load_friction_eps must be positive"):
        fit_model(arm.rec, dataclasses.replace(arm.cfg, load_friction_eps=0.0))


def test_cli_fits_load_friction_and_info_reports_it(arm, tmp_path, capsys):
    from pwmp.cli import main
    from pwmp.models.core.recording import save_recording

    data = tmp_path / "fit.csv.gz"
    save_recording(arm.rec, data)
    out = tmp_path / "load.pwmp"
    rc = main(["fit", str(data), "-o", str(out), "--urdf", arm.cfg.urdf,
               "--jobs", "1", "--resample"])
    err = capsys.readouterr().err
    assert rc == 0, err
    assert "load-dependent friction" in err
    assert main(["info", str(out)]) == 0
    text = capsys.readouterr().out
    assert "friction   load-dependent, mu*|P_0|*tanh(qd/0.01) with mu = " in text
    off = tmp_path / "off.pwmp"
    rc = main(["fit", str(data), "-o", str(off), "--urdf", arm.cfg.urdf,
               "--no-load-friction", "--jobs", "1", "--resample"])
    err = capsys.readouterr().err
    assert rc == 0 and "load-dependent friction" not in err, err
    assert main(["info", str(off)]) == 0
    assert "load-dependent" not in capsys.readouterr().out
    rc = main(["fit", str(data), "-o", str(tmp_path / "m.pwmp"), "--urdf", arm.cfg.urdf,
               "--mode", "merged", "--no-load-friction", "--jobs", "1", "--resample"])
    last = capsys.readouterr().err.strip().splitlines()[-1]
    assert rc != 0 and "--no-load-friction applies to the continuous" in last


def test_evaluate_gives_a_payload_range_the_one_polynomial_baseline(arm):
    """Each row of a payload-range model has one polynomial (at its estimated mass), so
    eq. (6)'s trivial baseline is that of one constant (inf), not of P_0 and P_1 as
    two candidates; the zero predictor and the single regressor give the comparison."""
    from pwmp.models.fit.evaluate import evaluate

    report = evaluate(arm.load, arm.test)
    for s in report["axes"].values():
        assert s["n_models"] == 2
        assert all(v == float("inf") for v in s["trivial"].values())
        assert np.isfinite(s["baselines"]["zero"]["95"])
