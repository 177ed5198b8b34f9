"""Wire schema 1: decode, validate and encode the agent's bus payloads.

Pure functions of bytes and plain data: no zenoh, no clock. ``docs/wire.md`` is the
human-readable contract; this module is its one executable definition.

Input messages (``<prefix>/<robot>/joint_states``, ``joint_torques``, ``joint_samples``)
are msgpack maps (or JSON objects, when the sample's encoding says so), either one
sample (``"t"`` a number) or a batch (``"t"`` a list). Anything that does not fit raises
:class:`WireError` carrying one :class:`Reason`; the caller counts the reason and drops
the message. Unknown fields are ignored, so producers may add their own.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from enum import Enum
from itertools import chain
from typing import Any

import msgpack
import numpy as np

from pwmp.models.core.errors import PwmpError
from pwmp.models.core.plaindata import plain

WIRE_SCHEMA = 1
"""Version written as ``"v"`` into every payload the agent publishes."""

MSGPACK = "application/msgpack"
JSON = "application/json"
FORMATS = {"msgpack": MSGPACK, "json": JSON}


class Reason(str, Enum):
    """Why an input message was rejected; the value is the counter name on the wire."""

    MALFORMED = "malformed"
    NOT_A_MAP = "not_a_map"
    MISSING_FIELD = "missing_field"
    WRONG_TYPE = "wrong_type"
    WRONG_AXIS_COUNT = "wrong_axis_count"
    NON_FINITE = "non_finite"
    BATCH_LENGTH_MISMATCH = "batch_length_mismatch"
    TIME_BACKWARDS = "time_backwards"
    DUPLICATE = "duplicate"
    TOO_LARGE = "too_large"


class WireError(PwmpError):
    """A payload that does not follow wire schema 1.

    Attributes
    ----------
    reason : Reason
        The rejection class, used as the counter key.
    detail : str
        What exactly was wrong (field name, index, value).
    """

    def __init__(self, reason: Reason, detail: str):
        self.reason, self.detail = Reason(reason), detail
        super().__init__(f"rejected payload ({self.reason.value}): {detail}")


@dataclass(frozen=True)
class Limits:
    """Size limits applied before and during decoding.

    ``max_payload_bytes`` is checked on the raw bytes, ``max_batch`` on the number of
    samples in one message, ``max_axes`` on the vector length.
    """

    max_payload_bytes: int = 1 << 20
    max_batch: int = 10_000
    max_axes: int = 64


DEFAULT_LIMITS = Limits()


@dataclass(frozen=True)
class StateBatch:
    """Decoded ``joint_states``: ``t`` (k,), ``q`` (k, N), ``qd`` (k, N) or None,
    ``seq`` (k,) int64 or None."""

    t: np.ndarray
    q: np.ndarray
    qd: np.ndarray | None = None
    seq: np.ndarray | None = None
    segment: np.ndarray | None = None


@dataclass(frozen=True)
class TorqueBatch:
    """Decoded ``joint_torques``: ``t`` (k,), ``tau`` (k, N), ``seq`` (k,) or None,
    ``segment`` (k,) int64 or None."""

    t: np.ndarray
    tau: np.ndarray
    seq: np.ndarray | None = None
    segment: np.ndarray | None = None


@dataclass(frozen=True)
class SampleBatch:
    """Decoded ``joint_samples`` (states and torques in one map)."""

    t: np.ndarray
    q: np.ndarray
    tau: np.ndarray
    qd: np.ndarray | None = None
    seq: np.ndarray | None = None
    segment: np.ndarray | None = None


# --------------------------------------------------------------------------- decode


def _unpack(payload: bytes, encoding: str, limits: Limits) -> dict:
    if len(payload) > limits.max_payload_bytes:
        raise WireError(Reason.TOO_LARGE,
                        f"{len(payload)} bytes > {limits.max_payload_bytes}")
    try:
        if encoding == JSON:
            obj = json.loads(payload)
        else:
            # the byte limit above already bounds memory; lengths are checked below
            obj = msgpack.unpackb(payload, raw=False, strict_map_key=False)
    except (ValueError, msgpack.ExtraData, msgpack.FormatError,
            msgpack.StackError, UnicodeDecodeError, TypeError, RecursionError) as exc:
        # json.JSONDecodeError and msgpack's length-limit errors are ValueErrors;
        # JSON nested deeper than the interpreter's stack raises RecursionError
        # (msgpack's C unpacker has its own depth limit: StackError)
        raise WireError(Reason.MALFORMED,
                        f"cannot decode {encoding}: {type(exc).__name__}: {exc}") from None
    if not isinstance(obj, dict):
        raise WireError(Reason.NOT_A_MAP, f"top level is {type(obj).__name__}")
    return obj


_NUMBER_TYPES = frozenset((float, int))   # bool is a distinct type: refused


def _is_number(x: Any) -> bool:
    return type(x) is float or type(x) is int


def _times(value: Any, limits: Limits) -> tuple[np.ndarray, bool]:
    """Return (t (k,), is_batch)."""
    if _is_number(value):
        t = np.array([float(value)])
        batch = False
    elif isinstance(value, list):
        if not value:
            raise WireError(Reason.BATCH_LENGTH_MISMATCH, "empty batch")
        if len(value) > limits.max_batch:
            raise WireError(Reason.TOO_LARGE,
                            f"batch of {len(value)} > {limits.max_batch}")
        if not set(map(type, value)) <= _NUMBER_TYPES:
            raise WireError(Reason.WRONG_TYPE, "'t' must hold numbers")
        t = np.array(value, dtype=np.float64)
        batch = True
    else:
        raise WireError(Reason.WRONG_TYPE,
                        f"'t' is {type(value).__name__}, expected number or list")
    if not np.all(np.isfinite(t)):
        raise WireError(Reason.NON_FINITE, "'t' holds NaN or inf")
    _check_increasing(t, "t")
    return t, batch


def _check_increasing(x: np.ndarray, name: str) -> None:
    if x.shape[0] < 2:
        return
    d = np.diff(x)
    if (d > 0).all():           # the common case: one test
        return
    if np.any(d < 0):
        i = int(np.argmax(d < 0)) + 1
        raise WireError(Reason.TIME_BACKWARDS,
                        f"{name!r}[{i}] = {x[i]} < {name!r}[{i - 1}] = {x[i - 1]}")
    if np.any(d == 0):
        i = int(np.argmax(d == 0)) + 1
        raise WireError(Reason.DUPLICATE, f"{name!r}[{i}] repeats {x[i]}")


def _vector(value: Any, name: str, n_axes: int | None, limits: Limits) -> np.ndarray:
    if not isinstance(value, list):
        raise WireError(Reason.WRONG_TYPE,
                        f"{name!r} is {type(value).__name__}, expected list")
    if len(value) > limits.max_axes:
        raise WireError(Reason.TOO_LARGE,
                        f"{name!r} has {len(value)} axes > {limits.max_axes}")
    if not set(map(type, value)) <= _NUMBER_TYPES:
        raise WireError(Reason.WRONG_TYPE, f"{name!r} must hold numbers")
    if n_axes is not None and len(value) != n_axes:
        raise WireError(Reason.WRONG_AXIS_COUNT,
                        f"{name!r} has {len(value)} axes, expected {n_axes}")
    if not value:
        raise WireError(Reason.WRONG_AXIS_COUNT, f"{name!r} is empty")
    return np.array(value, dtype=np.float64)


def _fast_matrix(value: Any, k: int, n_axes: int | None,
                 limits: Limits) -> np.ndarray | None:
    """The common case of a batch in one pass over the element types (in C): k lists
    of plain numbers, all of the expected length, finite. None when anything is off;
    the element-by-element path then names the violation."""
    if not isinstance(value, list) or len(value) != k \
            or set(map(type, value)) != {list}:
        return None
    types: set = set()
    for row in value:
        types.update(map(type, row))
    if not types <= _NUMBER_TYPES:
        return None
    try:
        arr = np.array(value, dtype=np.float64)
    except (ValueError, OverflowError):      # ragged rows, ints beyond float
        return None
    if arr.ndim != 2 or not 0 < arr.shape[1] <= limits.max_axes \
            or (n_axes is not None and arr.shape[1] != n_axes) \
            or not np.isfinite(arr).all():
        return None
    return arr


def _matrix(obj: dict, name: str, k: int, batch: bool, n_axes: int | None,
            limits: Limits) -> np.ndarray:
    value = obj[name]
    if batch:
        fast = _fast_matrix(value, k, n_axes, limits)
        if fast is not None:
            return fast
    if not batch:
        out = _vector(value, name, n_axes, limits)[None, :]
    else:
        if not isinstance(value, list):
            raise WireError(Reason.WRONG_TYPE,
                            f"{name!r} is {type(value).__name__}, expected list of lists")
        if len(value) != k:
            raise WireError(Reason.BATCH_LENGTH_MISMATCH,
                            f"{name!r} has {len(value)} rows, 't' has {k}")
        rows = [_vector(row, f"{name}[{i}]", n_axes, limits)
                for i, row in enumerate(value)]
        width = rows[0].shape[0]
        for i, row in enumerate(rows):
            if row.shape[0] != width:
                raise WireError(Reason.WRONG_AXIS_COUNT,
                                f"{name}[{i}] has {row.shape[0]} axes, row 0 has {width}")
        out = np.stack(rows)
    if not np.all(np.isfinite(out)):
        raise WireError(Reason.NON_FINITE, f"{name!r} holds NaN or inf")
    return out


def _ints(obj: dict, name: str, k: int, batch: bool) -> np.ndarray | None:
    """Optional integer field (``seq``, ``segment``): one int, or k ints in a batch."""
    if name not in obj or obj[name] is None:
        return None
    value = obj[name]
    if not batch:
        value = [value]
    elif not isinstance(value, list):
        raise WireError(Reason.WRONG_TYPE, f"{name!r} of a batch must be a list")
    if not set(map(type, value)) <= {int}:
        raise WireError(Reason.WRONG_TYPE, f"{name!r} must hold integers")
    if len(value) != k:
        raise WireError(Reason.BATCH_LENGTH_MISMATCH,
                        f"{name!r} has {len(value)} entries, 't' has {k}")
    try:
        return np.array(value, dtype=np.int64)
    except OverflowError:
        raise WireError(Reason.WRONG_TYPE, f"{name!r} does not fit in int64") from None


def _seq(obj: dict, k: int, batch: bool) -> np.ndarray | None:
    seq = _ints(obj, "seq", k, batch)
    if seq is not None:
        _check_increasing(seq, "seq")
    return seq


def _segment(obj: dict, k: int, batch: bool) -> np.ndarray | None:
    """``segment``: the producer's discontinuity counter; it may only stay or grow."""
    seg = _ints(obj, "segment", k, batch)
    if seg is not None and seg.shape[0] > 1 and np.any(np.diff(seg) < 0):
        raise WireError(Reason.TIME_BACKWARDS, "'segment' decreases inside the batch")
    return seg


