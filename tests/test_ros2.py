"""ROS 2 input of the agent (:mod:`pwmp.agent.ros2`): CDR JointState encoded by rosbags'
serializer, decoded and joined without the runtime; the DiagnosticArray output."""

from __future__ import annotations

import subprocess
import sys

import msgpack
import numpy as np
import pytest

pytest.importorskip("rosbags")

from pwmp.agent.ingest import RobotInput  # noqa: E402
from pwmp.agent.join import JoinParams  # noqa: E402
from pwmp.agent.ros2 import (Diagnostics, Ros2ConfigError, Ros2Input,  # noqa: E402
                             Ros2Settings, make_input, parse_input)
from pwmp.models.io import ros2msg  # noqa: E402

JOINTS = ("shoulder", "elbow", "wrist")
T0 = 1_765_000_000_000_000_000           # an epoch in ns: header stamps are absolute
DT = 1_000_000                            # 1 kHz


def stream(k: int, seed: int = 0, velocity: bool = True):
    """k samples: (stamp_ns, q, qd, tau) in axis order, and CDR payloads with the
    joints in a different random order every message."""
    rng = np.random.default_rng(seed)
    q = rng.normal(size=(k, 3))
    qd = rng.normal(size=(k, 3))
    tau = rng.normal(size=(k, 3))
    payloads = []
    for i in range(k):
        perm = rng.permutation(3)
        payloads.append(ros2msg.encode_joint_state(
            T0 + i * DT, [JOINTS[j] for j in perm], q[i, perm],
            qd[i, perm] if velocity else (), tau[i, perm]))
    return np.array([T0 + i * DT for i in range(k)]), q, qd, tau, payloads


@pytest.fixture(params=["bridge", "rmw_zenoh"])
def settings(request):
    return parse_input({"format": "ros2-jointstate", "layout": request.param},
                       list(JOINTS), "r1")


def test_keys_of_both_layouts():
    bridge = parse_input({"format": "ros2-jointstate"}, list(JOINTS), "r1")
    assert bridge.input_key == bridge.joint_state_key() == "robots/r1/joint_states"
    assert bridge.diagnostics_key == "robots/r1/diagnostics"
    assert parse_input({"format": "ros2-jointstate", "layout": "rmw_zenoh"},
                       list(JOINTS), "r1").input_key == "0/r1/joint_states/*/*"
    rmw = parse_input({"format": "ros2-jointstate", "layout": "rmw_zenoh",
                       "namespace": "", "domain": 7}, list(JOINTS), "r1")
    assert rmw.input_key == "7/joint_states/*/*"
    h = ros2msg.type_hash()
    assert h.startswith("RIHS01_") and len(h) == 7 + 64
    assert rmw.joint_state_key() == \
        f"7/joint_states/sensor_msgs::msg::dds_::JointState_/{h}"
    assert rmw.diagnostics_key.startswith(
        "7/diagnostics/diagnostic_msgs::msg::dds_::DiagnosticArray_/RIHS01_")


def test_shuffled_joints_decode_in_axis_order_and_join(settings):
    stamps, q, qd, tau, payloads = stream(50)
    inp = Ros2Input("r1", 3, settings)
    key = settings.joint_state_key()
    segs = inp.take([(key, p, "application/cdr") for p in payloads])
    assert inp.rejected == {}
    t = np.concatenate([s.t for s in segs])
    np.testing.assert_allclose(t, stamps * 1e-9, rtol=0, atol=1e-6)
    np.testing.assert_array_equal(np.concatenate([s.q for s in segs]), q)
    np.testing.assert_array_equal(np.concatenate([s.tau for s in segs]), tau)
    np.testing.assert_array_equal(np.concatenate([s.qd for s in segs]), qd)


