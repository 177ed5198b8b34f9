"""``[opcua]``, ``[mqtt]`` and ``[bridge]`` in the agent's own file, and the
``[metrics]`` rule: the agent's in an agent's file, the bridge's in a bridge file,
``[bridge.metrics]`` the bridges' own in either."""

from __future__ import annotations

from pathlib import Path

import pytest

from pwmp.agent.bridges.config import (
    agent_bridge_config,
    load_bridge_config,
    parse_bridge_config,
)
from pwmp.agent.config import ConfigError, load_config, parse_config

DEPLOY = Path(__file__).parents[1] / "deploy"
ROBOTS = [{"name": "r1", "model": "r1.pwmp"}, {"name": "r2", "model": "r2.pwmp"}]


def agent(**tables):
    return parse_config({"robots": ROBOTS, **tables}, "agent.toml", Path("/etc/pwmp"),
                        check_files=False)


def test_an_agent_file_without_bridge_tables_runs_none():
    assert agent().bridges is None


def test_opcua_and_mqtt_tables_configure_the_agents_bridges():
    cfg = agent(opcua={"endpoint": "opc.tcp://127.0.0.1:4841/x", "users_file": "u.txt"},
                mqtt={"broker": "mqtt://127.0.0.1:1884", "client_id": "cell-7"},
                bridge={"timeout": 2.5, "metrics": {"port": 9465}},
                metrics={"port": 9464})
    b = cfg.bridges
    assert b.opcua.endpoint == "opc.tcp://127.0.0.1:4841/x"
    assert b.opcua.users_file == Path("/etc/pwmp/u.txt")     # relative to the file
    assert b.mqtt.host_port == ("127.0.0.1", 1884, False) and b.mqtt.client_id == "cell-7"
    assert (b.timeout, b.metrics.port, cfg.metrics.port) == (2.5, 9465, 9464)
    bc = agent_bridge_config(cfg)
    assert bc.robots == ("r1", "r2") and bc.prefix == "robots" and bc.zenoh == cfg.zenoh
    assert bc.timeout == 2.5 and bc.metrics.port == 9465


def test_only_mqtt():
    b = agent(mqtt={}).bridges
    assert b.opcua is None and b.mqtt.broker == "mqtt://127.0.0.1:1883"
    assert b.metrics.port is None


@pytest.mark.parametrize("tables,key,words", [
    ({"opcua": {"bogus": 1}}, "opcua.bogus", "unknown key"),
    ({"opcua": {"endpoint": "http://x"}}, "opcua.endpoint", "opc.tcp"),
    ({"mqtt": {"qos": 5}}, "mqtt.qos", "0, 1 or 2"),
    ({"mqtt": {}, "bridge": {"metrics": {"port": -1}}}, "bridge.metrics.port", "0..65535"),
    ({"mqtt": {}, "bridge": {"retries": 1}}, "bridge.retries", "unknown key"),
    ({"bridge": {"timeout": 1.0}}, "bridge", "neither"),
    ({"opcua": []}, "opcua", "must be a table"),
])
def test_bad_bridge_tables_name_the_key(tables, key, words):
    with pytest.raises(ConfigError) as exc:
        agent(**tables)
    assert str(exc.value).startswith(f"agent.toml: [{key}]") and words in str(exc.value)


def test_the_agents_bridges_follow_one_prefix():
    robots = [ROBOTS[0], {**ROBOTS[1], "prefix": "cell2"}]
    assert parse_config({"robots": robots}, check_files=False).bridges is None
    with pytest.raises(ConfigError, match=r"\[mqtt\] the agent's bridges follow one"):
        parse_config({"robots": robots, "mqtt": {}}, check_files=False)


def test_metrics_rule_for_a_bridge_verb():
    """A bridge verb given an agent's file leaves the agent's [metrics] port alone."""
    agent_file = {"robots": ROBOTS, "metrics": {"port": 9464}}
    assert parse_bridge_config(agent_file).metrics.port is None
    assert parse_bridge_config({**agent_file, "bridge": {"metrics": {"port": 9465}}}
                               ).metrics.port == 9465
    bridge_file = {"robots": [{"name": "r1"}], "metrics": {"port": 9466}}
    assert parse_bridge_config(bridge_file).metrics.port == 9466
    assert parse_bridge_config({**bridge_file, "bridge": {"metrics": {"port": 9467}}}
                               ).metrics.port == 9467          # [bridge.metrics] wins


def test_deploy_agent_toml_configures_its_bridges():
    cfg = load_config(DEPLOY / "agent.toml", check_files=False)
    b = cfg.bridges
    assert b.opcua.policies == ("Basic256Sha256_SignAndEncrypt",)
    assert not b.opcua.allow_anonymous and b.opcua.users_file is not None
    assert b.mqtt.host_port == ("mqtt.cell.local", 8883, True)
    assert cfg.metrics.port == 9464 and b.metrics.port == 9465
    # the same file given to a bridge verb: the agent's port is not taken twice
    standalone = load_bridge_config(DEPLOY / "agent.toml")
    assert standalone.robots == ("r1", "r2") and standalone.metrics.port == 9465
    assert standalone.opcua == b.opcua and standalone.mqtt == b.mqtt
