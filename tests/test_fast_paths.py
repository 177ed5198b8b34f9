"""The agent's per-sample fast paths give what the general code gives, bit for bit.

Each fast path (issue 4, agent CPU per sample) is compared with the general path it
short-cuts, on the same inputs: the block-wise manipulator base features with their
column-by-column definition, the model's residual plan with the axis-by-axis
definition, the single-sample decode and the batch matrix decode with the general
decode, the ``joint_samples`` and the states + torques block joins with the
sample-by-sample join, the detector's and the metrics' one-sample updates and the
window sum's ``push1`` with their array updates. What each is worth per sample is
measured by ``benchmarks/fast_path_benchmark.py``.
"""

from __future__ import annotations

import math
import random

import msgpack
import numpy as np
import pytest

from pwmp.agent import join as join_mod
from pwmp.agent import wire
from pwmp.models.core.detector import AlarmParams, Condition, Detector
from pwmp.agent.join import Joiner, JoinParams
from pwmp.agent.wire import SampleBatch, StateBatch, TorqueBatch
from pwmp.models.core.features import FeatureSpec, Normalizer
from pwmp.models.core.library import ManipulatorLibrary, MonomialLibrary
from pwmp.models.core.metrics import make_metric
from pwmp.models.core.model import AxisModel, PwmpModel
from pwmp.models.core.noise import NoiseScale
from pwmp.models.core.polyset import PolynomialSet


def _reference_base(lib: ManipulatorLibrary, X: np.ndarray) -> np.ndarray:
    """g(x) column by column, as the library defines it."""
    n = X.shape[1] // 3
    cols = []
    for i, k in enumerate(lib.axis_kinds):
        if k == "R":
            ang = X[:, i] * lib.q_scale[i]
            cols += [np.sin(ang), np.cos(ang)]
        else:
            cols.append(X[:, i])
    vel = X[:, n:2 * n]
    cols += [vel[:, i] for i in range(n)]
    cols += [X[:, 2 * n + i] for i in range(n)]
    for eps in lib._eps():
        cols += [np.tanh(vel[:, i] / eps) for i in range(n)]
    if lib.stribeck:
        sign = np.tanh(vel / lib._eps()[0])
        for eps in lib._eps():
            hump = sign * np.exp(-((vel / eps) ** 2))
            cols += [hump[:, i] for i in range(n)]
    return np.stack(cols, axis=1)


@pytest.mark.parametrize("kinds", ["RRRR", "RRPR", "PRRP"])
@pytest.mark.parametrize("stribeck", [True, False])
def test_manipulator_base_is_its_column_definition(kinds, stribeck):
    lib = ManipulatorLibrary(axis_kinds=tuple(kinds), degree=2, stribeck=stribeck,
                             q_scale=(2.2, 2.3, 0.19, 2.7)).fit(12)
    rng = np.random.default_rng(0)
    X = rng.normal(size=(500, 12)) * 2
    X[::17] *= 40
    want = _reference_base(lib, X)
    assert np.array_equal(lib.base(X), want)
    rows = np.concatenate([lib.base(X[i:i + 1]) for i in range(50)])
    assert np.array_equal(rows, want[:50])
    ones = lib.base_ones(X[:7])
    assert np.array_equal(ones[:, :-1], want[:7]) and np.all(ones[:, -1] == 1.0)


def _model(lib, n_axes=4, *, domains_axis=1, empty_axis=3, noise=True, seed=0):
    """A synthetic model: random sparse polynomials, one axis with validity domains,
    one without any polynomial, noise scales on the others."""
    rng = np.random.default_rng(seed)
    nx = 3 * n_axes
    axes = []
    for a in range(1, n_axes + 1):
        n_m = 0 if a == empty_axis else int(rng.integers(2, 6))
        terms = [np.unique(rng.integers(0, lib.n_terms, size=12)) for _ in range(n_m)]
        coefs = [rng.normal(size=t.size) for t in terms]
        doms = None
        if a == domains_axis:
            lo = rng.uniform(-1.5, -0.2, size=(n_m, nx))
            doms = np.stack([lo, lo + rng.uniform(0.8, 3.0, size=(n_m, nx))], axis=2)
        ns = None
        if noise and a != empty_axis:
            S = np.abs(rng.normal(size=(3000, 2)))
            ns = NoiseScale(min_count=20).fit(S, np.abs(rng.normal(size=3000)))
        axes.append(AxisModel(axis=a, polyset=PolynomialSet(lib, terms, coefs, doms),
                              y_scale=float(rng.uniform(0.5, 3)), y_ref=1.0, noise=ns))
    norm = Normalizer.from_dict({"percentile": 99.0,
                                 "scale": rng.uniform(0.5, 2, size=nx).tolist()})
    return PwmpModel(features=FeatureSpec(n_axes=n_axes, dt=0.004), normalizer=norm,
                     library=lib, axes=axes, x_lo=np.full(nx, -2.5),
                     x_hi=np.full(nx, 2.5))


