"""Features of eq. (7): stencil taps, batch = stream bit for bit, trajectory boundaries."""

from __future__ import annotations

import numpy as np
import pytest
from numpy.testing import assert_allclose, assert_array_equal

from pwmp.models.core.errors import PwmpError
from pwmp.models.core.features import (
    FeatureSpec,
    Normalizer,
    StreamingFeatures,
    apply_stencil,
    savgol_stencils,
)
from pwmp.models.core.recording import Recording

DT = 0.004


def _recording(lengths=(60, 45, 70), n_axes=3, with_qd=False, seed=0) -> Recording:
    """Smooth random motions, one block per trajectory, ids 10, 11, ... in file order."""
    rng = np.random.default_rng(seed)
    parts = []
    for k, m in enumerate(lengths):
        t = np.arange(m) * DT
        freq = rng.uniform(0.5, 3.0, n_axes)
        phase = rng.uniform(0, 2 * np.pi, n_axes)
        q = np.sin(2 * np.pi * freq * t[:, None] + phase) + 1e-3 * rng.standard_normal(
            (m, n_axes))
        qd = 2 * np.pi * freq * np.cos(2 * np.pi * freq * t[:, None] + phase)
        tau = rng.standard_normal((m, n_axes))
        parts.append((t, q, qd, tau, np.full(m, 10 + k, dtype=np.int64)))
    t, q, qd, tau, traj = (np.concatenate([p[i] for p in parts]) for i in range(5))
    return Recording(t=t, q=q, tau=tau, trajectory=traj, qd=qd if with_qd else None)


# --------------------------------------------------------------------------- stencils

def test_central_taps_are_the_central_difference():
    c1, c2 = savgol_stencils(1, 2)
    assert_allclose(c1, [-0.5, 0.0, 0.5], atol=1e-14)
    assert_allclose(c2, [1.0, -2.0, 1.0], atol=1e-13)


def test_central_features_equal_hand_computed_difference():
    rec = _recording(lengths=(40,), n_axes=2)
    spec = FeatureSpec(n_axes=2, dt=DT, method="central", use_measured_qd=False)
    assert spec.half_width == 1 and spec.lag == 1 and spec.width == 3
    X, valid = spec.transform(rec)
    q = rec.q
    want_qd = (q[2:] - q[:-2]) / (2 * DT)
    want_qdd = (q[2:] - 2 * q[1:-1] + q[:-2]) / DT ** 2
    assert_array_equal(valid, np.r_[False, np.ones(38, bool), False])
    assert_array_equal(X[1:-1, :2], q[1:-1])
    assert_allclose(X[1:-1, 2:4], want_qd, rtol=1e-12, atol=1e-9)
    assert_allclose(X[1:-1, 4:6], want_qdd, rtol=1e-9, atol=1e-6)


def test_central_overrides_half_width():
    spec = FeatureSpec(n_axes=1, dt=DT, method="central", half_width=4, polyorder=3)
    assert (spec.half_width, spec.polyorder) == (1, 2)


@pytest.mark.parametrize("half_width, polyorder", [(2, 2), (3, 2), (3, 3), (4, 4),
                                                   (5, 3)])
def test_savgol_exact_on_polynomials_up_to_polyorder(half_width, polyorder):
    rng = np.random.default_rng(half_width * 10 + polyorder)
    dt = 0.01
    t = np.arange(50) * dt
    spec = FeatureSpec(n_axes=1, dt=dt, method="savgol", half_width=half_width,
                       polyorder=polyorder, use_measured_qd=False)
    for deg in range(polyorder + 1):
        c = rng.uniform(-2, 2, deg + 1)  # highest power first (np.polyval order)
        q = np.polyval(c, t)
        qd = np.polyval(np.polyder(c, 1), t) if deg >= 1 else np.zeros_like(t)
        qdd = np.polyval(np.polyder(c, 2), t) if deg >= 2 else np.zeros_like(t)
        rec = Recording(t=t, q=q[:, None], tau=np.zeros((t.size, 1)),
                        trajectory=np.zeros(t.size, dtype=np.int64))
        X, valid = spec.transform(rec)
        h = half_width
        assert valid[h:-h].all() and not valid[:h].any() and not valid[-h:].any()
        assert_allclose(X[valid, 1], qd[valid], rtol=1e-8, atol=1e-8)
        assert_allclose(X[valid, 2], qdd[valid], rtol=1e-6, atol=1e-6)


def test_savgol_not_exact_above_polyorder():
    # Beyond polyorder the taps are biased (here q̈ of t⁴ is off by ≈ 1.9e-3, a
    # constant): the exactness checked above is a property that can fail.
    dt = 0.01
    t = np.arange(40) * dt
    q = t ** 4
    spec = FeatureSpec(n_axes=1, dt=dt, half_width=3, polyorder=2, use_measured_qd=False)
    rec = Recording(t=t, q=q[:, None], tau=np.zeros((t.size, 1)),
                    trajectory=np.zeros(t.size, dtype=np.int64))
    X, valid = spec.transform(rec)
    assert np.max(np.abs(X[valid, 2] - 12 * t[valid] ** 2)) > 1e-3


