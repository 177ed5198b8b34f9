"""Operator alarm commands on the bus: ``robots/R/agent/ack`` and ``agent/reset``.

Real zenoh sessions on 127.0.0.1 (in-process router), the agent runtime with a pipeline
on the real detector (latching alarms). Waits are bounded; no sleeps.
"""

import json
import sys
from pathlib import Path

import msgpack
import pytest
import zenoh

from pwmp.agent import wire
from pwmp.agent.config import parse_config
from pwmp.agent.runtime import AgentRuntime

sys.path.insert(0, str(Path(__file__).parent))
from conftest import (  # noqa: E402
    WAIT,
    Collector,
    DetectorPipeline,
    ThresholdPipeline,
    client_config,
    wait_matching,
)
from test_zenoh_loopback import status, status_until, wait_alive  # noqa: E402

pytestmark = pytest.mark.network


def config(endpoint):
    return parse_config({
        "zenoh": {"mode": "client", "connect": [endpoint]},
        "detector": {"publish_period": 0.05},
        "robots": [{"name": "r1", "model": "unused.pwmp"}],
    }, check_files=False)


@pytest.fixture
def agent(router_endpoint, client):
    session = zenoh.open(client_config(router_endpoint))
    runtime = AgentRuntime(config(router_endpoint),
                           lambda r, c: DetectorPipeline()).start(session)
    wait_alive(client)
    yield runtime
    runtime.stop()
    session.close()


def command(session, selector):
    """(ok body or None, error body or None) of one command query."""
    (reply,) = list(session.get(selector, timeout=WAIT))
    if reply.ok is not None:
        return wire.decode_output(bytes(reply.ok.payload), str(reply.ok.encoding)), None
    return None, wire.decode_output(bytes(reply.err.payload), str(reply.err.encoding))


def alarm_kinds(collector, kinds):
    """The next alarm events until every kind of ``kinds`` was seen, in order."""
    seen = []
    while len(seen) < len(kinds):
        key, payload, enc, _ = collector.get()
        body = wire.decode_output(payload, enc)
        if body.get("type") == "alarm":
            seen.append((key, body["kind"]))
    return seen


def test_ack_then_reset_a_latched_alarm(agent, client):
    alarms = Collector()
    sub = client.declare_subscriber("robots/r1/alarms/**", alarms)
    pub = client.declare_publisher("robots/r1/joint_samples",
                                   congestion_control=zenoh.CongestionControl.BLOCK)
    try:
        assert wait_matching(pub)
        for k, tau2 in enumerate([0.0, 20.0, 20.0, 0.0, 0.0]):
            pub.put(msgpack.packb({"t": 0.004 * k, "q": [0.0] * 3,
                                   "tau": [0.0, tau2, 0.0], "seq": k}))
        assert alarm_kinds(alarms, ["active", "cleared"]) == [
            ("robots/r1/alarms/axis2", "active"), ("robots/r1/alarms/axis2", "cleared")]
        # latched and unacknowledged: reset is refused by the state machine (no change)
        body, err = command(client, "robots/r1/agent/reset?axis=2;by=alice")
        assert err is None and body["changed"] == [] and body["command"] == "reset"
        axis2 = body["axes"][1]
        assert axis2["axis"] == 2 and axis2["latched"] and not axis2["acked"]
        body, err = command(client, "robots/r1/agent/ack?axis=2;by=alice")
        assert err is None and body["changed"] == [2] and body["by"] == "alice"
        assert body["axes"][1]["acked"] and body["axes"][1]["latched"]
        assert alarm_kinds(alarms, ["acked"]) == [("robots/r1/alarms/axis2", "acked")]
        body, err = command(client, "robots/r1/agent/reset?axis=all;by=alice")
        assert err is None and body["changed"] == [2]
        assert not body["axes"][1]["latched"]
        assert alarm_kinds(alarms, ["reset"]) == [("robots/r1/alarms/axis2", "reset")]
        s = status(client)
        assert s["commands"] == {"reset": 2, "ack": 1, "rejected": 0}
    finally:
        pub.undeclare()
        sub.undeclare()


