"""Property-based tests of the loaders: recordings (CSV), model files, the MCAP reader
of ``pwmp replay`` and the agent's alarm-state file.

Property: a damaged input (truncated, bit-flipped, garbage, other schema) either loads
or raises the documented error — :class:`RecordingError`, :class:`ModelFileError`,
:class:`ReplayError`, :class:`StateFileError` — carrying a reason; nothing else, and
nothing hangs (hypothesis ``deadline``).
"""

from __future__ import annotations

import gzip
import json
import tempfile
from pathlib import Path

import msgpack
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from pwmp.agent import state as state_file
from pwmp.agent.replay import ReplayError, mcap_messages
from pwmp.models.core.errors import ModelFileError, RecordingError
from pwmp.models.core.modelfile import dumps, loads
from pwmp.models.core.recording import load_recording

SETTINGS = settings(max_examples=60, deadline=2000,
                    suppress_health_check=[HealthCheck.too_slow,
                                           HealthCheck.function_scoped_fixture])
TMP = Path(tempfile.mkdtemp(prefix="pwmp-hyp-"))


@st.composite
def damaged(draw, data: bytes):
    """``data`` truncated, bit-flipped, overwritten or extended with junk."""
    kind = draw(st.sampled_from(["truncate", "flip", "overwrite", "junk", "mix"]))
    b = bytearray(data)
    if kind in ("truncate", "mix"):
        b = b[: draw(st.integers(0, len(b)))]
    if kind in ("flip", "mix") and b:
        for _ in range(draw(st.integers(1, 8))):
            i = draw(st.integers(0, len(b) - 1))
            b[i] ^= 1 << draw(st.integers(0, 7))
    if kind == "overwrite" and b:
        i = draw(st.integers(0, len(b) - 1))
        junk = draw(st.binary(min_size=1, max_size=16))
        b[i:i + len(junk)] = junk
    if kind == "junk":
        b += draw(st.binary(min_size=1, max_size=64))
    return bytes(b)


# --------------------------------------------------------------------------- recording

CSV = ("trajectory,t,q1,q2,tau1,tau2\n"
       + "".join(f"{i // 20},{(i % 20) * 0.004:.3f},{i * 0.01:.3f},{-i * 0.02:.3f},"
                 f"{(i % 7) * 0.5:.2f},{1.5:.2f}\n" for i in range(60)))


def _load_csv(data: bytes, suffix: str):
    path = TMP / f"rec{suffix}"
    path.write_bytes(data)
    try:
        rec = load_recording(path)
    except RecordingError as err:
        assert err.reason
        return None
    assert rec.q.shape == rec.tau.shape and rec.q.shape[0] == rec.t.shape[0]
    return rec


def test_the_seed_recording_loads():
    assert _load_csv(CSV.encode(), ".csv").n_axes == 2


@SETTINGS
@given(damaged(CSV.encode()))
def test_damaged_csv(data):
    _load_csv(data, ".csv")


@SETTINGS
@given(damaged(gzip.compress(CSV.encode(), mtime=0)))
def test_damaged_csv_gz(data):
    _load_csv(data, ".csv.gz")


cells = st.sampled_from(["", "nan", "inf", "-inf", "1e309", "x", "1,2", "0x10", " 3 ",
                         "1e-400", "-0", "\x00", '"1"', "9" * 400])


@SETTINGS
@given(st.lists(st.tuples(st.integers(0, 59), st.integers(0, 5), cells), max_size=6),
       st.sampled_from(["", "t", "q1", "tau2", "q3", "qd1", "fault"]))
def test_malformed_cells_and_headers(edits, header_col):
    lines = CSV.splitlines()
    header = lines[0].split(",")
    if header_col:
        header[-1] = header_col
    rows = [ln.split(",") for ln in lines[1:]]
    for r, c, v in edits:
        rows[r][c] = v
    text = "\n".join([",".join(header)] + [",".join(r) for r in rows]) + "\n"
    _load_csv(text.encode(), ".csv")


# --------------------------------------------------------------------------- model file


@pytest.fixture(scope="module")
def model_bytes():
    from pwmp.models.fit.fitting import FitConfig, fit_model
    from pwmp.models.sim.simulate import simulate

    model = fit_model(simulate(2, 5.0, seed=11),
                      FitConfig(th=0.5, degree=1, jobs=1, max_iter=50))
    return dumps(model)[0]


def _loads(data: bytes):
    try:
        loads(data, "<fuzz>")
    except ModelFileError as err:
        assert err.reason
        return err.reason
    return None


def test_the_seed_model_loads(model_bytes):
    assert _loads(model_bytes) is None


