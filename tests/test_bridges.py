"""The bridges' pure parts: the robot view, Part 9 states and shelving, EventIds, the
TOML sections, the metric families. No network (the integration tests have it)."""

from __future__ import annotations

from pathlib import Path

import pytest

from pwmp.agent.bridges.conditions import (
    ONE_SHOT,
    TIMED,
    UNSHELVED,
    ConditionError,
    EventIds,
    Shelving,
    part9_state,
)
from pwmp.agent.bridges.config import load_bridge_config, parse_bridge_config
from pwmp.agent.bridges.view import RobotView, ViewError
from pwmp.agent.config import ConfigError

DEPLOY = Path(__file__).parents[1] / "deploy"


def state(axis, **kw):
    return {"type": "state", "axis": axis, "condition": "normal", "acked": True,
            "latched": False, "severity": 0, "peak_ratio": None, **kw}


def test_view_folds_status_alarm_localisation_and_residuals():
    v = RobotView("r1")
    assert v.apply_status({"model_id": "m", "axes": [state(1), state(2)]}) == (1, 2)
    assert v.n_axes == 2 and v.model_id == "m"
    assert v.apply_status({"model_id": "m", "axes": [state(1), state(2)]}) == ()
    assert v.apply_alarm({"type": "alarm", "axis": 2, "kind": "active", "state": "active",
                          "M": 20.0, "eta": 10.0, "ratio": 2.0, "acked": False,
                          "latched": False, "severity": 2, "peak_ratio": 2.0,
                          "t": 1.5}) == (2,)
    ax = v.axis(2)
    assert ax.active and not ax.acked and ax.severity == 2 and ax.t == 1.5
    assert v.apply_localisation({"faulty_axis": 2, "active": [2]})
    assert not v.apply_localisation({"faulty_axis": 2, "active": [2]})
    assert v.apply_residuals({"M": [[1.0, 2.0], [3.0, None]], "eta": [1.0, 1.0],
                              "ratio": [[1.0, 2.0], [3.0, None]]}) == (1, 2)
    assert v.axis(1).M == 3.0 and v.axis(2).M is None


@pytest.mark.parametrize("body,reason", [
    ({"type": "alarm", "axis": 3, "state": "active"}, "unknown_axis"),
    ({"type": "alarm", "axis": 0, "state": "active"}, "unknown_axis"),
    ({"type": "alarm", "axis": True, "state": "active"}, "wrong_type"),
    ({"type": "alarm", "axis": 1, "state": "bogus"}, "wrong_type"),
    ({"type": "residuals", "axis": 1, "state": "active"}, "wrong_type"),
])
def test_view_refuses_what_it_cannot_use(body, reason):
    v = RobotView("r1")
    v.apply_status({"axes": [state(1), state(2)]})
    with pytest.raises(ViewError) as exc:
        v.apply_alarm(body)
    assert exc.value.reason == reason
    with pytest.raises(ViewError, match="wrong_axis_count"):
        v.apply_residuals({"M": [1.0], "eta": [1.0], "ratio": [1.0]})


@pytest.mark.parametrize("alive,quality", [(True, "Good"), (False, "BadNoCommunication"),
                                           (None, "BadWaitingForInitialData")])
def test_part9_state_mapping(alive, quality):
    v = RobotView("r1", alive=alive)
    v.apply_status({"axes": [state(1, condition="clearing", acked=False, severity=3,
                                     peak_ratio=4.0), state(2, latched=True),
                             state(3, condition="unmonitored")]})
    s1, s2, s3 = (part9_state(v, a, Shelving()) for a in (1, 2, 3))
    assert (s1.active, s1.acked, s1.retain, s1.severity) == (True, False, True, 900)
    assert "peak 4" in s1.message and s1.quality == quality
    assert (s2.active, s2.latched, s2.retain) == (False, True, True)
    assert not s3.enabled and not s3.retain and "not monitored" in s3.message
    d1 = part9_state(v, 1, Shelving(), enabled=False)     # Disable()d by an operator
    assert (d1.enabled, d1.retain, d1.active, d1.acked) == (False, False, True, False)


def test_shelving_state_machine_every_transition():
    s = Shelving(max_time=10.0)
    with pytest.raises(ConditionError) as exc:
        s.unshelve()
    assert exc.value.code == "BadConditionNotShelved"
    for bad in (0.0, -1.0, 10_001.0):
        with pytest.raises(ConditionError) as exc:
            s.timed_shelve(bad, now=0.0)
        assert exc.value.code == "BadShelvingTimeOutOfRange"
    t = s.timed_shelve(2000.0, now=100.0)
    assert t.state == TIMED and t.unshelve_time_ms(101.0) == pytest.approx(1000.0)
    with pytest.raises(ConditionError) as exc:
        t.timed_shelve(1000.0, now=100.0)
    assert exc.value.code == "BadConditionAlreadyShelved"
    assert t.expire(101.9) is t and t.expire(102.0).state == UNSHELVED
    assert t.on_inactive() is t                      # a timed shelving outlives RTN
    o = t.one_shot_shelve(now=101.0)                 # TimedShelved -> OneShotShelved
    assert o.state == ONE_SHOT and o.until == 111.0
    with pytest.raises(ConditionError):
        o.one_shot_shelve(now=101.0)
    assert o.on_inactive().state == UNSHELVED
    assert o.timed_shelve(500.0, now=102.0).state == TIMED
    assert o.unshelve().state == UNSHELVED and o.expire(111.0).state == UNSHELVED


