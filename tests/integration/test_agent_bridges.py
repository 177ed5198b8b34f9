"""``pwmp agent --config FILE`` with ``[opcua]`` and ``[mqtt]`` in FILE runs both
bridges in its own process, on its own session: a faulty recording replayed through
the router raises the alarm, an asyncua client reads it (ConditionRefresh) and an MQTT
subscriber gets it retained from a real mosquitto; SIGINT ends the agent with exit 0
and the bridge's last state ``offline``."""

from __future__ import annotations

import asyncio
import json
import queue
import subprocess
import sys
from pathlib import Path

import pytest
import zenoh

pytest.importorskip("asyncua")
pytest.importorskip("paho.mqtt")

from asyncua import Client  # noqa: E402

sys.path.insert(0, str(Path(__file__).parent))
from _bridges import condition_refresh, status_until  # noqa: E402
from conftest import WAIT, client_config, free_port  # noqa: E402
from test_opcua_cli import Verb  # noqa: E402

from pwmp.agent.bridges.broker import BrokerError, LocalBroker  # noqa: E402
from pwmp.agent.replay import Replayer, recording_messages  # noqa: E402

pytestmark = pytest.mark.network


@pytest.fixture
def broker(tmp_path):
    try:
        with LocalBroker(tmp_path / "mosquitto", free_port()) as b:
            yield b
    except BrokerError as exc:
        if "not found" in str(exc):
            pytest.skip(str(exc))
        raise


class Subscriber:
    """paho on ``pattern``: (topic, payload, retain) in a queue, bounded waits."""

    def __init__(self, port: int, pattern: str):
        import paho.mqtt.client as mqtt

        self.q: queue.Queue = queue.Queue()
        self.c = mqtt.Client(mqtt.CallbackAPIVersion.VERSION2, client_id="agent-test")
        self.c.on_message = lambda c, u, m: self.q.put((m.topic, m.payload.decode(),
                                                        m.retain))
        self.c.on_connect = lambda c, u, f, rc, p: c.subscribe(pattern, qos=1)
        self.c.connect("127.0.0.1", port)
        self.c.loop_start()

    def wait_for(self, pred):
        while True:
            msg = self.q.get(timeout=WAIT)
            if pred(*msg):
                return msg

    def close(self):
        self.c.disconnect()
        self.c.loop_stop()


async def axis1_condition(url: str) -> dict:
    async with Client(url, timeout=WAIT) as client:
        (cond,) = [e for e in await condition_refresh(client)
                   if e.get("SourceName") == "r1/axis1"]
        return cond


def test_agent_config_with_opcua_and_mqtt_runs_both(router_endpoint, model_file,
                                                    faulty, broker, tmp_path):
    url = f"opc.tcp://127.0.0.1:{free_port()}/pwmp"
    metrics = free_port()
    cfg = tmp_path / "agent.toml"
    cfg.write_text(f"""
[agent]
queue_size = 100000
[zenoh]
mode = "client"
connect = ["{router_endpoint}"]
[detector]
latching = true
[bridge.metrics]
port = {metrics}
[opcua]
endpoint = "{url}"
policies = ["NoSecurity"]
allow_anonymous = true
[mqtt]
broker = "{broker.url}"
client_id = "agent-r1"
[[robots]]
name = "r1"
model = "{model_file}"
""")
    mqtt = Subscriber(broker.port, "pwmp/#")
    verb = Verb("agent", "--config", str(cfg))
    try:
        verb.wait_line("pwmp-agent: ready", stream="stderr")
        mqtt.wait_for(lambda t, p, r: t == "pwmp/bridge/agent-r1/status" and p == "online")
        mqtt.wait_for(lambda t, p, r: t == "pwmp/r1/agent" and json.loads(p)["alive"])
        with zenoh.open(client_config(router_endpoint)) as s:
            Replayer(s, "r1", speed=0.0, wait_subscribers=WAIT).run(
                [recording_messages(faulty, batch=50)])
            status_until(s, "r1", lambda st: st["axes"][0]["acked"] is False
                         and st["samples"]["processed"] == faulty.n_samples)
        _, payload, _ = mqtt.wait_for(lambda t, p, r: t == "pwmp/r1/alarms/axis1"
                                      and json.loads(p)["acked"] is False)
        assert json.loads(payload)["peak_ratio"] > 1.0
        cond = asyncio.run(axis1_condition(url))
        assert cond["Retain"] is True and cond["AckedState/Id"] is False
        assert cond["LatchedState/Id"] is True or cond["ActiveState/Id"] is True
        import urllib.request

        body = urllib.request.urlopen(f"http://127.0.0.1:{metrics}/metrics",
                                      timeout=WAIT).read().decode()
        assert 'pwmp_bridge_alarms_total{axis="1",robot="r1"}' in body
        assert verb.interrupt() == 0
        mqtt.wait_for(lambda t, p, r: t == "pwmp/bridge/agent-r1/status" and p == "offline")
    finally:
        mqtt.close()
        if verb.p.poll() is None:
            verb.p.kill()


def test_agent_config_with_a_bad_opcua_table_is_one_line(tmp_path, model_file):
    cfg = tmp_path / "agent.toml"
    cfg.write_text(f'[opcua]\nendpoint = "http://x"\n[[robots]]\nname = "r1"\n'
                   f'model = "{model_file}"\n')
    p = subprocess.run([sys.executable, "-m", "pwmp.cli", "agent", "--config", str(cfg)],
                       capture_output=True, text=True, timeout=60, check=False)
    assert p.returncode == 2
    (line,) = p.stderr.strip().splitlines()
    assert "[opcua.endpoint]" in line and "is not opc.tcp://" in line
