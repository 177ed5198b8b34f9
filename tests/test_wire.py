"""Wire schema 1: every rejection reason is reachable, valid payloads round-trip."""

import json
import math

import msgpack
import numpy as np
import pytest

from pwmp.agent import wire
from pwmp.agent.wire import (
    JSON,
    Limits,
    Reason,
    WireError,
    decode_joint_samples,
    decode_joint_states,
    decode_joint_torques,
)
from pwmp.models.core.errors import PwmpError


def pack(obj) -> bytes:
    return msgpack.packb(obj, use_bin_type=True)


def test_single_state_with_optional_fields():
    b = decode_joint_states(pack({"t": 1.5, "q": [0.1, 0.2, 0.3], "qd": [1, 2, 3],
                                  "seq": 7, "extra": "ignored"}), 3)
    assert b.t.shape == (1,) and b.t[0] == 1.5
    np.testing.assert_array_equal(b.q, [[0.1, 0.2, 0.3]])
    np.testing.assert_array_equal(b.qd, [[1.0, 2.0, 3.0]])
    assert b.seq.tolist() == [7]


def test_state_without_optionals_and_int_time():
    b = decode_joint_states(pack({"t": 2, "q": [1, 2]}))
    assert b.qd is None and b.seq is None
    assert b.t.dtype == np.float64 and b.q.shape == (1, 2)


def test_batch_of_states_torques_and_samples():
    t = [0.0, 0.001, 0.002]
    q = [[0.0, 1.0], [0.1, 1.1], [0.2, 1.2]]
    s = decode_joint_states(pack({"t": t, "q": q, "seq": [10, 11, 12]}), 2)
    assert s.q.shape == (3, 2) and s.seq.tolist() == [10, 11, 12]
    tau = decode_joint_torques(pack({"t": t, "tau": q}), 2)
    assert tau.tau.shape == (3, 2) and tau.seq is None
    js = decode_joint_samples(pack({"t": t, "q": q, "tau": q, "qd": q}), 2)
    assert js.tau.shape == js.q.shape == js.qd.shape == (3, 2)


def test_json_input_is_accepted_when_encoding_says_so():
    payload = json.dumps({"t": 1.0, "tau": [1.0, 2.0]}).encode()
    assert decode_joint_torques(payload, 2, encoding=JSON).tau.shape == (1, 2)


def test_wire_error_is_a_pwmp_error_with_reason():
    with pytest.raises(PwmpError) as info:
        decode_joint_states(b"\xc1")
    assert isinstance(info.value, WireError)
    assert info.value.reason is Reason.MALFORMED
    assert "malformed" in str(info.value)


NAN = float("nan")

REJECTIONS = [
    (Reason.MALFORMED, b"\xc1"),                       # reserved msgpack byte
    (Reason.MALFORMED, b"\x82\xa1t"),                  # truncated map
    (Reason.MALFORMED, pack({"t": 1.0, "q": [1.0]}) + b"\x00"),  # trailing bytes
    (Reason.NOT_A_MAP, pack([1.0, [1.0]])),
    (Reason.NOT_A_MAP, pack(3)),
    (Reason.MISSING_FIELD, pack({"q": [1.0]})),
    (Reason.MISSING_FIELD, pack({"t": 1.0})),
    (Reason.WRONG_TYPE, pack({"t": "now", "q": [1.0]})),
    (Reason.WRONG_TYPE, pack({"t": True, "q": [1.0]})),
    (Reason.WRONG_TYPE, pack({"t": 1.0, "q": 1.0})),
    (Reason.WRONG_TYPE, pack({"t": 1.0, "q": [1.0, "2"]})),
    (Reason.WRONG_TYPE, pack({"t": 1.0, "q": [1.0, True]})),
    (Reason.WRONG_TYPE, pack({"t": 1.0, "q": [1.0, None]})),
    (Reason.WRONG_TYPE, pack({"t": 1.0, "q": [1.0, 2.0], "seq": 1.5})),
    (Reason.WRONG_TYPE, pack({"t": [1.0, 2.0], "q": [[1.0, 2.0], 3.0]})),
    (Reason.WRONG_TYPE, pack({"t": [1.0, 2.0], "q": [[1.0, 2.0]] * 2, "seq": 3})),
    (Reason.WRONG_AXIS_COUNT, pack({"t": 1.0, "q": [1.0]})),
    (Reason.WRONG_AXIS_COUNT, pack({"t": 1.0, "q": [1.0, 2.0], "qd": [1.0]})),
    (Reason.WRONG_AXIS_COUNT, pack({"t": 1.0, "q": []})),
    (Reason.NON_FINITE, pack({"t": NAN, "q": [1.0, 2.0]})),
    (Reason.NON_FINITE, pack({"t": 1.0, "q": [1.0, math.inf]})),
    (Reason.NON_FINITE, pack({"t": 1.0, "q": [1.0, 2.0], "qd": [NAN, 0.0]})),
    (Reason.BATCH_LENGTH_MISMATCH, pack({"t": [1.0, 2.0], "q": [[1.0, 2.0]]})),
    (Reason.BATCH_LENGTH_MISMATCH, pack({"t": [], "q": []})),
    (Reason.BATCH_LENGTH_MISMATCH,
     pack({"t": [1.0, 2.0], "q": [[1.0, 2.0]] * 2, "seq": [1]})),
    (Reason.TIME_BACKWARDS, pack({"t": [2.0, 1.0], "q": [[1.0, 2.0]] * 2})),
    (Reason.TIME_BACKWARDS,
     pack({"t": [1.0, 2.0], "q": [[1.0, 2.0]] * 2, "seq": [5, 4]})),
    (Reason.DUPLICATE, pack({"t": [1.0, 1.0], "q": [[1.0, 2.0]] * 2})),
    (Reason.DUPLICATE, pack({"t": [1.0, 2.0], "q": [[1.0, 2.0]] * 2, "seq": [4, 4]})),
]