def test_event_ids_are_unique_and_only_the_current_episode_is_acknowledgeable():
    ids = EventIds(nonce=5)
    first = ids.issue("r1", 1, activated=True)
    second = ids.issue("r1", 1, activated=False)
    other = ids.issue("r1", 2, activated=True)
    assert len({first, second, other}) == 3
    ids.check("r1", 1, first)
    ids.check("r1", 1, second)
    with pytest.raises(ConditionError, match="BadEventIdUnknown"):
        ids.check("r1", 1, other)                     # another condition's event
    ids.issue("r1", 1, activated=True)                # a new episode
    with pytest.raises(ConditionError, match="BadEventIdUnknown"):
        ids.check("r1", 1, first)
    assert EventIds(nonce=6).issue("r1", 1, True) != EventIds(nonce=5).issue("r1", 1, True)


def test_deploy_bridges_toml_loads():
    cfg = load_bridge_config(DEPLOY / "bridges.toml")
    assert cfg.robots == ("r1", "r2") and cfg.prefix == "robots"
    assert cfg.zenoh.tls.enable_mtls and "pwmp-bridge" in str(cfg.zenoh.tls.connect_certificate)
    assert cfg.opcua.policies == ("Basic256Sha256_SignAndEncrypt",)
    assert not cfg.opcua.allow_anonymous and cfg.opcua.users_file is not None
    assert cfg.mqtt.host_port == ("mqtt.cell.local", 8883, True) and cfg.mqtt.qos == 1
    assert cfg.metrics.port == 9465          # a bridge file: [metrics] is the bridge's


@pytest.mark.parametrize("data,key", [
    ({"opcua": {"endpoint": "http://x"}}, "opcua.endpoint"),
    ({"opcua": {"bogus": 1}}, "opcua.bogus"),
    ({"mqtt": {"qos": 3}}, "mqtt.qos"),
    ({"mqtt": {"topic": "a/{robot}"}}, "mqtt.topic"),
    ({"metrics": {"port": 70000}}, "metrics.port"),
    ({"robots": [{"name": "a/b"}]}, "robots[0].name"),
    ({"zenoh": {"mode": "bogus"}}, "zenoh.mode"),
])
def test_bad_sections_name_the_key(data, key):
    with pytest.raises(ConfigError) as exc:
        parse_bridge_config({"robots": [{"name": "r1"}], **data})
    assert f"[{key}]" in str(exc.value)


def test_metric_families_of_a_status():
    pytest.importorskip("prometheus_client")
    from pwmp.agent.bridges.metrics import status_families

    status = {"model_id": "m7", "uptime_s": 3.0,
              "samples": {"in": {"sample": 5}, "processed": 4, "rejected": {"malformed": 1},
                          "dropped": {"state": {"late": 2}}},
              "queue": {"depth": 1, "capacity": 8}, "lag_s": {"last": 0.1, "max": 0.2},
              "commands": {"ack": 1}, "axes": [state(1, condition="active", acked=False),
                                               state(2, latched=True)]}
    fams = {f.name: {(tuple(sorted(s.labels.items())), s.name): s.value for s in f.samples}
            for f in status_families({"r1": status, "r2": None})}
    assert fams["pwmp_agent_up"] == {((("robot", "r1"),), "pwmp_agent_up"): 1.0,
                                     ((("robot", "r2"),), "pwmp_agent_up"): 0.0}
    assert fams["pwmp_samples_rejected"][((("reason", "malformed"), ("robot", "r1")),
                                          "pwmp_samples_rejected_total")] == 1
    active = fams["pwmp_alarm_active"]
    assert active[((("axis", "1"), ("robot", "r1")), "pwmp_alarm_active")] == 1.0
    assert active[((("axis", "2"), ("robot", "r1")), "pwmp_alarm_active")] == 0.0
    assert fams["pwmp_alarm_latched"][((("axis", "2"), ("robot", "r1")),
                                       "pwmp_alarm_latched")] == 1.0
    assert fams["pwmp_model_info"] == {((("model_id", "m7"), ("robot", "r1")),
                                        "pwmp_model_info"): 1.0}