def test_same_segments_and_counters_as_the_native_joint_samples(settings):
    """A JointState is a joint_samples row: same join, same accounting."""
    stamps, q, qd, tau, payloads = stream(40, seed=3)
    order = list(range(40))
    order[10], order[11] = order[11], order[10]        # one out of order
    order.insert(20, 20)                               # one duplicate
    ros = Ros2Input("r1", 3, settings, JoinParams(max_gap=0.0015))
    native = RobotInput("r1", 3, JoinParams(max_gap=0.0015))
    key = settings.joint_state_key()
    a = ros.take([(key, payloads[i], "") for i in order if i != 30])
    b = native.take([("sample", msgpack.packb(
        {"t": stamps[i] * 1e-9, "q": q[i].tolist(), "qd": qd[i].tolist(),
         "tau": tau[i].tolist()}), "application/msgpack") for i in order if i != 30])
    assert [s.reset for s in a] == [s.reset for s in b]
    assert any(s.reset for s in a)                     # the gap at sample 30
    for sa, sb in zip(a, b, strict=True):
        np.testing.assert_array_equal(sa.q, sb.q)
        np.testing.assert_array_equal(sa.tau, sb.tau)
        np.testing.assert_allclose(sa.t, sb.t, rtol=0, atol=1e-6)
    assert ros.joiner.counts == native.joiner.counts
    dropped = ros.joiner.counts["dropped"]["sample"]
    assert dropped["out_of_order"] == 1 and dropped["duplicate"] == 1


def _bad_messages(settings):
    _, q, _, tau, payloads = stream(1)
    good = payloads[0]
    enc = ros2msg.encode_joint_state
    key = settings.joint_state_key()
    bad = {
        "malformed": [(key, good[:len(good) - 5])],
        "non_finite": [(key, enc(T0, JOINTS, [0.0, np.nan, 0.0], (), [1, 2, 3]))],
        "missing_field": [(key, enc(T0, JOINTS, [0.0, 1.0, 2.0]))],
        "unknown_joint": [(key, enc(T0, ("shoulder", "elbow", "gripper"),
                                    [0, 1, 2], (), [1, 2, 3]))],
        "missing_joint": [(key, enc(T0, ("shoulder", "elbow"), [0, 1], (), [1, 2]))],
        "duplicate_joint": [(key, enc(T0, ("shoulder", "elbow", "elbow"),
                                      [0, 1, 2], (), [1, 2, 3]))],
        "wrong_axis_count": [(key, enc(T0, JOINTS, [0, 1], (), [1, 2, 3]))],
    }
    if settings.layout == "rmw_zenoh":
        base = key.rsplit("/", 1)[0]
        bad["wrong_type_hash"] = [(base + "/RIHS01_" + "0" * 64, good)]
        bad["wrong_type"] = [(key.replace("JointState_", "JointTrajectory_"), good)]
    return good, bad


def test_every_bad_message_is_counted_under_its_reason(settings, caplog):
    good, bad = _bad_messages(settings)
    inp = Ros2Input("r1", 3, settings)
    key = settings.joint_state_key()
    segs = []
    with caplog.at_level("DEBUG", logger="pwmp.agent"):
        for reason, messages in bad.items():
            segs += inp.take([(k, p, "") for k, p in messages])
    assert segs == []
    assert inp.rejected == {reason: 1 for reason in bad}
    lines = [r.getMessage() for r in caplog.records]
    for reason in bad:                               # each logged on one line
        assert any(f": {reason}: " in line and "\n" not in line for line in lines)
    assert len(inp.take([(key, good, "")])[0].t) == 1  # and the input goes on


def test_rmw_zenoh_type_hash_any_accepts_humble():
    s = parse_input({"format": "ros2-jointstate", "layout": "rmw_zenoh",
                     "type_hash": "any"}, list(JOINTS), "r1")
    _, _, _, _, payloads = stream(1)
    inp = Ros2Input("r1", 3, s)
    key = "0/r1/joint_states/sensor_msgs::msg::dds_::JointState_/TypeHashNotSupported"
    assert len(inp.take([(key, payloads[0], "")])) == 1 and inp.rejected == {}


def test_messages_without_velocity_join_without_qd(settings):
    _, q, _, tau, payloads = stream(5, velocity=False)
    segs = Ros2Input("r1", 3, settings).take(
        [(settings.joint_state_key(), p, "") for p in payloads])
    assert all(s.qd is None for s in segs)
    np.testing.assert_array_equal(np.concatenate([s.q for s in segs]), q)


@pytest.mark.parametrize("table, joints, fragment", [
    ({"format": "ros2"}, JOINTS, "not one of native, ros2-jointstate"),
    ({"format": "ros2-jointstate", "layout": "dds"}, JOINTS, "layout"),
    ({"format": "ros2-jointstate", "topik": "x"}, JOINTS, "unknown key"),
    ({"format": "ros2-jointstate", "domain": "0"}, JOINTS, "expected int"),
    ({"format": "ros2-jointstate", "namespace": "r/*"}, JOINTS, "wildcards"),
    ({"format": "ros2-jointstate"}, None, "joint names"),
    ({"format": "ros2-jointstate"}, ("a", "a"), "named twice"),
    ({"layout": "rmw_zenoh"}, JOINTS, "apply to format"),
])
def test_parse_input_refuses_with_one_line(table, joints, fragment):
    with pytest.raises(Ros2ConfigError) as err:
        parse_input(table, joints, "r1")
    assert fragment in str(err.value) and "\n" not in str(err.value)