def _require(obj: dict, *names: str) -> None:
    for name in names:
        if name not in obj:
            raise WireError(Reason.MISSING_FIELD, f"no {name!r} field")


_INT64 = (-(1 << 63), 1 << 63)


def _single(obj: dict, fields: tuple[str, ...], n_axes: int | None,
            limits: Limits) -> tuple[np.ndarray, dict, dict] | None:
    """Fast path of :func:`_decode_map` for the common single-sample message: what it
    returns when the message is valid, in a fraction of its time
    (``benchmarks/fast_path_benchmark.py``; ``tests/test_fast_paths.py`` holds the two
    equal). None on anything unusual: the definition then names the violation."""
    t = obj.get("t")
    if type(t) is not float and type(t) is not int:
        return None
    try:
        if not math.isfinite(t):
            return None
        names = fields + ("qd",) if "q" in fields and obj.get("qd") is not None \
            else fields
        arrays = {}
        for name in names:
            value = obj.get(name)
            if type(value) is not list or not value or len(value) > limits.max_axes \
                    or (n_axes is not None and len(value) != n_axes) \
                    or not set(map(type, value)) <= _NUMBER_TYPES \
                    or not all(map(math.isfinite, value)):
                return None
            n_axes = len(value)
            arrays[name] = np.array([value], dtype=np.float64)
        ints = {}
        for name in ("seq", "segment"):
            v = obj.get(name)
            if v is not None and not (type(v) is int and _INT64[0] <= v < _INT64[1]):
                return None
            ints[name] = None if v is None else np.array([v], dtype=np.int64)
    except (OverflowError, ValueError, TypeError):     # ints beyond float
        return None
    return np.array([float(t)]), arrays, ints


