"""The per-axis training domain and the not monitored flag (models/core/domain.py)."""

from __future__ import annotations

import itertools
from pathlib import Path

import numpy as np
import pytest

from pwmp.models.core.detector import AlarmParams, Detector, DetectorError
from pwmp.models.core.domain import (DomainEvent, DomainState, axis_domain_features,
                                     base_dependence, domain_rows, next_domain,
                                     not_monitored_report, term_features)
from pwmp.models.core.features import FeatureSpec, Normalizer
from pwmp.models.core.library import ManipulatorLibrary, MonomialLibrary
from pwmp.models.core.metrics import make_metric
from pwmp.models.core.model import AxisModel, PwmpModel
from pwmp.models.core.modelfile import dumps, load_model, loads
from pwmp.models.core.polyset import PolynomialSet

DATA = Path(__file__).parent / "data"
MON, NOT = DomainState(True), DomainState(False)


# ---------------------------------------------------------------------- the rule

@pytest.mark.parametrize("state,ok,t,delay,want", [
    (MON, True, 5.0, 1.0, MON),                              # agrees: unchanged
    (DomainState(True, 4.0), True, 5.0, 1.0, MON),           # agrees: timer off
    (MON, False, 5.0, 0.0, NOT),                             # no delay: flips at once
    (MON, False, 5.0, 1.0, DomainState(True, 5.0)),          # timer starts
    (DomainState(True, 4.0), False, 4.9, 1.0, DomainState(True, 4.0)),   # runs
    (DomainState(True, 4.0), False, 5.0, 1.0, NOT),          # delay elapsed
    (NOT, False, 5.0, 1.0, NOT),
    (DomainState(False, 4.0), False, 5.0, 1.0, NOT),
    (NOT, True, 5.0, 0.0, MON),
    (NOT, True, 5.0, 1.0, DomainState(False, 5.0)),
    (DomainState(False, 4.0), True, 5.0, 1.0, MON),
])
def test_transition_table(state, ok, t, delay, want):
    assert next_domain(state, ok, t, delay) == want


def test_unchanged_state_is_returned_itself():
    s = DomainState(True, 3.0)
    assert next_domain(s, False, 3.5, 1.0) is s and next_domain(MON, True, 0, 1) is MON


def _stream(state, ind, t, delay):
    flips, n_not = [], 0
    for i, (ok, ti) in enumerate(zip(ind.tolist(), t.tolist())):
        new = next_domain(state, ok, ti, delay)
        if new.monitored != state.monitored:
            flips.append((i, new.monitored))
        state = new
        n_not += not state.monitored
    return state, flips, n_not


@pytest.mark.parametrize("seed,delay",
                         list(itertools.product(range(6), (0.0, 0.03, 0.2))))
def test_batch_twin_is_the_rule_whatever_the_cut(seed, delay):
    rng = np.random.default_rng(seed)
    k = 600
    # runs of random length, dt 0.01 with repeated times
    ind = np.repeat(rng.uniform(size=60) < 0.5, rng.integers(1, 25, size=60))[:k]
    t = np.cumsum(rng.choice([0.0, 0.01, 0.01, 0.02], size=ind.size))
    want = _stream(MON, ind, t, delay)
    cuts = np.sort(rng.choice(np.arange(1, ind.size), size=7, replace=False))
    state, flips, n_not = MON, [], 0
    for s, e in zip([0, *cuts], [*cuts, ind.size]):
        state, f, n = domain_rows(state, ind[s:e], t[s:e], delay)
        flips += [(s + i, m) for i, m in f]
        n_not += n
    assert (state, flips, n_not) == want
    assert want[1], "the scenario must flip at least once"


# ----------------------------------------------------------------- the detector

def _detector(n_axes=2, delay=0.05):
    return Detector(n_axes, [make_metric("mean", 3) for _ in range(n_axes)],
                    np.ones(n_axes), AlarmParams(domain_delay=delay), "m")


