"""pwmp.agent.record writes MCAP (one channel per key, JSON-schema'd, ns log times) that
pwmp.agent.replay reads back; no network."""

import json

import msgpack
from mcap.reader import make_reader

from pwmp.agent import wire
from pwmp.agent.record import Recorder, schema_kind
from pwmp.agent.replay import mcap_messages, mcap_span


def write(path, **kw):
    r = Recorder(path, "r1", **kw).open()
    for i in range(3):
        t = i * 0.004
        r.put("robots/r1/joint_states", msgpack.packb({"t": t, "q": [0.0, 1.0],
                                                       "seq": i, "segment": 0}),
              t_ns=1_000_000_000 + i * 4_000_000)
        r.put("robots/r1/joint_torques", msgpack.packb({"t": t, "tau": [2.0, 3.0],
                                                        "seq": i}),
              t_ns=1_000_000_000 + i * 4_000_000 + 1)
    r.put("robots/r1/alarms/axis2", wire.encode({"v": 1, "axis": 2, "type": "alarm",
                                                 "t": 0.008, "state": "active"}),
          t_ns=1_010_000_000)
    r.put("robots/r1/localisation", b'{"v":1}', wire.JSON, t_ns=1_010_000_001)
    return r.stop()


def test_channels_schemas_and_times(tmp_path):
    path = tmp_path / "run.mcap"
    stats = write(path)
    assert stats.messages == 8 and stats.channels == 4 and stats.overflow == 0
    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        chans = {c.topic: c for c in summary.channels.values()}
        assert set(chans) == {"robots/r1/joint_states", "robots/r1/joint_torques",
                              "robots/r1/alarms/axis2", "robots/r1/localisation"}
        assert chans["robots/r1/localisation"].message_encoding == "json"
        assert chans["robots/r1/joint_states"].message_encoding == "msgpack"
        for c in chans.values():
            schema = summary.schemas[c.schema_id]
            assert schema.encoding == "jsonschema"
            doc = json.loads(schema.data)
            assert doc["type"] == "object" and doc["title"] == schema.name
        assert json.loads(summary.schemas[chans["robots/r1/alarms/axis2"].schema_id]
                          .data)["title"] == "pwmp.alarm"
        times = [m.log_time for _, _, m in reader.iter_messages()]
        assert all(isinstance(x, int) for x in times) and times == sorted(times)


def test_replay_reads_inputs_only_paced_by_log_time(tmp_path):
    path = tmp_path / "run.mcap"
    write(path)
    msgs = list(mcap_messages(path))
    assert [m.suffix for m in msgs] == ["joint_states", "joint_torques"] * 3
    assert [round(m.at, 9) for m in msgs[::2]] == [0.0, 0.004, 0.008]
    assert msgs[0].robot == "r1" and msgs[0].prefix == "robots"
    assert sum(m.samples for m in msgs) == 3
    span = mcap_span(path)
    assert span == (0.008 + 1.0, 3, 1)
    again = [wire.decode_output(m.payload) for m in mcap_messages(path, loop_index=1,
                                                                   span=span)]
    assert again[0]["t"] == 1.008 and again[0]["seq"] == 3 and again[0]["segment"] == 1


def test_transcode_json_for_foxglove(tmp_path):
    path = tmp_path / "run.mcap"
    write(path, transcode_json=True)
    with open(path, "rb") as f:
        for _, ch, m in make_reader(f).iter_messages():
            assert ch.message_encoding == "json"
            json.loads(m.data)
    assert [m.encoding for m in mcap_messages(path)][:1] == [wire.JSON]


def test_schema_kind():
    assert schema_kind("robots/r1/alarms/axis3") == "alarm"
    assert schema_kind("p/q/r1/residuals") == "residuals"
    assert schema_kind("robots/r1/agent/status") == "other"


def test_replay_summary_reports_robot_time_not_recorded_wall_time(tmp_path):
    """An MCAP recorded while a replay ran at x10: 1 s of robot time in 0.1 s of log
    time; the replay's summary counts robot time (as the payloads' ``t`` say)."""
    from pwmp.agent.replay import ReplayStats

    path = tmp_path / "fast.mcap"
    r = Recorder(path, "r1").open()
    for i in range(251):
        r.put("robots/r1/joint_states",
              msgpack.packb({"t": i * 0.004, "q": [0.0], "seq": i, "segment": 0}),
              t_ns=1_000_000_000 + i * 400_000)
    r.stop()
    stats = ReplayStats()
    for m in mcap_messages(path):
        stats.add(m)
    assert abs(stats.span_s - 1.0) < 1e-9 and stats.samples == 251
    assert "1.00 s of robot time" in stats.summary()