def _decode(payload: bytes, fields: tuple[str, ...], n_axes: int | None,
            encoding: str, limits: Limits) -> tuple[np.ndarray, dict, dict]:
    obj = _unpack(payload, encoding, limits)
    if "t" in obj and not isinstance(obj["t"], list):
        fast = _single(obj, fields, n_axes, limits)
        if fast is not None:
            return fast
    return _decode_map(obj, fields, n_axes, limits)


def _decode_map(obj: dict, fields: tuple[str, ...], n_axes: int | None,
                limits: Limits) -> tuple[np.ndarray, dict, dict]:
    """The definition of schema 1 on an unpacked map: ``(t, {field: (k, N)},
    {"seq", "segment"})`` or the :class:`WireError` of the first violation."""
    _require(obj, "t", *fields)
    try:
        t, batch = _times(obj["t"], limits)
        arrays = {}
        for name in fields:
            arrays[name] = _matrix(obj, name, t.shape[0], batch, n_axes, limits)
            n_axes = arrays[name].shape[1]
        if "q" in fields and obj.get("qd") is not None:
            arrays["qd"] = _matrix(obj, "qd", t.shape[0], batch, n_axes, limits)
    except OverflowError as exc:         # an integer no float holds (JSON has no bound)
        raise WireError(Reason.WRONG_TYPE, f"number out of range: {exc}") from None
    k = t.shape[0]
    return t, arrays, {"seq": _seq(obj, k, batch), "segment": _segment(obj, k, batch)}


