"""JointState recordings (:mod:`pwmp.models.io.bag`): rosbag2 folders written by
rosbags' writer in both storages, a bare MCAP with ROS 2 schemas as Foxglove writes
them, and the verbs reading them (``pwmp import``, ``--topic``)."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("rosbags")

from rosbags.rosbag2 import StoragePlugin, Writer  # noqa: E402

from pwmp.cli import main  # noqa: E402
from pwmp.models.core.errors import RecordingError  # noqa: E402
from pwmp.models.core.recording import load_recording  # noqa: E402
from pwmp.models.io import ros2msg  # noqa: E402
from pwmp.models.io.bag import load_bag  # noqa: E402
from pwmp.models.io.load import load_any  # noqa: E402

JOINTS = ("j1", "j2")
T0 = 1_765_000_000_123_456_789
DT = 2_000_000                      # 500 Hz


def truth(k: int, jitter_ns: int = 0, seed: int = 1):
    rng = np.random.default_rng(seed)
    stamps = T0 + DT * np.arange(k) + rng.integers(-jitter_ns, jitter_ns + 1, k)
    t = (stamps - stamps[0]) * 1e-9
    q = np.column_stack([np.sin(t), 0.5 * t])
    qd = np.column_stack([np.cos(t), np.full(k, 0.5)])
    tau = np.column_stack([2.0 * t + 1.0, -t])
    return stamps, q, qd, tau


def write_bag(path, storage, k=200, *, jitter_ns=0, mutate=None, topic="/joint_states",
              extra_topic=True):
    """A rosbag2 by rosbags' writer; joints alternate order message by message."""
    stamps, q, qd, tau = truth(k, jitter_ns)
    store = ros2msg.typestore()
    with Writer(path, version=9, storage_plugin=storage) as w:
        conn = w.add_connection(topic, ros2msg.JOINT_STATE, typestore=store)
        if extra_topic:
            other = w.add_connection("/diagnostics", ros2msg.DIAGNOSTIC_ARRAY,
                                     typestore=store)
            w.write(other, int(stamps[0]), ros2msg.diagnostic_array(
                int(stamps[0]), "r1", [{"state": "normal"}]))
        for i in range(k):
            perm = [1, 0] if i % 2 else [0, 1]
            fields = dict(names=[JOINTS[j] for j in perm], position=q[i, perm],
                          velocity=qd[i, perm], effort=tau[i, perm])
            if mutate is not None:
                mutate(i, fields)
            w.write(conn, int(stamps[i]) + 40_000,       # log time after the stamp
                    ros2msg.encode_joint_state(int(stamps[i]), **fields))
    return stamps, q, qd, tau


STORAGES = [StoragePlugin.SQLITE3, StoragePlugin.MCAP]


@pytest.mark.parametrize("storage", STORAGES, ids=["sqlite3", "mcap"])
def test_rosbag2_both_storages(tmp_path, storage):
    stamps, q, qd, tau = write_bag(tmp_path / "bag", storage)
    rec = load_bag(tmp_path / "bag")
    np.testing.assert_array_equal(rec.q, q)
    np.testing.assert_array_equal(rec.qd, qd)
    np.testing.assert_array_equal(rec.tau, tau)
    np.testing.assert_array_equal(rec.t, (stamps - stamps[0]) * 1e-9)   # header stamps
    assert rec.trajectory.tolist() == [0] * len(stamps)
    # the storage file alone reads the same
    suffix = "*.db3" if storage is STORAGES[0] else "*.mcap"
    alone = next((tmp_path / "bag").glob(suffix))
    np.testing.assert_array_equal(load_any(alone, topic="/joint_states").q, q)


def test_joint_names_choose_the_axis_order(tmp_path):
    _, q, _, tau = write_bag(tmp_path / "bag", StoragePlugin.MCAP, k=20)
    rec = load_bag(tmp_path / "bag", joints=["j2", "j1"])
    np.testing.assert_array_equal(rec.q, q[:, ::-1])
    np.testing.assert_array_equal(rec.tau, tau[:, ::-1])


