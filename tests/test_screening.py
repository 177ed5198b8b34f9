"""Library screening of the merged fit: the exact-dynamics terms survive it, the
lockstep paths are OMP's, and the fit stays deterministic and independent of --jobs."""

from __future__ import annotations

import inspect

import numpy as np
import pytest
from numpy.testing import assert_array_equal

from pwmp.models.core.features import FeatureSpec, Normalizer
from pwmp.models.core.library import make_library
from pwmp.models.core.recording import median_dt
from pwmp.models.fit.fitting import FitConfig, fit_model, training_matrix
from pwmp.models.fit.screening import screen_terms, subsample_rows
from pwmp.models.fit.solvers import OMPSolver, _standardise, omp_supports
from pwmp.models.sim.simulate import simulate

#: the rigid-body terms of the built-in SCARA's τ (ScaraRobot.inverse_dynamics)
SCARA_TERMS = {
    1: ["qdd1", "cos(q2)*qdd1", "qdd2", "cos(q2)*qdd2", "qdd4", "sin(q2)*qd1*qd2",
        "sin(q2)*qd2^2"],
    2: ["qdd1", "cos(q2)*qdd1", "qdd2", "qdd4", "sin(q2)*qd1^2"],
    3: ["1", "qdd3"],
    4: ["qdd1", "qdd2", "qdd4"],
}


@pytest.fixture(scope="module")
def scara():
    rec = simulate(6, 10.0, seed=1)
    spec = FeatureSpec(n_axes=4, dt=median_dt(rec), use_measured_qd=True)
    X, tau, traj = training_matrix(rec, spec)
    norm = Normalizer().fit(X)
    lib = make_library("manipulator", degree=3, n_features=12,
                       q_scale=norm.scale_[:4], axis_kinds="RRPR")
    return rec, lib, norm.transform(X), tau, traj


def test_screening_keeps_the_exact_dynamics_terms_of_the_scara(scara):
    _, lib, Xn, tau, traj = scara
    segs = [np.flatnonzero(traj == g) for g in np.unique(traj)]
    pick, piece = subsample_rows(segs, 4000, np.random.default_rng(0))
    assert 4000 <= pick.size <= 4000 + len(segs) and np.all(np.diff(pick) > 0)
    assert_array_equal(traj[pick], np.unique(traj)[piece])
    kept = screen_terms(lib, Xn[pick], tau[pick] / np.abs(tau).max(axis=0), 150,
                        groups=piece)
    assert kept.size < lib.n_terms
    names = set(lib.term_names(kept))
    for axis, terms in SCARA_TERMS.items():
        assert set(terms) <= names, (axis, set(terms) - names)
    # one axis alone keeps its inertia and Coriolis terms (the tool's small I_t·q̈4
    # enters through axis 4 in the union above)
    one = set(lib.term_names(screen_terms(lib, Xn[pick], tau[pick, 0], 150)))
    assert set(SCARA_TERMS[1]) - {"qdd4"} <= one


def test_lockstep_paths_are_the_omp_paths():
    rng = np.random.default_rng(3)
    Phi = rng.standard_normal((400, 60))
    Phi[:, -1] = 1.0  # the constant term
    Y = np.column_stack([Phi[:, :5] @ rng.standard_normal(5),
                         Phi[:, 3:12] @ rng.standard_normal(9)])
    Y += 0.01 * rng.standard_normal(Y.shape)
    Z, _, _, _, _, _ = _standardise(Phi, Y[:, 0])
    Yc = Y - Y.mean(axis=0)
    supports = omp_supports(Z, Yc, 12)
    for t in range(2):
        own = np.flatnonzero(OMPSolver(max_terms=13).solve(Phi, Y[:, t])[:-1])
        assert_array_equal(supports[t], own)
    # several terms a step: a superset of the planted terms, within the cap
    wide = omp_supports(Z, Yc, 20, per_step=5)
    assert set(range(5)) <= set(wide[0]) and set(range(3, 12)) <= set(wide[1])
    assert all(s.size <= 20 for s in wide)


def _polys(model):
    return [[(t.tolist(), c.tobytes()) for t, c in zip(a.polyset.terms, a.polyset.coefs)]
            for a in model.axes]


def test_merged_fit_is_deterministic_and_independent_of_jobs(scara):
    rec = scara[0]
    # screen_above=0: the SCARA's 933-term library is screened too (by default only
    # libraries of more than screen_above terms are)
    one = fit_model(rec, FitConfig(jobs=1, screen_above=0))
    two = fit_model(rec, FitConfig(jobs=2, screen_above=0))
    again = fit_model(rec, FitConfig(jobs=1, screen_above=0))
    assert _polys(one) == _polys(two) == _polys(again)
    assert all(a.n_models >= 1 for a in one.axes)
    # the polynomials index the whole library (model files do not change), the one
    # the model holds, also when fitted in other processes
    assert all(a.polyset.library is two.library for a in two.axes)
    top = max(int(t.max()) for a in one.axes for t in a.polyset.terms)
    assert top < one.library.n_terms


def test_modelling_notes_quote_the_screening_defaults():
    """docs/modelling.md §2c quotes the screening defaults: read them back."""
    import inspect
    import re
    from pathlib import Path

    from pwmp.models.fit.merging import SegmentMergingFitter

    text = (Path(__file__).resolve().parents[1] / "docs" / "modelling.md").read_text()
    text = re.sub(r"\s+", " ", text)
    found = re.search(r"on (\d[\d ]*) fit rows drawn evenly over the pieces, standardised "
                      r"as the solver does, screen_terms = (\d+) terms per axis, (\d+) "
                      r"added per step", text)
    assert found, "docs/modelling.md no longer quotes the screening defaults"
    own = SegmentMergingFitter(None, None)
    step = inspect.signature(screen_terms).parameters["per_step"].default
    assert (int(found[1].replace(" ", "")), int(found[2]), int(found[3])) == (
        own.screen_rows, own.screen_terms, step)
    assert (f"`SegmentMergingFitter(screen_terms={own.screen_terms}, "
            f"screen_rows={own.screen_rows}, screen_above={own.screen_above})`: only a "
            f"library of more than {own.screen_above} terms is screened") in text


def test_only_a_large_library_is_screened_by_default(scara):
    """screen_above: a 4-axis library (933 terms) keeps every column, a larger one is
    screened; FitConfig takes the fitter's defaults."""
    from pwmp.models.fit.fitting import make_fitter
    from pwmp.models.fit.merging import SegmentMergingFitter

    rec = scara[0]
    assert FitConfig().screen_above == inspect.signature(
        SegmentMergingFitter).parameters["screen_above"].default
    model = fit_model(rec, FitConfig(jobs=1))
    X, tau, traj = training_matrix(rec, model.features)
    Xn = model.normalizer.transform(X)
    for above, screened in ((FitConfig().screen_above, False), (0, True)):
        fitter = make_fitter(FitConfig(screen_above=above), model.library, 1)
        design = fitter.build_design(Xn[:4000], tau[:4000] / np.abs(tau).max(axis=0),
                                     traj[:4000])
        n_cols = design.terms.size
        assert (n_cols < model.library.n_terms) is screened
