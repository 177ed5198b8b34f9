"""Property-based tests of the wire decoders (``agent/wire.py``) and of the join.

Property: whatever the bytes, a decoder returns a well-formed batch (finite, strictly
increasing ``t``, consistent shapes) or raises :class:`WireError` with a
:class:`Reason` and a non-empty detail — never another exception, never a hang
(hypothesis ``deadline``). The join never loses a sample uncounted.
"""

from __future__ import annotations

import json
import math

import msgpack
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from pwmp.agent import wire
from pwmp.agent.join import Joiner, JoinParams
from pwmp.agent.wire import Limits, Reason, WireError

SETTINGS = settings(max_examples=150, deadline=500,
                    suppress_health_check=[HealthCheck.too_slow])
SMALL = Limits(max_payload_bytes=64 * 1024, max_batch=64, max_axes=8)
DECODERS = [wire.decode_joint_states, wire.decode_joint_torques,
            wire.decode_joint_samples]

floats = st.floats(allow_nan=True, allow_infinity=True) | st.sampled_from(
    [math.nan, math.inf, -math.inf, 1e308, -1e308, 5e-324, 0.0, -0.0])
ints = st.integers(min_value=-(2**63), max_value=2**64 - 1)   # what msgpack carries
scalars = st.none() | st.booleans() | ints | floats | st.text(max_size=8) \
    | st.binary(max_size=8)
anything = st.recursive(
    scalars, lambda inner: st.lists(inner, max_size=6)
    | st.dictionaries(st.text(max_size=6) | ints, inner, max_size=6), max_leaves=40)


def vector(n):
    return st.lists(floats | ints, min_size=n, max_size=n)


@st.composite
def near_valid(draw):
    """Maps shaped like input messages with every field possibly wrong: times
    backwards, repeated, far in the future, non-finite; rows of the wrong length;
    batches longer than the limit; wrong types anywhere."""
    k = draw(st.integers(0, SMALL.max_batch + 2))
    n = draw(st.sampled_from([0, 1, 2, 3, 4, SMALL.max_axes + 1]))
    single = draw(st.booleans())
    if single:
        t = draw(floats | ints | anything)
    else:
        base = draw(st.sampled_from([0.0, 1e9, 1e300, -5.0]))
        steps = draw(st.lists(st.sampled_from([1e-3, 0.0, -1e-3, 1e6, math.nan]),
                              min_size=k, max_size=k))
        t = list(base + np.cumsum(steps)) if k else []
        t = [float(x) for x in t]
    msg = {"t": t}
    for name in draw(st.sets(st.sampled_from(["q", "qd", "tau", "seq", "segment"]))):
        if name in ("seq", "segment"):
            msg[name] = draw(ints) if single else draw(st.lists(ints, max_size=k + 1))
        elif single:
            msg[name] = draw(vector(n) | anything)
        else:
            rows = draw(st.integers(0, k + 1))
            msg[name] = draw(st.lists(vector(n), min_size=rows, max_size=rows)
                             | anything)
    if draw(st.booleans()):
        msg[draw(st.text(max_size=4))] = draw(anything)
    return msg


def check(decode, payload: bytes, n_axes, encoding=wire.MSGPACK):
    try:
        out = decode(payload, n_axes, encoding=encoding, limits=SMALL)
    except WireError as err:
        assert isinstance(err.reason, Reason) and err.detail
        return err.reason
    t = out.t
    assert t.ndim == 1 and 1 <= t.shape[0] <= SMALL.max_batch
    assert np.isfinite(t).all() and (np.diff(t) > 0).all()
    for name in ("q", "qd", "tau"):
        arr = getattr(out, name, None)
        if arr is not None:
            assert arr.shape[0] == t.shape[0] and 1 <= arr.shape[1] <= SMALL.max_axes
            assert np.isfinite(arr).all()
            if n_axes is not None:
                assert arr.shape[1] == n_axes
    if out.seq is not None:
        assert out.seq.shape == t.shape and (np.diff(out.seq) > 0).all()
    return None


@SETTINGS
@given(st.binary(max_size=512), st.sampled_from([None, 3]),
       st.sampled_from(DECODERS))
def test_random_bytes(data, n_axes, decode):
    check(decode, data, n_axes)
    check(decode, data, n_axes, wire.JSON)


@SETTINGS
@given(anything, st.sampled_from([None, 3]), st.sampled_from(DECODERS))
def test_any_msgpack_value(obj, n_axes, decode):
    check(decode, msgpack.packb(obj, use_bin_type=True), n_axes)