def decode_joint_states(payload: bytes, n_axes: int | None = None, *,
                        encoding: str = MSGPACK,
                        limits: Limits = DEFAULT_LIMITS) -> StateBatch:
    """Decode a ``joint_states`` message: ``{"t", "q", ["qd"], ["seq"]}``.

    Parameters
    ----------
    payload : bytes
        The raw sample payload.
    n_axes : int, optional
        Expected vector length N (the model's); ``None`` accepts any consistent N.
    encoding : str
        ``application/msgpack`` (default) or ``application/json``.

    Raises
    ------
    WireError
        With the :class:`Reason` of the first violation found.
    """
    t, arrays, ints = _decode(payload, ("q",), n_axes, encoding, limits)
    return StateBatch(t=t, q=arrays["q"], qd=arrays.get("qd"), **ints)


def decode_joint_torques(payload: bytes, n_axes: int | None = None, *,
                         encoding: str = MSGPACK,
                         limits: Limits = DEFAULT_LIMITS) -> TorqueBatch:
    """Decode a ``joint_torques`` message: ``{"t", "tau", ["seq"]}``."""
    t, arrays, ints = _decode(payload, ("tau",), n_axes, encoding, limits)
    return TorqueBatch(t=t, tau=arrays["tau"], **ints)


def decode_joint_samples(payload: bytes, n_axes: int | None = None, *,
                         encoding: str = MSGPACK,
                         limits: Limits = DEFAULT_LIMITS) -> SampleBatch:
    """Decode a ``joint_samples`` message: ``{"t", "q", "tau", ["qd"], ["seq"]}``."""
    t, arrays, ints = _decode(payload, ("q", "tau"), n_axes, encoding, limits)
    return SampleBatch(t=t, q=arrays["q"], tau=arrays["tau"], qd=arrays.get("qd"),
                       **ints)