def _cands(seed, k=500, n_axes=2):
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(n_axes):
        c = rng.exponential(0.3, size=(k, 2))
        ood = np.repeat(rng.uniform(size=50) < 0.4, rng.integers(1, 30, size=50))[:k]
        c[np.flatnonzero(ood)] = np.nan
        out.append(c)
    return np.arange(k) * 0.01, out


@pytest.mark.parametrize("seed", range(4))
def test_detector_batch_equals_stream(seed):
    t, cand = _cands(seed)
    one, many = _detector(), _detector()
    ev_one = [e for i in range(t.size)
              for e in one.update(t[i:i + 1], [c[i:i + 1] for c in cand]).events]
    ev_many = []
    for s in range(0, t.size, 77):
        ev_many += many.update(t[s:s + 77], [c[s:s + 77] for c in cand]).events
    assert ev_one == ev_many and any(isinstance(e, DomainEvent) for e in ev_one)
    assert one.domain_states == many.domain_states
    assert np.array_equal(one.n_not_monitored, many.n_not_monitored)
    samples = [e.sample for e in ev_one]
    assert samples == sorted(samples)


def test_not_monitored_is_a_flag_beside_the_alarm():
    det = _detector(1, delay=0.0)
    out = det.update([0.0, 0.01, 0.02], [np.array([[5.0], [5.0], [5.0]])])
    assert det.states[0].in_alarm
    out = det.update([0.03, 0.04], [np.full((2, 1), np.nan)])
    assert [(e.kind, e.sample) for e in out.events] == [("not_monitored", 3)]
    assert det.states[0].in_alarm and det.not_monitored_axes == [1]
    body = out.events[0].to_dict()
    assert body["type"] == "domain" and body["reason"] == "out_of_domain"
    assert body["monitored"] is False
    out = det.update([0.05], [np.array([[0.0]])])
    assert [e.kind for e in out.events] == ["monitored"] and not det.not_monitored_axes
    assert det.n_not_monitored.tolist() == [2]


def test_an_axis_without_polynomial_never_gets_a_domain_event():
    det = Detector(2, [make_metric("mean", 1), None], [1.0, None],
                   AlarmParams(domain_delay=0.0), "m")
    out = det.update([0.0, 1.0], [np.array([[0.1], [0.1]]), np.empty((2, 0))])
    assert not out.events and det.n_not_monitored.tolist() == [0, 0]


def test_domain_delay_is_validated_and_stored():
    with pytest.raises(DetectorError, match="delays must be >= 0"):
        AlarmParams(domain_delay=-1.0)
    p = AlarmParams(domain_delay=2.0)
    assert AlarmParams.from_dict(p.to_dict()) == p


def test_report_intervals_and_shares():
    det = _detector(1, delay=0.0)
    c = np.array([[0.1]] * 4 + [[np.nan]] * 6 + [[0.1]] * 2)
    rows = np.arange(12) + 100            # recording rows of the samples fed
    out = det.update(np.arange(12) * 0.01, [c])
    rep = not_monitored_report(det, out.events, rows)
    assert rep["not_monitored_intervals"] == [{"axis": 1, "start": 104, "end": 109}]
    assert rep["out_of_domain_share"] == {"1": 0.5}
    assert rep["not_monitored_share"] == {"1": 0.5}
    assert rep["mostly_out_of_domain"] == []


# ------------------------------------------------------ which features bound it

def test_base_dependence_is_what_the_base_features_read():
    lib = ManipulatorLibrary(axis_kinds=("R", "R", "P"), degree=2,
                             q_scale=(2.0, 2.5, 0.2)).fit(9)
    dep = base_dependence(lib)
    rng = np.random.default_rng(0)
    X = rng.normal(size=(50, 9)) * 0.3
    G = lib.base(X)
    for j in range(9):
        Xp = X.copy()
        Xp[:, j] += 0.37
        moved = np.any(lib.base(Xp) != G, axis=0)
        assert np.array_equal(moved, dep[:, j]), lib.base_names_
    assert np.array_equal(base_dependence(MonomialLibrary(2).fit(6)), np.eye(6, dtype=bool))