@SETTINGS
@given(data=st.data())
def test_damaged_model_file(model_bytes, data):
    blob = data.draw(damaged(model_bytes))
    if blob != model_bytes:
        assert _loads(blob) is not None       # the checksum catches every change


@SETTINGS
@given(data=st.data(), schema=st.integers(-3, 10**6) | st.text(max_size=3) | st.none(),
       fmt=st.sampled_from(["pwmp-model", "other", None]))
def test_other_schema_versions_and_markers(model_bytes, data, schema, fmt):
    outer = msgpack.unpackb(model_bytes, raw=False)
    outer["schema"] = schema
    if fmt != "pwmp-model":
        outer["format"] = fmt
    reason = _loads(msgpack.packb(outer, use_bin_type=True))
    if not (schema == 1 and outer.get("format") == msgpack.unpackb(
            model_bytes, raw=False)["format"]):
        assert reason is not None


@SETTINGS
@given(st.recursive(st.none() | st.integers(-10, 10) | st.binary(max_size=8)
                    | st.text(max_size=8),
                    lambda i: st.lists(i, max_size=4)
                    | st.dictionaries(st.text(max_size=8), i, max_size=4), max_leaves=20))
def test_any_msgpack_value_as_model(obj):
    assert _loads(msgpack.packb(obj, use_bin_type=True)) is not None


# --------------------------------------------------------------------------- MCAP


@pytest.fixture(scope="module")
def mcap_bytes():
    from mcap.writer import Writer

    path = TMP / "seed.mcap"
    with path.open("wb") as f:
        w = Writer(f)
        w.start(profile="", library="test")
        sid = w.register_schema(name="x", encoding="jsonschema", data=b"{}")
        ch = w.register_channel(topic="robots/r1/joint_samples",
                                message_encoding="msgpack", schema_id=sid)
        for i in range(20):
            payload = msgpack.packb({"t": i * 0.004, "q": [0.0, 1.0],
                                     "tau": [0.5, 0.5]})
            w.add_message(channel_id=ch, log_time=i * 4_000_000, data=payload,
                          publish_time=i * 4_000_000)
        w.finish()
    return path.read_bytes()


def _read_mcap(data: bytes):
    path = TMP / "fuzz.mcap"
    path.write_bytes(data)
    try:
        return len(list(mcap_messages(path)))
    except ReplayError as err:
        assert str(err)
        return None


def test_the_seed_mcap_reads(mcap_bytes):
    assert _read_mcap(mcap_bytes) == 20


@SETTINGS
@given(data=st.data())
def test_damaged_mcap(mcap_bytes, data):
    _read_mcap(data.draw(damaged(mcap_bytes)))


@SETTINGS
@given(st.binary(max_size=256))
def test_garbage_mcap(blob):
    _read_mcap(b"\x89MCAP0\r\n" + blob if blob[:1] == b"\x00" else blob)


# --------------------------------------------------------------------------- state file

STATE = state_file.dumps_state({"robots/r1": {"model_id": "m", "axes": [
    {"condition": "active", "acked": False, "latched": False, "severity": 2,
     "since": None, "active_since": 1.5, "peak_ratio": 2.0}]}})


@SETTINGS
@given(data=st.data())
def test_damaged_state_file(data):
    blob = data.draw(damaged(STATE))
    try:
        doc = state_file.loads_state(blob, "<fuzz>")
    except state_file.StateFileError as err:
        assert err.reason
        return
    assert all(isinstance(v["axes"], list) for v in doc.values())


@SETTINGS
@given(st.recursive(st.none() | st.booleans() | st.integers() | st.floats()
                    | st.text(max_size=6),
                    lambda i: st.lists(i, max_size=4)
                    | st.dictionaries(st.text(max_size=8), i, max_size=4), max_leaves=25))
def test_any_axis_state_is_restored_or_refused(axis):
    """restore_states on a RobotPipeline-like object: all axes or a StateFileError."""
    from types import SimpleNamespace

    pipe = SimpleNamespace(n_axes=1, detector=SimpleNamespace(_states=["old"]))
    try:
        state_file.restore_states(pipe, [axis] if isinstance(axis, dict) else axis)
    except state_file.StateFileError as err:
        assert err.reason
        assert pipe.detector._states == ["old"]


def test_state_round_trip(tmp_path):
    path = tmp_path / "s.json"
    doc = json.loads(STATE)["robots"]
    state_file.save_state(path, doc)
    assert state_file.load_state(path)["robots/r1"]["axes"] == doc["robots/r1"]["axes"]
    assert list(tmp_path.iterdir()) == [path]          # no temporary file left
    assert state_file.load_state(tmp_path / "missing.json") == {}