_RUN_FIELDS = {"state": ("q",), "torque": ("tau",), "sample": ("q", "tau")}


def decode_single_run(kind: str, payloads: list[bytes], n_axes: int | None, *,
                      limits: Limits = DEFAULT_LIMITS
                      ) -> StateBatch | TorqueBatch | SampleBatch | None:
    """Many msgpack single-sample messages of one ``kind`` (``"state"``,
    ``"torque"``, ``"sample"``) as one batch, row i from ``payloads[i]``.

    For a busy agent that works a backlog off: the rows are what
    :func:`decode_joint_states` (…) returns for each message, stacked. None when
    any message is not the plain valid single-sample case or the messages disagree
    on carrying ``qd``, ``seq`` or ``segment``: the caller then decodes them one by
    one, which names and counts every violation. The rows are *not* checked to
    increase (that is the join's business, message by message).
    """
    fields = _RUN_FIELDS[kind]
    names = None                           # fields carried: the first message's
    max_bytes, max_axes = limits.max_payload_bytes, limits.max_axes
    unpack, number = msgpack.unpackb, _NUMBER_TYPES
    ts: list = []
    cols: dict[str, list] = {}
    ints: dict[str, list | None] = {}
    for payload in payloads:
        if len(payload) > max_bytes:
            return None
        try:
            obj = unpack(payload, raw=False, strict_map_key=False)
        except Exception:                  # malformed: named by the general path
            return None
        if type(obj) is not dict:
            return None
        t = obj.get("t")
        if type(t) is not float and type(t) is not int:
            return None
        if names is None:
            names = fields + ("qd",) if "q" in fields and obj.get("qd") is not None \
                else fields
            cols = {name: [] for name in names}
            ints = {name: None if obj.get(name) is None else []
                    for name in ("seq", "segment")}
        elif ("qd" in names) != ("q" in fields and obj.get("qd") is not None):
            return None                    # qd on some messages only
        ts.append(t)
        for name in names:
            value = obj.get(name)
            if type(value) is not list or not value or len(value) > max_axes \
                    or (n_axes is not None and len(value) != n_axes):
                return None
            n_axes = len(value)
            cols[name].append(value)
        for name, col in ints.items():
            v = obj.get(name)
            if (v is None) != (col is None) or (v is not None and type(v) is not int):
                return None
            if col is not None:
                col.append(v)
    if not ts:
        return None
    # the element checks of the single decode, over the whole run at once
    if not set(map(type, ts)) <= number or not all(
            set(map(type, chain.from_iterable(col))) <= number for col in cols.values()):
        return None
    try:
        t = np.array(ts, dtype=np.float64)
        arrays = {name: np.array(col, dtype=np.float64) for name, col in cols.items()}
        extra = {name: None if col is None else np.array(col, dtype=np.int64)
                 for name, col in ints.items()}
    except (OverflowError, ValueError):    # ints beyond float or int64
        return None
    if not np.isfinite(t).all() or not all(np.isfinite(a).all() for a in arrays.values()):
        return None
    if kind == "state":
        return StateBatch(t=t, q=arrays["q"], qd=arrays.get("qd"), **extra)
    if kind == "torque":
        return TorqueBatch(t=t, tau=arrays["tau"], **extra)
    return SampleBatch(t=t, q=arrays["q"], tau=arrays["tau"], qd=arrays.get("qd"),
                       **extra)


# --------------------------------------------------------------------------- encode


def command_axes(value: str | None, n_axes: int) -> list[int]:
    """The ``axis`` parameter of an operator command, required: ``S`` (1..N),
    ``S,T,…``, or ``all``. Raises ValueError naming what is wrong."""
    if value is None or not value.strip():
        raise ValueError("an axis is required: axis=S, axis=S,T,… or axis=all")
    if value.strip() == "all":
        return list(range(1, n_axes + 1))
    axes = []
    for part in value.split(","):
        part = part.strip()
        if not part.isdigit() or not 1 <= int(part) <= n_axes:
            raise ValueError(f"axis {part!r} is not one of 1..{n_axes} (or 'all')")
        axes.append(int(part))
    return sorted(set(axes))