def _model(coef_q2: float, n_rows=3000, seed=0):
    """Two rotary axes; axis 1's torque is cos q1 + qd1 (+ coef_q2 · sin q2)."""
    lib = ManipulatorLibrary(axis_kinds=("R", "R"), degree=1, q_scale=(1.0, 1.0),
                             stribeck=False).fit(6)
    idx = {tuple(e): i for i, e in enumerate(lib.exponents_.tolist())}

    def term(name):
        e = [0] * len(lib.base_names_)
        e[lib.base_names_.index(name)] = 1
        return idx[tuple(e)]
    terms = [np.array([term("cos(q1)"), term("qd1"), term("sin(q2)")])]
    ps = PolynomialSet(lib, terms, [np.array([1.0, 1.0, coef_q2])])
    ps2 = PolynomialSet(lib, [np.array([term("qdd2")])], [np.array([1.0])])
    rng = np.random.default_rng(seed)
    Xn = rng.uniform(-0.5, 0.5, size=(n_rows, 6))
    tau = np.stack([np.cos(Xn[:, 0]) + Xn[:, 2] + coef_q2 * np.sin(Xn[:, 1]),
                    Xn[:, 5]], axis=1) + rng.normal(0, 0.05, size=(n_rows, 2))
    model = PwmpModel(FeatureSpec(n_axes=2, dt=0.01),
                      Normalizer.from_dict({"percentile": 99.0, "scale": [1.0] * 6}),
                      lib, [AxisModel(1, ps, 1.0, 1.0), AxisModel(2, ps2, 1.0, 1.0)],
                      x_lo=np.full(6, -0.55), x_hi=np.full(6, 0.55))
    return model, Xn, tau


def test_a_joint_that_barely_matters_does_not_bound_the_domain():
    model, Xn, tau = _model(coef_q2=1e-4)
    assert np.flatnonzero(model.axis_term_mask(model.axes[0])).tolist() == [0, 1, 2]
    assert axis_domain_features(model, Xn, tau) == [(0, 2), (5,)]


def test_a_joint_that_matters_bounds_it():
    model, Xn, tau = _model(coef_q2=0.5)
    assert axis_domain_features(model, Xn, tau) == [(0, 1, 2), (5,)]


def test_velocity_terms_always_bound_it():
    # qd1 enters axis 1 (coefficient 1) and is kept; q2's tiny term is dropped
    model, Xn, tau = _model(coef_q2=1e-4)
    model.axes[0].polyset.coefs[0][1] = 1e-6
    model.axes[0].polyset._compile()
    assert 2 in axis_domain_features(model, Xn, tau)[0]


def _rows():
    X = np.zeros((5, 6))
    X[1, 1] = 3.0          # q2 far out: bounds axis 1 only while it counts
    X[2, 4] = 3.0          # qd2: no term of either axis uses it
    X[3, 5] = 3.0          # qdd2: axis 2's only feature
    X[4, 1] = np.nan       # a NaN feature axis 1's terms use
    return X


def test_each_axis_is_bounded_by_its_own_features():
    model, Xn, tau = _model(coef_q2=1e-4)
    cand = model.candidate_errors(_rows(), np.zeros((5, 2)))
    assert np.isnan(cand[0][:, 0]).tolist() == [False, True, False, False, True]
    assert np.isnan(cand[1][:, 0]).tolist() == [False, False, False, True, False]
    for a, cols in zip(model.axes, axis_domain_features(model, Xn, tau)):
        a.domain_features = cols
    cand = model.candidate_errors(_rows(), np.zeros((5, 2)))
    assert np.isnan(cand[0][:, 0]).tolist() == [False, False, False, False, True]
    # the polynomial is evaluated at the real q2, not a clipped one
    assert cand[0][1, 0] == pytest.approx(abs(1.0 + 1e-4 * np.sin(3.0)))
    # the fast plan and the axis-by-axis definition agree bit for bit
    generic = model._candidate_errors_generic(_rows(), np.zeros((5, 2)))
    for c, g in zip(cand, generic):
        assert np.array_equal(c, g, equal_nan=True)