def test_native_format_keeps_the_native_decoder():
    assert parse_input(None, None, "r1") is None
    assert parse_input({"format": "native"}, None, "r1") is None
    assert isinstance(make_input("r1", 3, None), RobotInput)
    s = parse_input({"format": "ros2-jointstate"}, list(JOINTS), "r1")
    assert isinstance(make_input("r1", 3, s), Ros2Input)
    with pytest.raises(Ros2ConfigError, match="3 joint names for a model of 2 axes"):
        make_input("r1", 2, s)


def test_diagnostic_array_levels_and_values():
    diag = Diagnostics("r1", 3, JOINTS)
    diag.alarm({"axis": 2, "type": "alarm", "t": 12.5, "state": "active", "M": 3.0,
                "eta": 1.5, "ratio": 2.0})
    diag.alarm({"axis": 3, "type": "state", "t": 12.0, "state": "pending", "M": 1.2,
                "eta": 1.0, "ratio": 1.2})
    diag.localisation({"t": 12.5, "faulty_axis": 2, "active": [2], "ranking": []})
    out = ros2msg.decode_diagnostic_array(diag.encode())
    assert [s["level"] for s in out] == [ros2msg.OK, ros2msg.ERROR, ros2msg.WARN]
    assert [s["name"] for s in out] == ["pwmp/r1/axis1", "pwmp/r1/axis2",
                                        "pwmp/r1/axis3"]
    assert out[1]["values"] == {"joint": "elbow", "state": "active", "M": "3.0",
                                "eta": "1.5", "ratio": "2.0", "faulty_axis": "2",
                                "active": "2"}
    assert "localised here" in out[1]["message"]
    msg = ros2msg.typestore().deserialize_cdr(diag.encode(), ros2msg.DIAGNOSTIC_ARRAY)
    assert msg.header.stamp.sec == 12 and msg.header.stamp.nanosec == 500_000_000


def test_unmonitored_axis_is_stale():
    diag = Diagnostics("r1", 1)
    diag.alarm({"axis": 1, "state": "unmonitored", "M": None, "eta": float("nan")})
    (status,) = ros2msg.decode_diagnostic_array(diag.encode())
    assert status["level"] == ros2msg.STALE and status["values"]["eta"] == ""


def test_the_decoder_path_imports_no_heavy_package():
    code = ("import sys, pwmp.agent.ros2 as r, pwmp.models.io.ros2msg as m; "
            "m.decode_joint_state(m.encode_joint_state(1, ['a'], [1.0], (), [2.0])); "
            "print(','.join(x for x in ('sklearn', 'scipy', 'matplotlib') "
            "if x in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True, timeout=120)
    assert out.stdout.strip() == ""


def test_settings_default_namespace_is_prefix_and_robot():
    s = parse_input({"format": "ros2-jointstate"}, list(JOINTS), "cell3", "plant")
    assert s == Ros2Settings(joints=JOINTS, namespace="plant/cell3")


def test_the_bridge_configuration_pairs_with_the_default_keys():
    """deploy/zenoh-bridge-ros2dds.json5 is a zenoh config whose namespace and topics
    give the keys a default ``format = "ros2-jointstate"`` robot r1 uses."""
    import json
    import pathlib

    import zenoh

    path = pathlib.Path(__file__).parents[1] / "deploy" / "zenoh-bridge-ros2dds.json5"
    cfg = zenoh.Config.from_json5(path.read_text())          # parses as zenoh's
    plugin = json.loads(cfg.get_json("plugins/ros2dds"))
    s = parse_input({"format": "ros2-jointstate"}, list(JOINTS), "r1")
    ns = plugin["namespace"].strip("/")
    (pub,) = plugin["allow"]["publishers"]
    (sub,) = plugin["allow"]["subscribers"]
    assert f"{ns}/{pub.strip('/')}" == s.input_key
    assert f"{ns}/{sub.strip('/')}" == s.diagnostics_key