def _inputs(n=400, nx=12, seed=1):
    rng = np.random.default_rng(seed)
    X = rng.normal(size=(n, nx))
    X[::9] *= 4              # out of the training domain
    X[::13, 3] = np.nan
    X[::29, 7] = np.inf
    return X, rng.normal(size=(n, nx // 3)) * 3


def _same(a, b):
    assert len(a) == len(b)
    for x, y in zip(a, b):
        assert x.shape == y.shape and x.flags.c_contiguous
        assert np.array_equal(x, y, equal_nan=True)


@pytest.mark.parametrize("lib", [
    ManipulatorLibrary(axis_kinds=("R", "R", "P", "R"), degree=2,
                       q_scale=(2.2, 2.3, 0.19, 2.7)).fit(12),
    MonomialLibrary(degree=2).fit(12)], ids=["manipulator", "monomial"])
def test_residual_plan_is_the_axis_by_axis_definition(lib):
    model = _model(lib)
    X, tau = _inputs()
    assert model._plan() is not None
    _same(model.candidate_errors(X, tau), model._candidate_errors_generic(X, tau))
    _same(model.detection_errors(X, tau), model._detection_errors_generic(X, tau))
    for i in range(0, 60):     # the agent's one-row calls
        _same(model.detection_errors(X[i:i + 1], tau[i:i + 1]),
              model._detection_errors_generic(X[i:i + 1], tau[i:i + 1]))
    assert [c.shape[1] for c in model.candidate_errors(X[:0], tau[:0])] == \
        [a.n_models for a in model.axes]


def test_residual_plan_follows_replaced_parts():
    lib = ManipulatorLibrary(axis_kinds=("R",) * 4, degree=2,
                             q_scale=(2.2, 2.3, 0.19, 2.7)).fit(12)
    model = _model(lib, noise=False)
    X, tau = _inputs(50)
    first = model.detection_errors(X, tau)
    other = _model(lib, seed=5)
    model.axes[0].noise = other.axes[0].noise          # calibration sets a noise scale
    model.axes[1].polyset = other.axes[1].polyset      # a refit axis
    model.axes[2].y_scale = 2.0 * model.axes[2].y_scale
    model.normalizer = other.normalizer
    _same(model.detection_errors(X, tau), model._detection_errors_generic(X, tau))
    assert not np.array_equal(first[0], model.detection_errors(X, tau)[0],
                              equal_nan=True)


def _random_message(rng: random.Random) -> dict:
    def num():
        r = rng.random()
        return (rng.uniform(-5, 5) if r < 0.8 else rng.choice(
            [rng.randint(-3, 3), float("nan"), float("inf"), True, "x", None, 10 ** 400,
             2 ** 63]))

    def vec():
        if rng.random() < 0.05:
            return num()
        return [num() if rng.random() < 0.1 else rng.uniform(-1, 1)
                for _ in range(rng.choice([4, 4, 4, 3, 0, 65]))]
    msg = {"t": num() if rng.random() < 0.3 else rng.uniform(0, 10)}
    if rng.random() < 0.05:
        del msg["t"]
    for name in ("q", "tau", "qd"):
        if rng.random() < 0.9:
            msg[name] = vec()
    for name in ("seq", "segment"):
        if rng.random() < 0.6:
            msg[name] = rng.randint(0, 99) if rng.random() < 0.8 else num()
    return msg


def _decoded(fn, payload, n_axes):
    try:
        out = fn(payload, n_axes)
    except wire.WireError as err:
        return ("rejected", err.reason)
    except (OverflowError, ValueError) as err:       # what the general path raises
        return ("raised", type(err))
    return ("ok", [None if v is None else (v.dtype, v.shape, v.tobytes())
                   for v in vars(out).values()])


def _payloads(make, n: int, seed: int) -> list[bytes]:
    """msgpack of ``n`` random messages ``make(rng)``, less those msgpack cannot hold
    (an integer of 10 ** 400)."""
    rng, out = random.Random(seed), []
    for _ in range(n):
        try:
            out.append(msgpack.packb(make(rng)))
        except (OverflowError, TypeError):
            continue
    return out


def _decode_all(payloads: list[bytes]) -> list:
    """:func:`_decoded` of every payload by each decoder, 4 axes expected or any."""
    fns = (wire.decode_joint_states, wire.decode_joint_torques,
           wire.decode_joint_samples)
    return [_decoded(fn, p, n) for p in payloads for fn in fns for n in (4, None)]


def test_single_sample_decode_is_the_general_decode(monkeypatch):
    payloads = _payloads(_random_message, 3000, 7)
    fast = _decode_all(payloads)
    assert sum(r[0] == "ok" for r in fast) > 300
    monkeypatch.setattr(wire, "_single", lambda *args: None)
    general = _decode_all(payloads)
    assert fast == general


def _random_batch_message(rng: random.Random) -> dict:
    """A batch message, mostly valid: rows of 4 numbers, now and then a bad element
    (NaN, inf, bool, str, None, an int beyond float or int64), a ragged, missing or
    extra row, a row that is not a list, or too many axes."""
    k = rng.choice([2, 3, 25])

    def num():
        if rng.random() < 0.97:
            return rng.uniform(-5, 5) if rng.random() < 0.9 else rng.randint(-3, 3)
        return rng.choice([float("nan"), float("inf"), True, "x", None, 10 ** 400,
                           2 ** 63])

    def matrix():
        rows = [[num() for _ in range(4)] for _ in range(k)]
        r = rng.random()
        if r < 0.05:
            rows[rng.randrange(k)].append(1.0)            # ragged
        elif r < 0.08:
            rows.pop()                                    # a row short
        elif r < 0.1:
            rows[rng.randrange(k)] = 1.0                  # not a list
        elif r < 0.12:
            rows = [row * 17 for row in rows]             # 68 axes
        elif r < 0.14:
            rows = 3.0
        return rows
    msg = {"t": [0.004 * i for i in range(k)], "q": matrix(), "tau": matrix()}
    if rng.random() < 0.3:
        msg["qd"] = matrix()
    if rng.random() < 0.5:
        msg["seq"] = list(range(k))
    return msg


def test_batch_matrix_decode_is_the_row_by_row_decode(monkeypatch):
    payloads = _payloads(_random_batch_message, 2000, 11)
    fast = _decode_all(payloads)
    assert sum(r[0] == "ok" for r in fast) > 1000
    assert sum(r[0] == "rejected" for r in fast) > 500
    monkeypatch.setattr(wire, "_fast_matrix", lambda *args: None)
    general = _decode_all(payloads)
    assert fast == general


def _join_run(seed: int) -> list:
    """Segments and counters of a random joint_samples stream (gaps, segment changes,
    duplicates, late and reordered messages, qd on some) through a fresh Joiner."""
    rng = random.Random(seed)
    params = JoinParams(max_gap=rng.choice([0.01, 0.1]), max_wait=0.05)
    j, t, seq, seg_no, out = Joiner(params), 0.0, 0, 0, []
    for _ in range(40):
        k = rng.choice([1, 1, 3, 25])
        r = rng.random()
        t += 0.2 if r < 0.1 else (-0.05 if r < 0.15 else 0.0)
        seg_no += rng.random() < 0.1
        ts = t + 0.004 * np.arange(k)
        if k > 2 and rng.random() < 0.15:
            ts[2:] += 0.15                          # a gap inside the message
        segment = np.full(k, seg_no) if rng.random() < 0.5 else None
        if segment is not None and k > 2 and rng.random() < 0.2:
            segment[2:] += 1
        batch = SampleBatch(ts, np.random.default_rng(seed).random((k, 4)),
                            np.random.default_rng(seed + 1).random((k, 4)),
                            np.ones((k, 4)) if rng.random() < 0.2 else None,
                            np.arange(seq, seq + k) if rng.random() < 0.8 else None,
                            segment)
        for s in j.add_samples(batch):
            out.append((s.reset, s.t.tobytes(), s.q.tobytes(), s.tau.tobytes(),
                        None if s.qd is None else s.qd.tobytes()))
        out.append(repr(j.counts))
        if rng.random() < 0.7:
            t, seq = ts[-1] + 0.004, seq + k
    return out


def test_joint_samples_block_join_is_the_sample_by_sample_join(monkeypatch):
    fast = [_join_run(s) for s in range(150)]
    monkeypatch.setattr(join_mod.Joiner, "_samples_whole", lambda self, batch: False)
    assert fast == [_join_run(s) for s in range(150)]


def _pair_join_run(seed: int) -> list:
    """Segments and counters of random joint_states / joint_torques streams through a
    fresh Joiner: messages of 1 to 25 rows, seq on some, torques skewed within or
    beyond the tolerance, lost, late or reordered messages, gaps, segment changes, qd
    on some, either stream first. Each message is what the decoder passes: ``t`` and
    ``seq`` strictly increasing, ``segment`` not decreasing."""
    rng = random.Random(seed)
    params = JoinParams(tolerance=5e-4, max_gap=rng.choice([0.01, 0.1]),
                        max_wait=rng.choice([0.02, 0.05]), max_pending=rng.choice([8, 64]),
                        use_seq=rng.random() < 0.8)
    j, t, seq, seg_no, out = Joiner(params), 0.0, 0, 0, []
    data = np.random.default_rng(seed)

    def record(segments):
        for s in segments:
            out.append((s.reset, s.t.tobytes(), s.q.tobytes(), s.tau.tobytes(),
                        None if s.qd is None else s.qd.tobytes()))
        out.append(repr(j.counts))

    for _ in range(60):
        k = rng.choice([1, 1, 1, 2, 3, 25])
        r = rng.random()
        t += 0.2 if r < 0.08 else (-0.03 if r < 0.13 else 0.0)
        seg_no += rng.random() < 0.1
        ts = t + 0.004 * np.arange(k)
        with_seq = rng.random() < 0.7
        s_seq = np.arange(seq, seq + k) if with_seq else None
        t_seq = None if s_seq is None or rng.random() < 0.1 else s_seq.copy()
        if t_seq is not None and rng.random() < 0.1:
            t_seq[rng.randrange(k):] += 1     # mismatched pairs (still increasing)
        skew = rng.choice([0.0, 0.0, 2e-4, 1e-3])
        segment = np.full(k, seg_no) if rng.random() < 0.3 else None
        sb = StateBatch(ts, data.random((k, 4)),
                        np.ones((k, 4)) if rng.random() < 0.2 else None, s_seq, segment)
        tb = TorqueBatch(ts + skew, data.random((k, 4)), t_seq,
                         segment if rng.random() < 0.5 else None)
        order = [("s", sb), ("t", tb)]
        if rng.random() < 0.4:
            order.reverse()
        if rng.random() < 0.1:
            order.pop(rng.randrange(2))                   # a lost message
        for name, batch in order:
            record(j.add_states(batch) if name == "s" else j.add_torques(batch))
        if rng.random() < 0.8:
            t, seq = ts[-1] + 0.004, seq + k
    record(j.flush())
    return out


def test_states_torques_block_join_is_the_sample_by_sample_join(monkeypatch):
    """The block paths of ``add_states`` / ``add_torques`` (messages of k >= 2 rows)
    against the sample-by-sample join, on streams that take both."""
    taken = []
    whole = join_mod.Joiner._pair_whole

    def spy(self, stream, batch, vecs):
        ok = whole(self, stream, batch, vecs)
        taken.append(ok)
        return ok
    monkeypatch.setattr(join_mod.Joiner, "_pair_whole", spy)
    fast = [_pair_join_run(s) for s in range(200)]
    assert sum(taken) > 100 and not all(taken)
    monkeypatch.setattr(join_mod.Joiner, "_pair_whole", lambda self, *a: False)
    monkeypatch.setattr(join_mod.Joiner, "_append_whole", lambda self, *a: False)
    assert fast == [_pair_join_run(s) for s in range(200)]


@pytest.mark.parametrize("unmonitored", [False, True])
@pytest.mark.parametrize("metric", ["mean", "count", "cusum", "switching"])
def test_detector_one_sample_update_is_the_array_update(metric, unmonitored):
    """Also with axis 2 unmonitored (no polynomial: no metric, η None)."""
    rng = np.random.default_rng(3)
    params = {"count": {"e_thr": 1.0}, "cusum": {"mu0": 0.8, "drift": 0.1},
              "switching": {"penalty": 0.5}}.get(metric, {})

    def detector():
        eta = [0.4, 0.5, 0.4] if metric == "count" else [1.0, 1.2, 0.9]
        metrics = [make_metric(metric, 20, **params) for _ in range(3)]
        if unmonitored:
            eta[1] = metrics[1] = None
        return Detector(3, metrics, eta, AlarmParams(on_delay=0.01, off_delay=0.02))
    n = 600
    cand = [np.abs(rng.normal(size=(n, m))) * (1 + (np.arange(n) // 150 % 2))[:, None]
            for m in (3, 1, 4)]
    cand[1][::7] = np.nan                            # out of domain
    if unmonitored:
        cand[1] = np.empty((n, 0))
        cand[2] = cand[2] * 3.0          # events on the monitored axis 3 instead
    t = np.arange(n) * 0.004
    whole = detector().update(t, cand)
    one, d = [], detector()
    for i in range(n):
        one.append(d.update(t[i:i + 1], [c[i:i + 1] for c in cand]))
    assert np.array_equal(np.concatenate([o.M for o in one]), whole.M, equal_nan=True)
    assert np.array_equal(np.concatenate([o.ratio for o in one]), whole.ratio,
                          equal_nan=True)
    assert np.array_equal(np.concatenate([o.in_domain for o in one]), whole.in_domain)
    assert [e for o in one for e in o.events] == whole.events
    assert whole.events
    if unmonitored:
        assert not any(getattr(e, "axis", 0) == 2 for e in whole.events)
        assert np.isnan(whole.M[:, 1]).all() and not whole.in_domain[:, 1].any()
        assert d.states[1].condition is Condition.UNMONITORED
        assert d.unmonitored_axes == [2] and math.isnan(d.eta[1])
        assert d.ack(2, 9.0) == [] and d.reset(2, 9.0) == []


@pytest.mark.parametrize("metric", ["mean", "count", "cusum", "switching"])
@pytest.mark.parametrize("window", [1, 5, 64])
def test_metric_one_sample_update_is_the_array_update(metric, window):
    """``update1`` (and the window sum's ``push1`` under it) against the array
    definition called with one row, sample after sample: M, domain and counters."""
    params = {"count": {"e_thr": 0.3}, "cusum": {"mu0": 0.25, "drift": 0.05, "cap": 4.0},
              "switching": {"penalty": 0.2}}.get(metric, {})
    rng = np.random.default_rng(window)
    cand = rng.exponential(0.3, size=(1500, 3))
    cand[rng.random(cand.shape) < 0.3] = np.nan
    cand[rng.random(1500) < 0.05] = np.nan          # whole rows out of domain
    cand[::97, 0] = np.inf
    fast, general = make_metric(metric, window, **params), \
        make_metric(metric, window, **params)
    for i in range(cand.shape[0]):
        row = cand[i:i + 1]
        M, ok = fast.update1(row)
        want = general._update_rows(row)
        assert type(M) is float and type(ok) is bool
        assert np.array_equal([M], want, equal_nan=True)
        assert [ok] == general.last_in_domain.tolist() == fast.last_in_domain.tolist()
        assert (fast.n_samples, fast.n_out_of_domain, fast.warmed_up) == \
            (general.n_samples, general.n_out_of_domain, general.warmed_up)
    assert fast.warmed_up


def test_window_sum_push1_is_the_array_push():
    from pwmp.models.core.metrics import _BlockedWindowSum

    rng = np.random.default_rng(4)
    x = rng.normal(size=2000) * 10.0 ** rng.integers(-8, 8, size=2000)
    x[::301] = np.inf
    for T in (1, 3, 50):
        fast, general = _BlockedWindowSum(T), _BlockedWindowSum(T)
        got = [fast.push1(float(v)) for v in x]
        want = np.concatenate([general._push_rows(x[i:i + 1]) for i in range(x.size)])
        assert np.array_equal(got, want, equal_nan=True)
        assert (fast.pos, fast.pre, fast.n) == (general.pos, general.pre, general.n)
        assert np.array_equal(fast.suf, general.suf) and np.array_equal(fast.ring,
                                                                        general.ring)