def test_domain_features_round_trip_and_enter_the_model_id():
    model = _model(coef_q2=1e-4)[0]
    data, id_terms = dumps(model)
    assert loads(data).axes[0].domain_features is None
    model.axes[0].domain_features = (0, 2)
    data, id_sel = dumps(model)
    back = loads(data)
    assert back.axes[0].domain_features == (0, 2) and id_sel != id_terms


def test_a_file_written_before_is_bounded_by_its_terms():
    model = load_model(DATA / "model_schema1.pwmp")
    for a in model.axes:
        assert a.domain_features is None
        assert np.array_equal(model.axis_domain_mask(a), model.axis_term_mask(a))
        assert np.array_equal(model.axis_term_mask(a),
                              term_features(model.library, a.polyset))


def test_the_docs_quote_the_code_defaults():
    from pwmp.models.core import domain

    docs = Path(__file__).resolve().parents[1] / "docs"
    agent, wire_md = (docs / "agent.md").read_text(), (docs / "wire.md").read_text()
    delay = f"{AlarmParams().domain_delay:g} s"
    assert f"`domain_delay` (`AlarmParams`, {delay})" in agent
    assert f"`domain_delay` seconds (`AlarmParams`, {delay})" in wire_md
    assert f"`MOSTLY_OUT` = {domain.MOSTLY_OUT:g}" in agent
    assert f"`DOMAIN_IMPORTANCE` ({domain.DOMAIN_IMPORTANCE:g})" in agent
    from pwmp.models.fit.fitting import DOMAIN_PAD, FitConfig

    flat = " ".join(agent.split())   # the quotes, whatever the line breaks
    assert f"`DOMAIN_PAD` ({100 * DOMAIN_PAD:g} %)" in flat
    pad = FitConfig().derivative_domain_pad
    assert f"(`FitConfig.derivative_domain_pad`, default {100 * pad:g} %)" in flat


def test_derivative_domain_pad_widens_the_motion_features_only():
    """FitConfig.derivative_domain_pad: the box on q̇ and q̈ is their training range
    widened by that share of their span on either side, q keeps DOMAIN_PAD; a row
    beyond the narrow box is not monitored by the default model and is by the wide one;
    a negative or non-finite share fails in one line."""
    from dataclasses import replace

    from pwmp.models.core.errors import PwmpError
    from pwmp.models.fit.fitting import DOMAIN_PAD, FitConfig, fit_model
    from pwmp.models.sim.simulate import simulate

    rec = simulate(4, 8.0, seed=3)
    base = FitConfig(th=0.5, degree=1, jobs=1, max_iter=30)
    narrow = fit_model(rec, base)
    wide = fit_model(rec, replace(base, derivative_domain_pad=0.5))
    n = rec.n_axes
    assert base.derivative_domain_pad == DOMAIN_PAD
    np.testing.assert_allclose(wide.x_lo[:n], narrow.x_lo[:n])
    np.testing.assert_allclose(wide.x_hi[:n], narrow.x_hi[:n])
    np.testing.assert_allclose((wide.x_hi - wide.x_lo)[n:] / (narrow.x_hi - narrow.x_lo)[n:],
                               (1 + 2 * 0.5) / (1 + 2 * DOMAIN_PAD))
    centre = (narrow.x_lo + narrow.x_hi) / 2
    row = centre.copy()
    row[n] = narrow.x_hi[n] + 0.1 * (narrow.x_hi[n] - narrow.x_lo[n])   # q̇_1 beyond
    for model, inside in ((narrow, False), (wide, True)):
        assert model.in_axis_domain(row[None], model.axes[0]).tolist() == [inside]
    for bad in (-0.1, float("nan"), float("inf")):
        with pytest.raises(PwmpError, match="derivative_domain_pad must be a share"):
            fit_model(rec, replace(base, derivative_domain_pad=bad))
