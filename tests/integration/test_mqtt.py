"""The MQTT bridge against a real mosquitto (Debian's package) on 127.0.0.1.

The fixture runs ``deploy/mosquitto.conf`` (paths pointed at a temporary folder, its
TLS listener on a free 127.0.0.1 port, a throw-away CA and server certificate from
``_certs``) plus a plain TCP listener; both require a username and password
(``mosquitto_passwd``), anonymous is refused. The agent runtime
(with the real detector, latching) publishes alarms on zenoh; the bridge republishes
them as retained QoS 1 JSON. Skipped cleanly without the mosquitto binaries (CI
installs them). Every wait is bounded.
"""

from __future__ import annotations

import json
import os
import pwd
import queue
import secrets
import shutil
import subprocess
import sys
import time
from pathlib import Path

import pytest

mqtt = pytest.importorskip("paho.mqtt.client")

import zenoh  # noqa: E402

from pwmp.agent.bridges.broker import BrokerError, wait_listening  # noqa: E402
from pwmp.agent.bridges.config import MqttSettings  # noqa: E402
from pwmp.agent.bridges.mqtt import MqttBridge  # noqa: E402
from pwmp.agent.bridges.source import AgentSource  # noqa: E402

sys.path.insert(0, str(Path(__file__).parent))
import _certs  # noqa: E402
from _bridges import detector_agent, outputs_matched, put_axis2  # noqa: E402
from conftest import WAIT, client_config, free_port  # noqa: E402

pytestmark = pytest.mark.network

MOSQUITTO = shutil.which("mosquitto") or "/usr/sbin/mosquitto"
MOSQUITTO_PASSWD = shutil.which("mosquitto_passwd")
DEPLOY_CONF = Path(__file__).parents[2] / "deploy" / "mosquitto.conf"


