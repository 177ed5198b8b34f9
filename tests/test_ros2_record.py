"""``Recorder(ros2=True)`` (``pwmp record --ros2``): a ROS 2 MCAP with JointState and
DiagnosticArray that rosbags and the mcap reader open, and that ``pwmp`` reads back."""

from __future__ import annotations

import msgpack
import numpy as np
import pytest

pytest.importorskip("rosbags")

from mcap.reader import make_reader  # noqa: E402

from pwmp.agent import wire  # noqa: E402
from pwmp.agent.record import Recorder  # noqa: E402
from pwmp.models.io import ros2msg  # noqa: E402
from pwmp.models.io.bag import load_bag  # noqa: E402

JOINTS = ("base", "arm")


def record(path, k=40):
    rng = np.random.default_rng(7)
    q, tau, qd = (rng.normal(size=(k, 2)) for _ in range(3))
    rec = Recorder(path, "r1", ros2=True, joints=JOINTS).open()
    for i in range(k):
        t = 100.0 + i * 0.004
        rec.put("robots/r1/joint_samples", msgpack.packb(
            {"t": t, "q": q[i].tolist(), "qd": qd[i].tolist(), "tau": tau[i].tolist()}),
            t_ns=1_000_000_000 + i * 4_000_000)
    rec.put("robots/r1/alarms/axis2", wire.encode(wire.alarm_message(2, {
        "type": "alarm", "t": 100.1, "kind": "active", "state": "active", "M": 2.5,
        "eta": 1.0, "ratio": 2.5})), t_ns=1_100_000_000)
    rec.put("robots/r1/localisation", wire.encode(wire.localisation_message(
        {"t": 100.1, "faulty_axis": 2, "active": [2]})), t_ns=1_100_000_001)
    rec.put("robots/r1/residuals", wire.encode(wire.residual_message(
        100.1, np.array([0.1, 2.5]), np.array([1.0, 1.0]), np.array([0.1, 2.5]))),
        t_ns=1_100_000_002)
    stats = rec.stop()
    return stats, q, qd, tau


def test_ros2_mcap_schemas_and_messages(tmp_path):
    path = tmp_path / "run.mcap"
    stats, q, qd, tau = record(path)
    assert stats.messages == 40 + 2 + 1 and stats.overflow == 0
    with open(path, "rb") as f:
        reader = make_reader(f)
        assert reader.get_header().profile == "ros2"
        summary = reader.get_summary()
        schemas = {s.name: s for s in summary.schemas.values()}
        assert set(schemas) == {ros2msg.JOINT_STATE, ros2msg.DIAGNOSTIC_ARRAY}
        assert {s.encoding for s in schemas.values()} == {"ros2msg"}
        assert schemas[ros2msg.JOINT_STATE].data.decode() == \
            ros2msg.message_definition(ros2msg.JOINT_STATE)
        chans = {c.topic: c for c in summary.channels.values()}
        assert chans["/r1/joint_states"].message_encoding == "cdr"
        assert chans["/r1/diagnostics"].message_encoding == "cdr"
        assert chans["robots/r1/residuals"].message_encoding == "json"
        diags = [m for _, c, m in reader.iter_messages(topics=["/r1/diagnostics"])]
    assert len(diags) == 2                           # one per change
    last = ros2msg.decode_diagnostic_array(diags[-1].data)
    assert [s["level"] for s in last] == [ros2msg.OK, ros2msg.ERROR]
    assert last[1]["values"]["joint"] == "arm"
    assert last[1]["values"]["faulty_axis"] == "2"


def test_pwmp_reads_its_ros2_mcap_back(tmp_path):
    path = tmp_path / "run.mcap"
    _, q, qd, tau = record(path)
    rec = load_bag(path, "/r1/joint_states", JOINTS)
    np.testing.assert_array_equal(rec.q, q)
    np.testing.assert_array_equal(rec.qd, qd)
    np.testing.assert_array_equal(rec.tau, tau)
    np.testing.assert_allclose(np.diff(rec.t), 0.004, atol=1e-9)