def test_apply_stencil_valid_mode():
    buf = np.arange(10.0)[:, None] ** 2
    out = apply_stencil(buf, np.array([1.0, -2.0, 1.0]))
    assert out.shape == (8, 1)
    assert_array_equal(out, np.full((8, 1), 2.0))
    assert apply_stencil(buf[:2], np.array([1.0, -2.0, 1.0])).shape == (0, 1)


def test_measured_qd_is_used_and_differentiated():
    rec = _recording(lengths=(50,), n_axes=2, with_qd=True)
    spec = FeatureSpec(n_axes=2, dt=DT, half_width=2, polyorder=2)
    X, valid = spec.transform(rec)
    d1, _ = spec.taps()
    assert_array_equal(X[valid, 2:4], rec.qd[valid])
    assert_array_equal(X[valid, 4:6], apply_stencil(rec.qd, d1))
    # without measured qd the velocity columns come from q instead
    X2, _ = FeatureSpec(n_axes=2, dt=DT, half_width=2, polyorder=2,
                        use_measured_qd=False).transform(rec)
    assert not np.array_equal(X2[valid, 2:4], rec.qd[valid])


@pytest.mark.parametrize("kwargs", [{"method": "spline"}, {"dt": 0.0},
                                    {"dt": float("nan")},
                                    {"half_width": 0}, {"polyorder": 1},
                                    {"half_width": 2, "polyorder": 5}])
def test_bad_spec_raises(kwargs):
    args = {"n_axes": 2, "dt": DT} | kwargs
    with pytest.raises(PwmpError):
        FeatureSpec(**args)


def test_transform_axis_mismatch_raises():
    with pytest.raises(PwmpError, match="axes"):
        FeatureSpec(n_axes=2, dt=DT).transform(_recording(n_axes=3))


def test_spec_dict_round_trip():
    spec = FeatureSpec(n_axes=4, dt=DT, method="savgol", half_width=4, polyorder=3,
                       use_measured_qd=False)
    assert FeatureSpec.from_dict(spec.to_dict()) == spec
    assert spec.names()[:2] == ["q1", "q2"] and len(spec.names()) == spec.n_features


# ------------------------------------------------------------------ batch == stream

def _stream(spec, rec, sizes_rng=None, single=False):
    """Feed each trajectory to a StreamingFeatures (reset in between)."""
    has_qd = rec.qd is not None
    sf = StreamingFeatures(spec, has_qd=has_qd)
    ts, xs, taus = [], [], []
    for seg in rec.segments():
        sf.reset()
        k = seg.start
        while k < seg.stop:
            if single:
                step = 1
            else:
                step = int(sizes_rng.integers(0, 12))
            stop = min(k + step, seg.stop)
            if single:  # one sample: 1-D rows, scalar time
                args = (rec.t[k], rec.q[k], rec.tau[k])
                kw = {"qd": rec.qd[k]} if sf.has_qd else {}
            else:
                args = (rec.t[k:stop], rec.q[k:stop], rec.tau[k:stop])
                kw = {"qd": rec.qd[k:stop]} if sf.has_qd else {}
            t_c, x_c, tau_c = sf.update(*args, **kw)
            assert sf.buffered <= spec.width - 1
            ts.append(t_c)
            xs.append(x_c)
            taus.append(tau_c)
            k = max(stop, k + 1) if single else stop
    return np.concatenate(ts), np.concatenate(xs), np.concatenate(taus)


@pytest.mark.parametrize("with_qd", [False, True])
@pytest.mark.parametrize("method, half_width", [("central", 1), ("savgol", 3),
                                                ("savgol", 5)])
@pytest.mark.parametrize("single", [True, False])
@pytest.mark.parametrize("tau_filter", [False, True])
def test_stream_equals_batch_bit_for_bit(with_qd, method, half_width, single, tau_filter):
    rec = _recording(lengths=(60, 45, 70), n_axes=3, with_qd=with_qd, seed=3)
    spec = FeatureSpec(n_axes=3, dt=DT, method=method, half_width=half_width,
                       tau_filter=tau_filter)
    X, valid = spec.transform(rec)
    t_s, x_s, tau_s = _stream(spec, rec, np.random.default_rng(7), single=single)
    assert_array_equal(t_s, rec.t[valid])
    assert_array_equal(x_s, X[valid])
    assert_array_equal(tau_s, spec.torque(rec)[valid])
    if tau_filter and half_width > 1:  # the smoother did act on this noisy τ
        assert not np.allclose(tau_s, rec.tau[valid])


@pytest.mark.parametrize("seed", range(5))
def test_stream_random_batches_bit_for_bit(seed):
    rec = _recording(lengths=(33, 80, 9, 51), n_axes=2, with_qd=bool(seed % 2),
                     seed=seed)
    spec = FeatureSpec(n_axes=2, dt=DT, half_width=3 + seed, polyorder=3,
                       tau_filter=bool(seed % 3))
    X, valid = spec.transform(rec)
    t_s, x_s, tau_s = _stream(spec, rec, np.random.default_rng(100 + seed))
    assert_array_equal(t_s, rec.t[valid])
    assert_array_equal(x_s, X[valid])
    assert_array_equal(tau_s, spec.torque(rec)[valid])