@pytest.mark.parametrize(("reason", "payload"), REJECTIONS)
def test_every_rejection_reason(reason, payload):
    with pytest.raises(WireError) as info:
        decode_joint_states(payload, 2)
    assert info.value.reason is reason, info.value


def test_every_reason_is_exercised():
    assert {r for r, _ in REJECTIONS} | {Reason.TOO_LARGE} == set(Reason)


def test_size_limits():
    limits = Limits(max_payload_bytes=64, max_batch=3, max_axes=4)
    with pytest.raises(WireError) as info:
        decode_joint_states(b"\x80" * 65, limits=limits)
    assert info.value.reason is Reason.TOO_LARGE and "65 bytes" in info.value.detail
    with pytest.raises(WireError) as info:
        decode_joint_states(pack({"t": [0.0, 1.0, 2.0, 3.0], "q": [[1.0]] * 4}),
                            limits=limits)
    assert info.value.reason is Reason.TOO_LARGE
    with pytest.raises(WireError) as info:
        decode_joint_states(pack({"t": 0.0, "q": [1.0] * 5}), limits=limits)
    assert info.value.reason is Reason.TOO_LARGE


def test_ragged_batch_without_expected_axes():
    with pytest.raises(WireError) as info:
        decode_joint_torques(pack({"t": [0.0, 1.0], "tau": [[1.0, 2.0], [1.0]]}))
    assert info.value.reason is Reason.WRONG_AXIS_COUNT


def test_torque_with_nan_in_batch():
    with pytest.raises(WireError) as info:
        decode_joint_torques(pack({"t": [0.0, 1.0], "tau": [[1.0], [NAN]]}), 1)
    assert info.value.reason is Reason.NON_FINITE


def test_json_nan_and_malformed_json():
    with pytest.raises(WireError) as info:
        decode_joint_states(b'{"t": NaN, "q": [1.0]}', encoding=JSON)
    assert info.value.reason is Reason.NON_FINITE
    with pytest.raises(WireError) as info:
        decode_joint_states(b'{"t": 1.0,', encoding=JSON)
    assert info.value.reason is Reason.MALFORMED


# --------------------------------------------------------------------------- encode


@pytest.mark.parametrize("fmt", ["msgpack", "json"])
def test_encode_round_trip_with_numpy_and_non_finite(fmt):
    msg = wire.residual_message(np.float64(1.25), np.array([1.0, np.nan]),
                                np.array([2.0, 3.0], dtype=np.float32),
                                np.array([0.5, np.inf]))
    out = wire.decode_output(wire.encode(msg, fmt), wire.FORMATS[fmt])
    assert out == {"v": 1, "t": 1.25, "M": [1.0, None], "eta": [2.0, 3.0],
                   "ratio": [0.5, None]}


def test_alarm_and_localisation_messages_carry_version():
    a = wire.alarm_message(np.int64(2), {"state": "alarm", "t": 3.0})
    assert a == {"state": "alarm", "t": 3.0, "v": 1, "axis": 2}
    loc = wire.localisation_message({"t": 1.0, "faulty_axis": 1, "active": [1],
                                     "ranking": [{"axis": 1, "ratio": 2.0}]})
    assert loc["v"] == 1 and loc["faulty_axis"] == 1
    assert wire.localisation_message({})["active"] == []
    pairs = wire.localisation_message({"ranking": [[2, 3.0], (1, 0.5)]})["ranking"]
    assert pairs == [{"axis": 2, "ratio": 3.0}, {"axis": 1, "ratio": 0.5}]
    assert wire.axis_key("robots", "r1", 3) == "robots/r1/alarms/axis3"


def test_encode_unknown_format():
    with pytest.raises(ValueError, match="unknown wire format"):
        wire.encode({}, "xml")


def test_wire_module_needs_only_numpy_and_msgpack():
    import ast
    import inspect

    tree = ast.parse(inspect.getsource(wire))
    imported = {n.names[0].name.split(".")[0] for n in ast.walk(tree)
                if isinstance(n, ast.Import)}
    imported |= {n.module.split(".")[0] for n in ast.walk(tree)
                 if isinstance(n, ast.ImportFrom) and n.module}
    assert imported <= {"__future__", "json", "math", "dataclasses", "enum",
                        "itertools", "typing", "msgpack", "numpy", "pwmp"}