@SETTINGS
@given(near_valid(), st.sampled_from([None, 2, 3]), st.sampled_from(DECODERS),
       st.sampled_from(["msgpack", "json"]))
def test_near_valid_messages(msg, n_axes, decode, fmt):
    if fmt == "json":
        payload = json.dumps(msg, default=repr).encode()   # NaN/Infinity literals too
        check(decode, payload, n_axes, wire.JSON)
    else:
        check(decode, msgpack.packb(msg, use_bin_type=True), n_axes)


@SETTINGS
@given(near_valid(), st.integers(0, 400), st.sampled_from(DECODERS))
def test_truncated_valid_payloads(msg, cut, decode):
    payload = msgpack.packb(msg, use_bin_type=True)
    check(decode, payload[:cut], None)


@pytest.mark.parametrize("payload,encoding", [
    (b"\x91" * 100_000 + b"\xc0", wire.MSGPACK),        # 100k nested arrays
    (b"\x81\xa1t" * 50_000 + b"\xc0", wire.MSGPACK),    # 50k nested maps
    (b"[" * 100_000 + b"]" * 100_000, wire.JSON),       # deep JSON
    (b'{"t":' * 50_000 + b"0" + b"}" * 50_000, wire.JSON),
    (b"\xdd\xff\xff\xff\xff", wire.MSGPACK),            # array32 claiming 4G items
    (b"\xdb\xff\xff\xff\xff", wire.MSGPACK),            # str32 claiming 4 GB
    (msgpack.packb({"t": list(range(10**5))}), wire.MSGPACK),   # huge batch
    (msgpack.packb({"t": 0.0, "q": [0.0] * 10**5}), wire.MSGPACK),  # huge vector
])
def test_hostile_shapes_are_rejected_with_a_reason(payload, encoding):
    for decode in DECODERS:
        reason = check(decode, payload, None, encoding)
        assert reason is not None
        # and with the default limits, which let most of these reach the parser
        # (deep JSON raised RecursionError here before wire.py caught it)
        try:
            decode(payload, None, encoding=encoding)
        except WireError as err:
            assert err.detail
        else:
            raise AssertionError("accepted")


def test_limits_are_enforced_exactly():
    ok = msgpack.packb({"t": [float(i) for i in range(64)],
                        "q": [[0.0] for _ in range(64)]})
    assert check(wire.decode_joint_states, ok, 1) is None
    big = msgpack.packb({"t": [float(i) for i in range(65)],
                         "q": [[0.0] for _ in range(65)]})
    assert check(wire.decode_joint_states, big, 1) is Reason.TOO_LARGE


# --------------------------------------------------------------------------- join


@st.composite
def sample_batches(draw):
    """joint_samples batches with arbitrary (valid per message) times: backwards
    across messages, repeated, jumping far into the future."""
    out = []
    for _ in range(draw(st.integers(1, 12))):
        k = draw(st.integers(1, 8))
        start = draw(st.sampled_from([0.0, 0.05, 1.0, -1.0, 1e6, 1e12]))
        steps = draw(st.lists(st.sampled_from([1e-3, 4e-3, 0.2, 10.0]), min_size=k,
                              max_size=k))
        t = start + np.cumsum(steps)
        seq = draw(st.none() | st.just(np.arange(k, dtype=np.int64)
                                       + draw(st.integers(0, 50))))
        out.append(wire.SampleBatch(t=t, q=np.zeros((k, 2)), tau=np.zeros((k, 2)),
                                    seq=seq))
    return out


@SETTINGS
@given(sample_batches())
def test_join_accounts_for_every_sample(batches):
    j = Joiner(JoinParams())
    segments = []
    for b in batches:
        segments += j.add_samples(b)
    emitted = [s.t for s in segments]
    times = np.concatenate(emitted) if emitted else np.empty(0)
    c = j.counts
    # strictly increasing out within a stream epoch; a new epoch (time went back by
    # more than epoch_back) starts with a segment marked epoch (and reset)
    starts = [i for i, s in enumerate(segments) if s.epoch]
    assert len(starts) <= c["epochs"] and all(segments[i].reset for i in starts)
    for a, b in zip([0, *starts], [*starts, len(segments)]):
        part = np.concatenate([s.t for s in segments[a:b]]) if b > a else np.empty(0)
        assert (np.diff(part) > 0).all()
    if c["epochs"] == 0:
        assert (np.diff(times) > 0).all()
    total = sum(b.t.shape[0] for b in batches)
    assert c["direct"] == times.shape[0]
    assert c["direct"] + sum(c["dropped"]["sample"].values()) == total