def test_stream_needs_qd_when_opened_with_it():
    spec = FeatureSpec(n_axes=2, dt=DT)
    sf = StreamingFeatures(spec, has_qd=True)
    with pytest.raises(PwmpError, match="qd"):
        sf.update([0.0], [[0.0, 0.0]], [[0.0, 0.0]])
    # a spec that ignores measured qd does not ask for it
    sf2 = StreamingFeatures(FeatureSpec(n_axes=2, dt=DT, use_measured_qd=False),
                            has_qd=True)
    assert not sf2.has_qd


def test_stream_reset_forgets_the_ring():
    spec = FeatureSpec(n_axes=1, dt=DT, method="central")
    sf = StreamingFeatures(spec)
    sf.update([0.0, DT], [[0.0], [1.0]], [[0.0], [0.0]])
    assert sf.buffered == 2
    sf.reset()
    assert sf.buffered == 0
    t_c, x_c, _ = sf.update([2 * DT], [[5.0]], [[0.0]])
    assert t_c.size == 0 and x_c.shape == (0, 3)


# --------------------------------------------------------------------- boundaries

@pytest.mark.parametrize("half_width", [1, 3])
def test_rows_near_a_boundary_are_invalid(half_width):
    lengths = (60, 45, 70)
    rec = _recording(lengths=lengths, seed=1)
    spec = FeatureSpec(n_axes=3, dt=DT, half_width=half_width,
                       method="central" if half_width == 1 else "savgol")
    X, valid = spec.transform(rec)
    h = half_width
    want = np.concatenate([np.r_[np.zeros(h, bool), np.ones(m - 2 * h, bool),
                                 np.zeros(h, bool)] for m in lengths])
    assert_array_equal(valid, want)
    assert np.isnan(X[~valid]).all() and np.isfinite(X[valid]).all()


def test_short_trajectory_has_no_features():
    rec = _recording(lengths=(30, 6, 30), seed=2)  # 6 < 2h + 1 = 7
    _X, valid = FeatureSpec(n_axes=3, dt=DT, half_width=3).transform(rec)
    assert not valid[30:36].any()
    assert valid[:30].sum() == 24 and valid[36:].sum() == 24


@pytest.mark.parametrize("with_qd", [False, True])
def test_changing_one_trajectory_never_changes_another(with_qd):
    rec = _recording(lengths=(60, 45, 70), with_qd=with_qd, seed=4)
    spec = FeatureSpec(n_axes=3, dt=DT, half_width=3)
    X, valid = spec.transform(rec)
    seg = rec.segments()[1]
    q, tau = rec.q.copy(), rec.tau.copy()
    q[seg] += 100.0 * np.random.default_rng(0).standard_normal(q[seg].shape)
    qd = None
    if with_qd:
        qd = rec.qd.copy()
        qd[seg] *= -3.0
    other = Recording(t=rec.t, q=q, tau=tau, trajectory=rec.trajectory, qd=qd)
    X2, valid2 = spec.transform(other)
    assert_array_equal(valid2, valid)
    outside = np.ones(rec.n_samples, bool)
    outside[seg] = False
    assert_array_equal(X2[outside], X[outside])  # NaN rows compare equal
    assert not np.array_equal(X2[seg][valid[seg]], X[seg][valid[seg]])


# --------------------------------------------------------------------- Normalizer

def test_normalizer_p99_per_column():
    rng = np.random.default_rng(5)
    X = rng.standard_normal((1000, 4)) * np.array([1.0, 10.0, 0.1, 3.0])
    X[3, 1] = np.nan
    X[:, 2] = 0.0  # a constant zero column keeps scale 1
    norm = Normalizer().fit(X)
    want = np.nanpercentile(np.abs(X), 99, axis=0)
    assert_allclose(norm.scale_[[0, 1, 3]], want[[0, 1, 3]], rtol=0, atol=0)
    assert norm.scale_[2] == 1.0
    Xn = norm.transform(X)
    assert_array_equal(Xn[:, 0], X[:, 0] / want[0])
    assert np.mean(np.abs(Xn[:, 0]) <= 1.0) == pytest.approx(0.99, abs=0.002)


def test_normalizer_other_percentile_and_round_trip():
    X = np.arange(1, 101, dtype=float)[:, None] * np.array([1.0, -2.0])
    norm = Normalizer(percentile=50).fit(X)
    assert_allclose(norm.scale_, [50.5, 101.0])
    back = Normalizer.from_dict(norm.to_dict())
    assert back.percentile == 50
    assert_array_equal(back.transform(X), norm.transform(X))


def test_normalizer_transform_before_fit_raises_not_fitted():
    from pwmp.models.core.errors import NotFittedError

    with pytest.raises(NotFittedError):
        Normalizer().transform(np.ones((2, 2)))