def command_reply(command: str, by: str, changed: list[int], axes: list[dict]) -> dict:
    """The reply to ``agent/ack`` / ``agent/reset``: the axes whose state changed and
    every axis' current state (as on the alarm keys)."""
    return {"v": WIRE_SCHEMA, "type": "command", "command": command, "by": by,
            "changed": changed, "axes": axes}


def command_error(command: str, error: str) -> dict:
    """The error reply of a refused operator command."""
    return {"v": WIRE_SCHEMA, "type": "command_error", "command": command,
            "error": error}


def encode(obj: dict, fmt: str = "msgpack") -> bytes:
    """Serialise ``obj`` (made :func:`pwmp.models.core.plaindata.plain`) as msgpack or
    JSON (``fmt``)."""
    data = plain(obj)
    if fmt == "json":
        return json.dumps(data, separators=(",", ":"), allow_nan=False).encode()
    if fmt == "msgpack":
        return msgpack.packb(data, use_bin_type=True)
    raise ValueError(f"unknown wire format {fmt!r}; expected one of {sorted(FORMATS)}")


def decode_output(payload: bytes, encoding: str = MSGPACK) -> dict:
    """Decode a payload the agent published (for clients and tests)."""
    if encoding == JSON:
        return json.loads(payload)
    return msgpack.unpackb(payload, raw=False, strict_map_key=False)


def alarm_message(axis: int, body: dict) -> dict:
    """``<prefix>/<robot>/alarms/axis<S>`` payload: the event or state dict plus
    ``"v"`` and ``"axis"``."""
    return {**body, "v": WIRE_SCHEMA, "axis": int(axis)}


def localisation_message(body: dict) -> dict:
    """``<prefix>/<robot>/localisation`` payload: ``t``, ``faulty_axis``, ``active``,
    ``ranking``, ``several`` as given by the pipeline, plus ``"v"``."""
    msg = {"t": None, "faulty_axis": None, "active": [], "ranking": [], "several": False}
    msg.update(body)
    msg["ranking"] = [_rank(r) for r in msg["ranking"]]
    msg["v"] = WIRE_SCHEMA
    return msg


def _rank(entry: Any) -> dict:
    """Ranking entries go out as ``{"axis", "ratio"}`` whatever shape they came in."""
    if isinstance(entry, dict):
        return {"axis": entry["axis"], "ratio": entry["ratio"]}
    axis, ratio = entry
    return {"axis": axis, "ratio": ratio}


def residual_message(t: Any, M: np.ndarray, eta: np.ndarray,
                     ratio: np.ndarray) -> dict:
    """``<prefix>/<robot>/residuals`` payload: per-axis M, η and M/η.

    ``t`` a float and ``M``, ``ratio`` (N,) for the rate-limited telemetry (latest
    values); ``t`` (k,) and ``M``, ``ratio`` (k, N) for the full-rate batch form
    (``detector.full_rate_residuals``).
    """
    t = float(t) if np.ndim(t) == 0 else np.asarray(t, dtype=float)
    return {"v": WIRE_SCHEMA, "t": t, "M": M, "eta": eta, "ratio": ratio}


def axis_key(prefix: str, robot: str, axis: int) -> str:
    """The alarm key of one axis, e.g. ``robots/r1/alarms/axis1``."""
    return f"{prefix}/{robot}/alarms/axis{int(axis)}"


def domain_key(prefix: str, robot: str, axis: int) -> str:
    """The not monitored key of one axis, e.g. ``robots/r1/domain/axis1``."""
    return f"{prefix}/{robot}/domain/axis{int(axis)}"


def domain_message(axis: int, body: dict) -> dict:
    """``<prefix>/<robot>/domain/axis<S>`` payload: the axis left (``"kind":
    "not_monitored"``) or re-entered (``"monitored"``) its training domain
    (:class:`pwmp.models.core.domain.DomainEvent`), plus ``"v"`` and ``"axis"``."""
    return {**body, "v": WIRE_SCHEMA, "axis": int(axis)}