def test_foxglove_style_mcap_with_ros2_schemas(tmp_path):
    """A bare MCAP written with the mcap library: profile ros2, ros2msg schema, cdr."""
    from mcap.writer import Writer as McapWriter

    stamps, q, qd, tau = truth(50)
    path = tmp_path / "foxglove.mcap"
    with open(path, "wb") as fh:
        w = McapWriter(fh)
        w.start(profile="ros2", library="test")
        sid = w.register_schema(name=ros2msg.JOINT_STATE, encoding="ros2msg",
                                data=ros2msg.message_definition(ros2msg.JOINT_STATE)
                                .encode())
        ch = w.register_channel(topic="/arm/joint_states", message_encoding="cdr",
                                schema_id=sid)
        for i in range(50):
            w.add_message(ch, log_time=int(stamps[i]), publish_time=int(stamps[i]),
                          data=ros2msg.encode_joint_state(int(stamps[i]), JOINTS, q[i],
                                                          qd[i], tau[i]))
        w.finish()
    rec = load_any(path, topic="/arm/joint_states")
    np.testing.assert_array_equal(rec.tau, tau)
    with pytest.raises(RecordingError, match=r"no topic '/joint_states'; the recording "
                       r"has /arm/joint_states \(sensor_msgs/msg/JointState\)"):
        load_any(path)


def _refused(tmp_path, match, **kw):
    load = kw.pop("load", {})
    write_bag(tmp_path / "bag", StoragePlugin.SQLITE3, k=30, **kw)
    with pytest.raises(RecordingError) as err:
        load_bag(tmp_path / "bag", **load)
    msg = str(err.value)
    assert "\n" not in msg
    assert match in msg, msg
    return msg


def test_missing_effort_is_refused_naming_the_message(tmp_path):
    def drop_effort(i, f):
        if i == 7:
            f["effort"] = ()
    msg = _refused(tmp_path, "message 8: no effort values (torques) (missing_field)",
                   mutate=drop_effort)
    assert "topic /joint_states" in msg


def test_nan_is_refused(tmp_path):
    def nan(i, f):
        if i == 4:
            f["position"] = np.array([np.nan, 1.0])
    _refused(tmp_path, "non_finite", mutate=nan)


def test_unknown_joint_is_refused(tmp_path):
    def rename(i, f):
        if i == 9:
            f["names"] = ["j1", "gripper"]
    _refused(tmp_path, "message 10: joint(s) ['gripper'] are not among", mutate=rename)


def test_wrong_topic_type_is_refused(tmp_path):
    _refused(tmp_path, "carries diagnostic_msgs/msg/DiagnosticArray, not "
             "sensor_msgs/msg/JointState", load={"topic": "/diagnostics"})


def test_axis_count_against_the_model(tmp_path):
    write_bag(tmp_path / "bag", StoragePlugin.MCAP, k=10)
    with pytest.raises(RecordingError, match="recording has 2 axes, model expects 6"):
        load_bag(tmp_path / "bag", n_axes=6)


def test_jittered_stamps_refused_then_resampled(tmp_path):
    stamps, q, _, tau = write_bag(tmp_path / "bag", StoragePlugin.MCAP, k=400,
                                  jitter_ns=300_000)
    with pytest.raises(RecordingError, match="irregular sampling"):
        load_bag(tmp_path / "bag")
    rec = load_bag(tmp_path / "bag", resample=True)
    step = np.diff(rec.t)
    np.testing.assert_allclose(step, step[0], rtol=1e-9)
    t = (stamps - stamps[0]) * 1e-9
    # tau is linear in t: linear interpolation gives it back exactly
    np.testing.assert_allclose(rec.tau[:, 0], 2.0 * rec.t + 1.0, atol=1e-9)
    np.testing.assert_allclose(rec.q[:, 1], np.interp(rec.t, t, q[:, 1]), atol=1e-12)


