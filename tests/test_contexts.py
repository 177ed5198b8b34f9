"""Mode "clustered" (pwmp.models.fit.contexts): hidden contexts labelled per time block,
one label on every axis, on synthetic data where the contexts are known, on the
built-in simulator through fit_model, and on a zoo arm with its URDF."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from pwmp.models.core.errors import PwmpError
from pwmp.models.core.library import make_library
from pwmp.models.fit.contexts import ContextClusterFitter, blocks_of
from pwmp.models.fit.fitting import FitConfig, fit_model, make_fitter


def test_blocks_of_cuts_each_trajectory_and_keeps_the_order():
    groups = np.repeat([0, 1, 2], [10, 7, 2])
    b = blocks_of(groups, 4)
    # trajectory 0: 4 + 4 + 2 (a remainder of half a block keeps its own block);
    # trajectory 1: 4 + 3; trajectory 2: 2 rows, one block
    assert b.tolist() == [0] * 4 + [1] * 4 + [2] * 2 + [3] * 4 + [4] * 3 + [5] * 2
    assert (np.diff(b) >= 0).all()
    # a short remainder joins the block before it
    assert blocks_of(np.zeros(9, int), 4).tolist() == [0] * 4 + [1] * 5


def _two_context_data(n_traj=8, n=800, seed=0, shift=1.0):
    """Three targets linear in x; every other 200-row stretch runs context 1, whose
    coefficients differ on targets 1 and 2 and not on target 3."""
    rng = np.random.default_rng(seed)
    X = rng.uniform(-1, 1, (n_traj * n, 3))
    groups = np.repeat(np.arange(n_traj), n)
    ctx = (np.arange(n_traj * n) // 200) % 2
    w0 = np.array([[1.0, -0.5, 0.3], [0.2, 0.8, -0.4], [0.5, 0.5, 0.5]])
    w1 = w0 + shift * np.array([[0.6, 0.0, 0.0], [0.0, -0.5, 0.0], [0.0, 0.0, 0.0]])
    Y = np.where(ctx[:, None] == 0, X @ w0.T, X @ w1.T)
    Y += 0.01 * rng.standard_normal(Y.shape)
    lib = make_library("monomial", degree=1, n_features=3)
    return lib, X, Y, groups, ctx


def test_the_fitter_finds_the_two_contexts_on_every_axis():
    lib, X, Y, groups, ctx = _two_context_data()
    f = ContextClusterFitter(lib, block_rows=50).fit(X, Y, groups)
    assert f.n_contexts_ == 2
    # the labels are the contexts (up to the naming of the two)
    agree = np.mean(f.labels_ == ctx)
    assert max(agree, 1 - agree) > 0.97
    for a in (1, 2, 3):
        e = f.polysets_[a].residual(X, Y[:, a - 1])
        assert np.percentile(e, 95) < 0.05           # the noise is 0.01
        assert f.remaining_[a] < 0.01 * Y.shape[0]
    # the held-out cost fell by more than min_gain for K = 2 and not for K = 3
    c = f.held_out_costs_
    assert c[1] < (1 - f.min_gain) * c[0]
    assert len(c) == 2 or not c[2] < (1 - f.min_gain) * c[1]


def test_one_context_stays_one_polynomial():
    lib, X, Y, groups, _ = _two_context_data(shift=0.0)
    f = ContextClusterFitter(lib, block_rows=50).fit(X, Y, groups)
    assert f.n_contexts_ == 1
    assert all(ps.n_models == 1 for ps in f.polysets_.values())


def test_same_seed_same_fit():
    lib, X, Y, groups, _ = _two_context_data(seed=3)
    a = ContextClusterFitter(lib, block_rows=50, random_state=4).fit(X, Y, groups)
    b = ContextClusterFitter(lib, block_rows=50, random_state=4).fit(X, Y, groups)
    for k in a.polysets_:
        assert all(np.array_equal(x, y) for x, y in
                   zip(a.polysets_[k].coefs, b.polysets_[k].coefs))


@pytest.mark.parametrize("kw, msg", [({"block_rows": 0}, "block_rows"),
                                     ({"check_every": 1}, "check_every"),
                                     ({"min_gain": 1.0}, "min_gain")])
def test_bad_parameters_fail_in_one_line(kw, msg):
    lib, X, Y, groups, _ = _two_context_data(n_traj=2)
    with pytest.raises(PwmpError, match=msg) as e:
        ContextClusterFitter(lib, **kw).fit(X, Y, groups)
    assert "\n" not in str(e.value)


def test_too_little_data_is_refused():
    lib, X, Y, groups, _ = _two_context_data(n_traj=1, n=40)
    with pytest.raises(PwmpError, match="too few"):
        ContextClusterFitter(lib, block_rows=20).fit(X, Y, groups)


def test_the_per_axis_factory_refuses_the_joint_mode():
    lib = make_library("monomial", degree=1, n_features=3)
    with pytest.raises(PwmpError, match="per-axis"):
        make_fitter(FitConfig(mode="clustered"), lib, 1)


def test_fit_model_on_the_simulator_gives_one_polynomial_per_payload():
    from pwmp.models.fit.evaluate import evaluate
    from pwmp.models.sim.simulate import simulate, simulate_with_truth

    train, truth = simulate_with_truth(12, 20.0, seed=0)
    test = simulate(3, 20.0, seed=5)
    model = fit_model(train, FitConfig(mode="clustered", jobs=1))
    payloads = np.unique(truth.payload_kg).size
    assert payloads >= 2
    # one polynomial per payload; consolidation may merge two on an axis they barely
    # change, never more than one per payload
    assert all(1 <= a.n_models <= payloads for a in model.axes)
    assert max(a.n_models for a in model.axes) == payloads
    ev = evaluate(model, test)["axes"]
    for k, s in ev.items():   # beats one regressor fitted on the test rows themselves
        assert s["percentiles"]["95"] < 0.6 * s["baselines"]["single"]["95"], k
        assert s["sensitivity"] > 1.5, k
    assert model.metadata["fit_config"]["mode"] == "clustered"
    assert model.metadata["fit_config"]["block_s"] == FitConfig().block_s


def test_block_s_must_be_positive():
    from pwmp.models.sim.simulate import simulate

    with pytest.raises(PwmpError, match="block_s"):
        fit_model(simulate(2, 4.0, seed=0), FitConfig(mode="clustered", block_s=0.0))


@pytest.fixture(scope="module")
def ur5_pick_place(ur5_pick_place_data):
    """``ur5_pick_place_data`` (conftest) and its fit with the arm's URDF and discrete
    payload contexts (``context_terms="payload"``; the default is ``"continuous"``,
    tests/test_payload_range.py)."""
    import warnings

    import dataclasses

    u = ur5_pick_place_data
    cfg = dataclasses.replace(u.cfg, context_terms="payload")   # discrete contexts
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        model = fit_model(u.fit, cfg)
    return SimpleNamespace(bot=u.bot, fit=u.fit, truth=u.truth, cfg=cfg, model=model)


def test_an_arm_with_its_urdf_finds_the_payloads_of_pick_and_place(ur5_pick_place):
    import dataclasses
    import warnings

    from pwmp.models.fit.evaluate import evaluate

    u = ur5_pick_place
    test, _ = u.bot.simulate(2, 10.0, seed=12, motion="pick-place")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        merged = fit_model(u.fit, dataclasses.replace(u.cfg, mode="merged"))
    clustered = u.model
    cfg = clustered.metadata["fit_config"]    # the default mode with a URDF
    assert cfg["mode"] == "clustered" and cfg["context_terms"] == "payload"
    em = evaluate(merged, test, baselines=False)["axes"]
    ec = evaluate(clustered, test, baselines=False)["axes"]
    m95 = {k: (em[k]["percentiles"]["95"], ec[k]["percentiles"]["95"]) for k in em}
    # the contexts change inside each trajectory (grasp, release): the clustered fit
    # is the more precise on most axes, with a polynomial per payload where the
    # payload weighs (shoulder and elbow)
    assert sum(c < m for m, c in m95.values()) >= 4, m95
    assert min(clustered.axes[k].n_models for k in (1, 2)) >= 2


def test_cli_fits_clustered_with_block_s_and_info_reports_it(tmp_path, capsys):
    from pwmp.cli import main
    from pwmp.models.core.modelfile import load_model
    from pwmp.models.core.recording import save_recording
    from pwmp.models.sim.simulate import simulate

    data = tmp_path / "healthy.csv"
    save_recording(simulate(4, 10.0, seed=2), data)
    out = tmp_path / "m.pwmp"
    rc = main(["fit", str(data), "-o", str(out), "--mode", "clustered", "--block-s",
               "0.5", "--jobs", "1"])
    assert rc == 0, capsys.readouterr().err
    model = load_model(out)
    cfg = model.metadata["fit_config"]
    assert cfg["mode"] == "clustered" and cfg["block_s"] == 0.5
    assert all(a.fit.n_segments and a.fit.n_segments >= 4 for a in model.axes)
    capsys.readouterr()
    assert main(["info", str(out)]) == 0
    shown = capsys.readouterr().out
    assert "clustered" in shown and "context_terms" in shown and "all" in shown
    with pytest.raises(SystemExit) as e:   # argparse: usage and a one-line reason
        main(["fit", str(data), "-o", str(out), "--mode", "clustered", "--block-s", "-1"])
    err = capsys.readouterr().err
    assert e.value.code == 2 and "Traceback" not in err and "--block-s" in err
    # payload contexts without a URDF: one line naming what is missing
    rc = main(["fit", str(data), "-o", str(out), "--mode", "clustered",
               "--context-terms", "payload", "--jobs", "1"])
    err = capsys.readouterr().err
    assert rc != 0 and "Traceback" not in err
    assert "rigid_body library" in err.strip().splitlines()[-1], err


def test_without_the_per_axis_step_every_axis_has_the_joint_contexts():
    lib, X, Y, groups, _ = _two_context_data(seed=1)
    Y = Y.copy()
    # axis 3 alone gets a context of its own: an offset on every third 300-row stretch
    Y[(np.arange(Y.shape[0]) // 300) % 3 == 0, 2] += 0.5
    joint = ContextClusterFitter(lib, block_rows=50, per_axis=False).fit(X, Y, groups)
    assert {ps.n_models for ps in joint.polysets_.values()} == {joint.n_contexts_}
    own = ContextClusterFitter(lib, block_rows=50).fit(X, Y, groups)
    assert own.polysets_[3].n_models >= joint.polysets_[3].n_models
    e_joint = joint.polysets_[3].residual(X, Y[:, 2])
    e_own = own.polysets_[3].residual(X, Y[:, 2])
    assert np.percentile(e_own, 95) <= np.percentile(e_joint, 95) + 1e-9
    assert own.axis_contexts_[3] == own.polysets_[3].n_models


def test_fit_config_passes_the_per_axis_switch():
    from pwmp.models.fit.fitting import make_context_fitter

    lib = make_library("monomial", degree=1, n_features=3)
    f = make_context_fitter(FitConfig(per_axis_contexts=False, block_s=0.5), lib, 0.01)
    assert f.per_axis is False and f.block_rows == 50
    assert make_context_fitter(FitConfig(), lib, 0.004).per_axis is True


def test_payload_contexts_recover_the_payload_masses(ur5_pick_place):
    from pwmp.models.fit.fitting import make_context_fitter

    u = ur5_pick_place
    bot, fit, truth, cfg, model = u.bot, u.fit, u.truth, u.cfg, u.model
    assert cfg.fit_context_terms == "payload"
    X, valid = model.features.transform(fit)
    Y = model.features.torque(fit)[valid]
    f = make_context_fitter(cfg, model.library, model.features.dt).fit(
        model.normalise(X[valid]), Y, truth.trajectory[valid])
    pays = sorted(bot.payloads)
    assert f.n_contexts_ == len(pays)
    assert {ps.n_models for ps in f.polysets_.values()} == {len(pays)}
    mass = np.sort(f.payload_changes_[:, 0])
    # Δθ_n's first entry is the mass the context adds to the last link
    np.testing.assert_allclose(mass - mass[0], np.array(pays) - pays[0],
                               atol=0.1 * pays[-1])
    # one label per block, and the blocks of each context hold one payload
    held = np.asarray(truth.payload_kg)[valid]
    for k in range(f.n_contexts_):
        share = np.bincount(np.searchsorted(pays, held[f.labels_ == k]),
                            minlength=len(pays))
        assert share.max() >= 0.95 * share.sum(), share
    # torques in per-axis units (as fit_model passes them) with their scales: the same
    # contexts and the same Δθ_n in physical units
    s = np.array([2.0, 30.0, 10.0, 1.5, 0.7, 0.3])
    g = make_context_fitter(cfg, model.library, model.features.dt).fit(
        model.normalise(X[valid]), Y / s, truth.trajectory[valid], y_scale=s)
    assert np.array_equal(g.labels_, f.labels_)
    np.testing.assert_allclose(g.payload_changes_, f.payload_changes_, rtol=1e-5,
                               atol=1e-6 * np.abs(f.payload_changes_).max())


def test_payload_contexts_need_the_rigid_body_library_and_a_known_name():
    lib, X, Y, groups, _ = _two_context_data()
    with pytest.raises(PwmpError, match="rigid_body library"):
        ContextClusterFitter(lib, context_terms="payload").fit(X, Y, groups)
    with pytest.raises(PwmpError, match="context_terms must be one of all, payload"):
        ContextClusterFitter(lib, context_terms="tool").fit(X, Y, groups)