@pytest.mark.parametrize("axis", ["7", "0", "two", "1,9"])
def test_a_bad_axis_gets_an_error_reply_and_is_counted(agent, client, axis):
    body, err = command(client, f"robots/r1/agent/ack?axis={axis}")
    assert body is None and err["type"] == "command_error" and "1..3" in err["error"]
    s = status_until(client, lambda s: s["commands"]["rejected"] == 1)
    assert s["commands"] == {"ack": 0, "reset": 0, "rejected": 1}


def test_the_axis_is_required(agent, client):
    body, err = command(client, "robots/r1/agent/reset?by=alice")
    assert body is None and "an axis is required" in err["error"]


def _latched_alarm_on_axis2(client, alarms):
    pub = client.declare_publisher("robots/r1/joint_samples",
                                   congestion_control=zenoh.CongestionControl.BLOCK)
    assert wait_matching(pub)
    for k, tau2 in enumerate([0.0, 20.0, 0.0]):
        pub.put(msgpack.packb({"t": 0.004 * k, "q": [0.0] * 3,
                               "tau": [0.0, tau2, 0.0], "seq": k}))
    assert alarm_kinds(alarms, ["active", "cleared"])[-1][1] == "cleared"
    pub.undeclare()


@pytest.mark.parametrize("selector", ["robots/r1/**", "robots/*/agent/ack?axis=all",
                                      "robots/r1/agent/*?axis=all",
                                      "robots/**/reset?axis=all"])
def test_a_wildcard_query_changes_nothing(agent, client, selector):
    """A query reaches every queryable its key intersects: "what does r1 serve?" must
    not acknowledge, reset or reload as a side effect. Each command queryable it meets
    answers with an error (counted) and no state changes."""
    alarms = Collector()
    sub = client.declare_subscriber("robots/r1/alarms/**", alarms)
    try:
        _latched_alarm_on_axis2(client, alarms)
        before = status(client)
        replies = list(client.get(selector, timeout=WAIT))
        errs = [wire.decode_output(bytes(r.err.payload), str(r.err.encoding))
                for r in replies if r.err is not None]
        assert errs and all("exactly" in e["error"] for e in errs)
        after = status(client)
        assert after["axes"] == before["axes"]               # still latched, unacked
        assert after["axes"][1]["latched"] and not after["axes"][1]["acked"]
        assert after["model"]["reloads"] == before["model"]["reloads"]
        assert after["commands"]["rejected"] == before["commands"]["rejected"] + len(errs)
        assert alarms.q.empty()                               # no acked/reset event
    finally:
        sub.undeclare()


def test_a_pipeline_without_alarm_commands_says_so(router_endpoint, client):
    session = zenoh.open(client_config(router_endpoint))
    runtime = AgentRuntime(config(router_endpoint),
                           lambda r, c: ThresholdPipeline()).start(session)
    try:
        wait_alive(client)
        body, err = command(client, "robots/r1/agent/reset?axis=1")
        assert body is None and "no alarm reset" in err["error"]
    finally:
        runtime.stop()
        session.close()


def test_pwmp_alarm_cli(agent, router_endpoint, capsys):
    from pwmp.cli import main

    common = ["--robot", "r1", "--connect", router_endpoint]
    assert main(["alarm", "ack", *common, "--axis", "1,3", "--by", "bob", "--json"]) == 0
    body = json.loads(capsys.readouterr().out)
    assert body["command"] == "ack" and body["by"] == "bob" and body["changed"] == []
    assert [a["axis"] for a in body["axes"]] == [1, 2, 3]
    assert main(["alarm", "reset", *common]) == 0
    out = capsys.readouterr().out
    assert out.startswith("reset by unknown: changed axes none")
    assert "axis 3: normal" in out
    assert main(["alarm", "ack", *common, "--axis", "9"]) == 2
    assert "axis '9' is not one of 1..3" in capsys.readouterr().err
    assert main(["alarm", "ack", "--robot", "nobody", "--connect", router_endpoint,
                 "--timeout", "0.5"]) == 2
    assert "no agent answered robots/nobody/agent/ack" in capsys.readouterr().err
    assert main(["alarm", "ack", "--robot", "*", "--connect", router_endpoint]) == 2
    assert "must name one robot" in capsys.readouterr().err