class Broker:
    """mosquitto with a generated config; :meth:`restart` keeps the ports."""

    def __init__(self, folder: Path):
        if not (os.access(MOSQUITTO, os.X_OK) and MOSQUITTO_PASSWD):
            pytest.skip("mosquitto is not installed (apt-get install mosquitto)")
        if _certs.available() is None:
            pytest.skip("neither cryptography nor openssl available")
        self.folder = folder
        self.tls = _certs.make_certs(folder / "tls", clients=("pwmp-bridge",))
        self.port, self.tls_port = free_port(), free_port()
        self.passwords = {"bridge": secrets.token_urlsafe(12),
                          "reader": secrets.token_urlsafe(12)}
        pw = folder / "mosquitto.passwd"
        for user, password in self.passwords.items():
            subprocess.run([MOSQUITTO_PASSWD, *(["-c"] if not pw.exists() else []),
                            "-b", str(pw), user, password], check=True,
                           capture_output=True, timeout=WAIT)
        for ext in ("pem", "key"):
            shutil.copy(self.tls / f"router.{ext}", self.tls / f"mqtt.{ext}")
        # deploy/mosquitto.conf as it is (paths -> here, its TLS listener on
        # 127.0.0.1), plus a plain listener for the tcp variant and test logging
        text = DEPLOY_CONF.read_text()
        assert "/etc/pwmp/" in text and "listener 8883\n" in text
        text = (text.replace("/etc/pwmp/", f"{folder}/")
                .replace("listener 8883\n", f"listener {self.tls_port} 127.0.0.1\n"))
        user = pwd.getpwuid(os.geteuid()).pw_name     # as root it would switch user
        (folder / "mosquitto.conf").write_text(
            f"user {user}\nlog_dest file {folder / 'mosquitto.log'}\n{text}"
            f"listener {self.port} 127.0.0.1\n")
        self.proc = None
        self.start()

    def start(self) -> None:
        self.proc = subprocess.Popen([MOSQUITTO, "-c", str(self.folder / "mosquitto.conf")],
                                     stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
        for port in (self.port, self.tls_port):
            try:
                wait_listening(self.proc, port, WAIT)
            except BrokerError as exc:
                pytest.fail(str(exc))

    def stop(self) -> None:
        self.proc.terminate()
        self.proc.wait(timeout=WAIT)

    def restart(self) -> None:
        self.stop()
        self.start()


@pytest.fixture(scope="module")
def broker(tmp_path_factory):
    b = Broker(tmp_path_factory.mktemp("mosquitto"))
    yield b
    b.stop()


class Reader:
    """A paho subscriber (user ``reader``) collecting messages in a queue."""

    def __init__(self, broker: Broker, topic: str, tls: bool = False,
                 password: str | None = None):
        self.q: queue.Queue = queue.Queue()
        self.connected: queue.Queue = queue.Queue()
        c = self.c = mqtt.Client(mqtt.CallbackAPIVersion.VERSION2, client_id=f"reader-"
                                 f"{secrets.token_hex(4)}")
        c.username_pw_set("reader", password or broker.passwords["reader"])
        if tls:
            c.tls_set(ca_certs=str(broker.tls / "ca.pem"))
        c.on_connect = lambda cl, u, f, rc, p: (self.connected.put(rc),
                                                cl.subscribe(topic, qos=1))
        c.on_message = lambda cl, u, m: self.q.put((m.topic, m.payload, m.retain))
        c.connect("127.0.0.1", broker.tls_port if tls else broker.port)
        c.loop_start()

    def wait_for(self, pred, timeout=WAIT):
        end, seen = time.monotonic() + timeout, []
        while True:
            try:
                topic, payload, retain = self.q.get(timeout=max(end - time.monotonic(),
                                                                1e-3))
            except queue.Empty:
                pytest.fail(f"no matching message within {timeout} s; got {seen}")
            body = payload.decode() if not payload.startswith(b"{") else json.loads(payload)
            seen.append((topic, body))
            if pred(topic, body, retain):
                return topic, body, retain

    def close(self):
        self.c.disconnect()
        self.c.loop_stop()


@pytest.fixture
def agent(router_endpoint):
    runtime, session = detector_agent(router_endpoint, "m1")
    yield runtime
    runtime.stop()
    session.close()


def bridge_for(router_endpoint, broker, *, tls=False, password=None, ca=True,
               client_id=None):
    settings = MqttSettings(
        broker=f"mqtt{'s' if tls else ''}://127.0.0.1:{broker.tls_port if tls else broker.port}",
        client_id=client_id or f"bridge-{secrets.token_hex(3)}", username="bridge",
        ca_certificate=(broker.tls / "ca.pem") if tls and ca else None, reconnect_max=1)
    session = zenoh.open(client_config(router_endpoint))
    source = AgentSource(["m1"], timeout=WAIT)
    bridge = MqttBridge(source, settings, password or broker.passwords["bridge"]).start()
    source.start(session)
    return bridge, source, session


def matched(runtime):
    outputs_matched(runtime, "m1")


def close(bridge, source, session):
    bridge.stop()
    source.stop()
    session.close()


def alarm(client, tau2_values):
    put_axis2(client, "m1", tau2_values)


def axis2(pred):
    return lambda t, b, r: t == "pwmp/m1/alarms/axis2" and isinstance(b, dict) and pred(b)


def test_retained_alarm_state_for_a_late_subscriber(router_endpoint, broker, agent, client):
    parts = bridge_for(router_endpoint, broker)
    try:
        assert parts[0].connected.wait(WAIT)
        matched(agent)
        early = Reader(broker, "pwmp/#")
        early.wait_for(lambda t, b, r: t == "pwmp/m1/agent" and b["alive"] is True)
        alarm(client, [0.0, 20.0, 20.0, 0.0])
        _, body, _ = early.wait_for(axis2(lambda b: b["active"]))
        assert body["severity"] == 2 and body["acked"] is False and body["v"] == 1
        # two keys: the localisation and the axis' return may come in either order
        want = {"localised": lambda t, b: t == "pwmp/m1/localisation"
                and b["faulty_axis"] == 2,
                "latched": lambda t, b: axis2(lambda b: not b["active"]
                                              and b["latched"])(t, b, None)}
        while want:
            t, b, _ = early.wait_for(lambda t, b, r: any(p(t, b) for p in want.values()))
            want = {k: p for k, p in want.items() if not p(t, b)}
        early.close()
        late = Reader(broker, "pwmp/m1/#")          # after the fact: retained state
        _, body, retain = late.wait_for(axis2(lambda b: True))
        assert retain and body["latched"] and not body["active"] and not body["acked"]
        late.close()
    finally:
        close(*parts)


def test_last_will_and_reconnect_republishes_after_a_broker_restart(
        router_endpoint, broker, agent, client):
    cid = f"bridge-{secrets.token_hex(3)}"
    parts = bridge_for(router_endpoint, broker, client_id=cid)
    bridge = parts[0]
    try:
        assert bridge.connected.wait(WAIT)
        matched(agent)
        alarm(client, [0.0, 20.0])
        r = Reader(broker, "pwmp/#")
        r.wait_for(axis2(lambda b: b["active"]))
        r.close()
        broker.restart()                           # persistence off: retained state gone
        r = Reader(broker, "pwmp/#")
        r.wait_for(lambda t, b, rt: t == f"pwmp/bridge/{cid}/status" and b == "online")
        _, body, _ = r.wait_for(axis2(lambda b: True))        # the bridge republished
        assert body["active"]
        late = Reader(broker, "pwmp/m1/alarms/#")             # and the broker retains it
        _, body, retain = late.wait_for(axis2(lambda b: True))
        assert retain and body["active"]
        late.close()
        assert source_counter(parts[1], "mqtt.connects") >= 2
        assert source_counter(parts[1], "mqtt.disconnects") >= 1
        # the last will: the bridge's connection dies without a DISCONNECT
        bridge._client._sock.close()
        r.wait_for(lambda t, b, rt: t == f"pwmp/bridge/{cid}/status" and b == "offline")
        r.close()
    finally:
        close(*parts)


def test_stop_just_after_the_connection_dropped(router_endpoint, broker, agent):
    """``stop()`` when the connection is gone but paho has not noticed yet (its network
    thread held still: under load it may not have run): no exception, and the broker
    publishes the last will."""
    cid = f"bridge-{secrets.token_hex(3)}"
    bridge, source, session = bridge_for(router_endpoint, broker, client_id=cid)
    r = Reader(broker, f"pwmp/bridge/{cid}/status")
    try:
        assert bridge.connected.wait(WAIT)
        r.wait_for(lambda t, b, rt: b == "online")
        bridge._client.loop_stop()           # nothing notices the loss below
        bridge._client._sock_close()         # the connection lost without DISCONNECT
        assert bridge.connected.is_set()
        bridge.stop()
        r.wait_for(lambda t, b, rt: b == "offline")
    finally:
        r.close()
        source.stop()
        session.close()


def source_counter(source, name):
    return source.counters.get(name)


def test_agent_gone_is_published(router_endpoint, broker, client):
    runtime, session = detector_agent(router_endpoint, "m1")
    parts = bridge_for(router_endpoint, broker)
    r = Reader(broker, "pwmp/m1/agent")
    try:
        r.wait_for(lambda t, b, rt: b["alive"] is True)
        runtime.stop()
        r.wait_for(lambda t, b, rt: b["alive"] is False)
    finally:
        r.close()
        close(*parts)
        session.close()


@pytest.mark.parametrize("tls", [False, True], ids=["tcp", "tls"])
def test_credentials_both_ways(router_endpoint, broker, agent, tls):
    ok = bridge_for(router_endpoint, broker, tls=tls)
    try:
        assert ok[0].connected.wait(WAIT)
        r = Reader(broker, "pwmp/m1/agent", tls=tls)
        r.wait_for(lambda t, b, rt: t == "pwmp/m1/agent")
        r.close()
    finally:
        close(*ok)
    bad = bridge_for(router_endpoint, broker, tls=tls, password="wrong")
    try:
        assert bad[0].refused.wait(WAIT), "no refusal"
        assert source_counter(bad[1], "mqtt.connect_refused") >= 1
        assert not bad[0].connected.is_set()
    finally:
        close(*bad)
    refused = Reader(broker, "pwmp/#", tls=tls, password="wrong")
    rc = refused.connected.get(timeout=WAIT)
    assert rc.is_failure and "authori" in str(rc).lower()
    refused.close()


def test_tls_without_the_ca_is_refused(router_endpoint, broker, agent):
    bad = bridge_for(router_endpoint, broker, tls=True, ca=False)
    try:
        assert bad[0].refused.wait(WAIT), "the TLS failure was not noticed"
        assert source_counter(bad[1], "mqtt.connect_failed") >= 1
        assert not bad[0].connected.is_set()
    finally:
        close(*bad)
