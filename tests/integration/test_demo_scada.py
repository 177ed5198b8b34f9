"""``pwmp demo --scada`` in a subprocess: after the replay, an asyncua client (with
ConditionRefresh) and an MQTT subscriber (retained messages) see the alarms the demo
printed, the server refuses an anonymous Acknowledge, SIGINT ends it with exit 0;
without mosquitto it says so in one line and serves OPC UA alone."""

from __future__ import annotations

import asyncio
import json
import os
import queue
import re
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

pytest.importorskip("asyncua")

from asyncua import Client, ua  # noqa: E402

sys.path.insert(0, str(Path(__file__).parent))
from _bridges import condition_refresh  # noqa: E402
from conftest import WAIT, free_port  # noqa: E402
from test_demo import ROOT, SMALL  # noqa: E402

pytestmark = pytest.mark.network
SERVING = "SCADA bridges serving"


class Demo:
    """``pwmp demo --scada`` as a subprocess; its stderr lines in a queue."""

    def __init__(self, tmp_path, *argv):
        env = dict(os.environ, PYTHONUNBUFFERED="1", PYTHONPATH=os.pathsep.join(
            [str(ROOT), os.environ.get("PYTHONPATH", "")]))
        self.p = subprocess.Popen(
            [sys.executable, "-m", "pwmp.cli", "demo", *SMALL, "--out", str(tmp_path),
             "--scada", *argv], env=env, stdin=subprocess.DEVNULL,
            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        self.errors: queue.Queue = queue.Queue()
        self.stderr: list[str] = []
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()
        self.stdout: list[str] = []     # read by its own thread: a full pipe never blocks
        self._out_reader = threading.Thread(
            target=lambda: self.stdout.extend(self.p.stdout), daemon=True)
        self._out_reader.start()

    def _read(self):
        for line in self.p.stderr:
            self.stderr.append(line)
            self.errors.put(line.rstrip("\n"))

    def wait_line(self, text, timeout=240.0) -> str:
        end = time.monotonic() + timeout
        while True:
            try:
                line = self.errors.get(timeout=max(end - time.monotonic(), 1e-3))
            except queue.Empty:
                self.p.kill()
                pytest.fail(f"no {text!r}; stderr: {''.join(self.stderr)[-3000:]}")
            if text in line:
                return line

    def finish(self, timeout=60.0) -> tuple[int, str]:
        """stdout and the exit code; stderr stays with its reader thread alone (a
        second reader, as communicate() would be, splits and merges its lines)."""
        try:
            self.p.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            self.p.kill()
            raise
        self._reader.join(timeout=timeout)     # the pipes end with the process
        self._out_reader.join(timeout=timeout)
        return self.p.returncode, "".join(self.stdout)


async def conditions(url: str) -> tuple[dict, str]:
    """{axis: last condition event} of a ConditionRefresh, and the status of an
    anonymous Acknowledge."""
    async with Client(url, timeout=WAIT) as client:
        got = {int(e["SourceName"].removeprefix("demo/axis")): e
               for e in await condition_refresh(client)
               if (e.get("SourceName") or "").startswith("demo/axis")}
        cond = await client.nodes.objects.get_child(["2:PWMP", "2:demo", "2:Axis1",
                                                     "2:Alarm"])
        event_id = await (await cond.get_child("0:EventId")).read_value()
        try:
            await cond.call_method("0:Acknowledge", event_id, ua.LocalizedText("x"))
            ack = "Good"
        except ua.UaStatusCodeError as exc:
            ack = ua.StatusCode(exc.code).name
    return got, ack


def retained(port: int, n_axes: int) -> dict:
    """{axis: payload} of the retained ``pwmp/demo/alarms/axis<S>`` messages."""
    import paho.mqtt.client as mqtt

    q: queue.Queue = queue.Queue()
    c = mqtt.Client(mqtt.CallbackAPIVersion.VERSION2, client_id="demo-test")
    c.on_message = lambda c_, u, m: q.put((m.topic, m.payload, m.retain))
    c.on_connect = lambda c_, u, f, rc, p: c_.subscribe("pwmp/demo/alarms/+", qos=1)
    c.connect("127.0.0.1", port)
    c.loop_start()
    got = {}
    try:
        while len(got) < n_axes:
            topic, payload, retain = q.get(timeout=WAIT)
            assert retain, topic
            got[int(topic.rsplit("axis", 1)[1])] = json.loads(payload)
    finally:
        c.disconnect()
        c.loop_stop()
    return got


def test_demo_scada_serves_the_alarms_it_printed(tmp_path):
    pytest.importorskip("paho.mqtt")
    from pwmp.agent.bridges.broker import BrokerError, find_mosquitto

    try:
        find_mosquitto()
    except BrokerError:
        pytest.skip("mosquitto is not installed (apt-get install mosquitto)")
    port = free_port()
    demo = Demo(tmp_path, "--opcua-port", str(port), "--hold", str(4 * WAIT))
    try:
        url = f"opc.tcp://127.0.0.1:{port}/pwmp"
        assert url in demo.wait_line("OPC UA: ")
        mqtt_port = int(re.search(r"mqtt://127\.0\.0\.1:(\d+)",
                                  demo.wait_line("MQTT: ")).group(1))
        demo.wait_line(SERVING)
        got, ack = asyncio.run(conditions(url))
        mqtt = retained(mqtt_port, 4)                # the SCARA has 4 axes
        demo.p.send_signal(signal.SIGINT)
        code, out = demo.finish()
    finally:
        if demo.p.poll() is None:
            demo.p.kill()
    assert code == 0, "".join(demo.stderr)[-3000:]
    assert "summary (alarms seen on the bus):" in out and "files:" in out
    alarmed = {int(a) for a in re.findall(r"axis (\d+) alarm active", out)}
    assert alarmed, out                         # the demo's faults raise alarms
    assert set(mqtt) == {1, 2, 3, 4}              # every axis' state is retained
    assert all(ev["Retain"] for ev in got.values())     # a refresh: retained ones only
    # nobody acknowledged: the axes that went active, and only they, are unacknowledged
    assert {a for a, ev in got.items() if ev["AckedState/Id"] is False} == alarmed
    assert {a for a, body in mqtt.items() if body["acked"] is False} == alarmed
    assert ack == "BadUserAccessDenied"        # anonymous: read-only


def test_demo_scada_without_mosquitto_goes_on_with_opcua_only(tmp_path):
    port = free_port()
    demo = Demo(tmp_path, "--opcua-port", str(port), "--hold", "0",
                "--mosquitto", str(tmp_path / "no-mosquitto"))
    code, out = demo.finish(timeout=240)
    err = "".join(demo.stderr)
    assert code == 0, err[-3000:]
    (line,) = [x for x in err.splitlines() if "MQTT" in x]
    assert line == (f"pwmp demo: {tmp_path / 'no-mosquitto'}: no mosquitto binary "
                    "there: going on without MQTT")
    assert f"OPC UA: opc.tcp://127.0.0.1:{port}/pwmp" in err and SERVING in err
    assert "summary (alarms seen on the bus):" in out


@pytest.mark.parametrize("argv,reason", [
    (["--offline"], "--scada needs the bus"),
    (["--opcua-port", "BUSY"], "is not free"),
])
def test_demo_scada_bad_options_fail_before_fitting(tmp_path, argv, reason):
    import socket

    with socket.socket() as busy:
        busy.bind(("127.0.0.1", 0))
        busy.listen()
        argv = [str(busy.getsockname()[1]) if a == "BUSY" else a for a in argv]
        p = subprocess.run([sys.executable, "-m", "pwmp.cli", "demo", "--scada",
                            "--out", str(tmp_path), *argv], capture_output=True,
                           text=True, timeout=60, check=False)
    assert p.returncode == 2, p.stderr
    assert p.stderr.startswith("pwmp demo: ") and reason in p.stderr
    assert p.stderr.count("\n") == 1 and not (tmp_path / "train.csv.gz").exists()
