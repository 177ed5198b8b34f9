"""plain / state_dict: the one conversion to msgpack- and JSON-safe values."""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from enum import Enum, IntEnum

import msgpack
import numpy as np
import pytest

from pwmp.agent import state as state_file
from pwmp.agent import wire
from pwmp.models.core.alarms import AxisAlarmState, Condition, Severity
from pwmp.models.core.plaindata import plain, state_dict


class _Colour(Enum):
    RED = "red"


class _Level(IntEnum):
    HIGH = 3


@dataclass(frozen=True)
class _Point:
    x: float
    tags: tuple


@dataclass(frozen=True)
class _Described:
    x: float

    def to_dict(self):
        return {"described": self.x}


def _kinds(obj):
    """The set of Python types in a plain value, recursively."""
    if isinstance(obj, dict):
        assert all(type(k) is str for k in obj)
        return {dict}.union(*(_kinds(v) for v in obj.values()))
    if isinstance(obj, list):
        return {list}.union(*(_kinds(v) for v in obj))
    return {type(obj)}


def test_numpy_enums_dataclasses_and_tuples_become_plain_types():
    value = {1: np.float32(0.5), "a": np.arange(3, dtype=np.int16),
             "b": (np.bool_(True), np.int64(7), _Colour.RED, _Level.HIGH),
             "p": _Point(np.float64(2.0), (1, "x")), "d": _Described(4.0),
             "m": np.array([[1.5, np.nan], [np.inf, -np.inf]]), "s": np.str_("z"),
             "n": None}
    out = plain(value)
    assert out == {"1": 0.5, "a": [0, 1, 2], "b": [True, 7, "red", 3],
                   "p": {"x": 2.0, "tags": [1, "x"]}, "d": {"described": 4.0},
                   "m": [[1.5, None], [None, None]], "s": "z", "n": None}
    assert _kinds(out) <= {dict, list, bool, int, float, str, type(None)}
    assert type(out["b"][0]) is bool and type(out["b"][3]) is int
    json.dumps(out, allow_nan=False)         # valid JSON: no NaN or inf left
    assert msgpack.unpackb(msgpack.packb(out)) == out


def test_keep_nonfinite_keeps_nan_and_inf_for_msgpack():
    out = plain({"v": np.array([np.nan, np.inf, -1.0]), "f": float("-inf")},
                keep_nonfinite=True)
    assert math.isnan(out["v"][0]) and out["v"][1:] == [math.inf, -1.0]
    assert out["f"] == -math.inf and type(out["v"][2]) is float


def test_unknown_objects_and_classes_pass_through():
    thing = object()
    assert plain(thing) is thing
    assert plain(_Described) is _Described          # a class, not an instance


def test_wire_encode_is_plain_in_both_formats():
    msg = {"t": np.float64(1.0), "M": np.array([np.nan, 2.0]), "kind": _Colour.RED}
    want = {"t": 1.0, "M": [None, 2.0], "kind": "red"}
    assert wire.plain is plain
    assert json.loads(wire.encode(msg, "json")) == want
    assert wire.decode_output(wire.encode(msg)) == want


def test_state_dict_of_an_alarm_state_and_its_precedence():
    s = AxisAlarmState(condition=Condition.ACTIVE, acked=False, severity=Severity.HIGH,
                       active_since=np.float64(1.5), peak_ratio=float("inf"))
    assert state_dict(s) == {"condition": "active", "acked": False, "latched": False,
                             "severity": 3, "since": None, "active_since": 1.5,
                             "peak_ratio": None}
    assert list(state_dict(s)) == [f for f in AxisAlarmState.__dataclass_fields__]
    # an object's own to_dict wins over its dataclass fields; a plain value is wrapped
    assert state_dict(_Described(1.0)) == {"described": 1.0}
    assert state_dict("normal") == {"state": "normal"}
    assert state_dict(_Colour.RED) == {"state": str(_Colour.RED)}


class _Pipeline:
    def __init__(self, states):
        self.states = states


def test_capture_states_is_state_dict_of_each_axis():
    states = (AxisAlarmState(), AxisAlarmState(condition=Condition.UNMONITORED),
              _Described(2.0))
    assert state_file.capture_states(_Pipeline(states)) == [state_dict(s)
                                                             for s in states]


@pytest.mark.parametrize("value", [np.float64(np.nan), np.float16(np.inf), -math.inf])
def test_every_nonfinite_float_becomes_none(value):
    assert plain(value) is None and plain([value]) == [None]