def test_a_pause_starts_a_new_trajectory(tmp_path):
    def pause(i, f):
        pass
    stamps, q, _, _ = truth(60)
    store = ros2msg.typestore()
    with Writer(tmp_path / "bag", version=9) as w:
        conn = w.add_connection("/joint_states", ros2msg.JOINT_STATE, typestore=store)
        for i in range(60):
            ns = int(stamps[i]) + (2_000_000_000 if i >= 30 else 0)   # 2 s pause
            w.write(conn, ns, ros2msg.encode_joint_state(ns, JOINTS, q[i], (),
                                                         [1.0, 2.0]))
    rec = load_bag(tmp_path / "bag")
    assert rec.trajectory.tolist() == [0] * 30 + [1] * 30
    assert load_bag(tmp_path / "bag", gap=None, resample=True).n_samples > 900


# ----------------------------------------------------------------------- verbs


def _fails(capsys, argv, *fragments):
    rc = main(argv)
    out, err = capsys.readouterr()
    assert rc == 2, (out, err)
    assert "Traceback" not in err
    line = err.strip().splitlines()[-1]           # after the progress line
    assert line.startswith(f"pwmp {argv[0]}: "), line
    for f in fragments:
        assert f in line, line


@pytest.mark.parametrize("storage", STORAGES, ids=["sqlite3", "mcap"])
def test_pwmp_import_writes_our_csv_layout(tmp_path, capsys, storage):
    _, q, qd, tau = write_bag(tmp_path / "bag", storage, k=50)
    out = tmp_path / "rec.csv.gz"
    assert main(["import", str(tmp_path / "bag"), str(out), "--joints", "j1,j2"]) == 0
    assert "50 samples, 2 axes, 1 trajectory" in capsys.readouterr().out
    rec = load_recording(out)
    np.testing.assert_array_equal(rec.q, q)
    np.testing.assert_array_equal(rec.qd, qd)
    np.testing.assert_array_equal(rec.tau, tau)


def test_pwmp_import_refuses_in_one_line(tmp_path, capsys):
    write_bag(tmp_path / "bag", StoragePlugin.SQLITE3, k=20)
    _fails(capsys, ["import", str(tmp_path / "bag"), str(tmp_path / "o.csv"),
                    "--topic", "/nope"], "no topic '/nope'", "/joint_states")
    _fails(capsys, ["import", str(tmp_path / "bag"), str(tmp_path / "o.csv"),
                    "--joints", "j1,j3"], "unknown_joint")
    (tmp_path / "broken.mcap").write_bytes(b"\x89MCAP0\r\n" + b"\0" * 20)
    _fails(capsys, ["import", str(tmp_path / "broken.mcap"), str(tmp_path / "o.csv")],
           "cannot read as rosbag2/MCAP")
    _fails(capsys, ["import", str(tmp_path / "bag"), str(tmp_path / "o.csv"),
                    "--map", "q=q*,tau=t*"], "column map applies to CSV/parquet")
    _fails(capsys, ["import", str(tmp_path / "none.mcap"), str(tmp_path / "o.csv")],
           "none.mcap: file not found")
    from pwmp.agent.record import Recorder

    native = Recorder(tmp_path / "native.mcap", "r1").open()
    native.put("robots/r1/joint_states", b"\x80", t_ns=1)
    native.stop()
    _fails(capsys, ["import", str(tmp_path / "native.mcap"), str(tmp_path / "o.csv")],
           "Profile is not ros2; an MCAP of `pwmp record` without --ros2")


def test_topic_on_a_csv_is_refused(tmp_path, capsys):
    from pwmp.models.core.recording import save_recording
    from pwmp.models.sim.simulate import simulate

    save_recording(simulate(1, 1.0, seed=2), tmp_path / "r.csv")
    _fails(capsys, ["import", str(tmp_path / "r.csv"), str(tmp_path / "o.csv"),
                    "--topic", "/joint_states"], "--topic applies to a rosbag2 folder")


def test_joint_names_for_the_model(tmp_path):
    from pwmp.models.io.load import joint_names

    write_bag(tmp_path / "bag", StoragePlugin.MCAP, k=5)
    assert joint_names(tmp_path / "bag") == ("j1", "j2")         # first message's order
    assert joint_names(tmp_path / "bag", joints=["j2", "j1"]) == ("j2", "j1")
    (tmp_path / "r.csv").write_text("t,q1,tau1\n0,0,0\n")
    assert joint_names(tmp_path / "r.csv") is None
