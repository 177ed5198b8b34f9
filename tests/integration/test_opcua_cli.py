"""``pwmp opcua`` and ``pwmp mqtt`` as processes: start, serve, dump, metrics, SIGINT.

The agent runtime (real detector, 3 axes, latching) runs in this process on the
in-process router; the bridge verbs run as subprocesses (as ``pwmp agent`` is tested),
are stopped with SIGINT and must exit 0. Bad options get ``pwmp VERB: reason``, exit 2.
"""

from __future__ import annotations

import asyncio
import os
import queue
import signal
import subprocess
import sys
import threading
import time
import urllib.request
from pathlib import Path

import pytest
import zenoh

pytest.importorskip("asyncua")
pytest.importorskip("prometheus_client")

from asyncua import Client, ua  # noqa: E402

sys.path.insert(0, str(Path(__file__).parent))
from _bridges import detector_agent, put_axis2, status_until  # noqa: E402
from conftest import STARTUP, WAIT, free_port, router_config  # noqa: E402

pytestmark = pytest.mark.network


@pytest.fixture
def agent(router_endpoint, client):
    runtime, session = detector_agent(router_endpoint, "r1")
    put_axis2(client, "r1", [0.0, 20.0, 0.0])       # axis 2: active, then latched
    status_until(client, "r1", lambda s: s["axes"][1]["latched"])
    yield runtime
    runtime.stop()
    session.close()


class Verb:
    """A ``pwmp`` verb as a subprocess; stdout and stderr lines in queues."""

    def __init__(self, *args):
        env = {**os.environ, "PYTHONUNBUFFERED": "1"}
        self.p = subprocess.Popen([sys.executable, "-m", "pwmp.cli", *args], env=env,
                                  stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        self.lines: queue.Queue = queue.Queue()
        self.errors: queue.Queue = queue.Queue()
        self.stderr: list[str] = []
        threading.Thread(target=self._read, args=(self.p.stdout, self.lines),
                         daemon=True).start()
        threading.Thread(target=self._read, args=(self.p.stderr, self.errors),
                         daemon=True).start()

    def _read(self, stream, lines):
        for line in stream:
            lines.put(line.rstrip("\n"))
            if stream is self.p.stderr:
                self.stderr.append(line)
        lines.put(None)                  # the stream ended: the process is gone

    def wait_line(self, text, timeout=STARTUP, stream="stdout"):
        """The first line containing ``text`` within ``timeout`` s; fails at once when
        the process ends without it (its stderr in the message)."""
        lines = self.lines if stream == "stdout" else self.errors
        end = time.monotonic() + timeout
        while True:
            try:
                line = lines.get(timeout=max(end - time.monotonic(), 1e-3))
            except queue.Empty:
                line = None
            if line is None:
                self.p.kill()
                pytest.fail(f"no line with {text!r} (exit code {self.p.poll()}); "
                            f"stderr: {''.join(self.stderr)[-2000:]}")
            if text in line:
                return line

    def interrupt(self) -> int:
        self.p.send_signal(signal.SIGINT)
        return self.p.wait(timeout=30)


def test_pwmp_opcua_serves_dumps_and_exports_metrics(router_endpoint, agent, tmp_path):
    url = f"opc.tcp://127.0.0.1:{free_port()}/pwmp"
    dump, port = tmp_path / "space.txt", free_port()
    verb = Verb("opcua", "--connect", router_endpoint, "--robots", "r1", "--endpoint", url,
                "--policy", "NoSecurity", "--allow-anonymous", "--dump", str(dump),
                "--metrics-port", str(port))
    try:
        verb.wait_line("metrics on")
        verb.wait_line("serving r1")
        verb.wait_line("address space written")
        text = dump.read_text()
        for line in ("AgentAlive (Variable) = True", "Axis2 (Object)", "Alarm (Object)",
                     "LatchedState (Variable) = 'Latched'", "ShelvingState (Object)",
                     "AckedState (Variable) = 'Unacknowledged'"):
            assert line in text, line

        async def anonymous():
            async with Client(url, timeout=30) as c:
                cond = await c.nodes.objects.get_child(["2:PWMP", "2:r1", "2:Axis2",
                                                        "2:Alarm"])
                retain = await (await cond.get_child("0:Retain")).read_value()
                with pytest.raises(ua.UaStatusCodeError) as exc:
                    await cond.call_method("0:Reset")
                return retain, ua.StatusCode(exc.value.code).name
        assert asyncio.run(anonymous()) == (True, "BadUserAccessDenied")
        body = urllib.request.urlopen(f"http://127.0.0.1:{port}/metrics",
                                      timeout=WAIT).read().decode()
        assert 'pwmp_agent_up{robot="r1"} 1.0' in body
        assert 'pwmp_alarm_latched{axis="2",robot="r1"} 1.0' in body
        assert 'pwmp_bridge_alarms_total{axis="2",robot="r1"}' in body or \
            "pwmp_bridge_total" in body
        assert 'pwmp_samples_processed_total{robot="r1"} 3.0' in body
    finally:
        assert verb.interrupt() == 0


@pytest.mark.parametrize("verb,args,reason", [
    ("opcua", ["--robots", "r1"], "no user may connect"),
    ("opcua", ["--robots", "r1", "--allow-anonymous", "--policy", "Basic128"],
     "security policies"),
    ("opcua", ["--robots", "r1", "--allow-anonymous"], "needs opcua.certificate"),
    ("mqtt", ["--robots", "r1", "--broker", "http://x"], "is not mqtt(s)://"),
    ("mqtt", ["--robots", "r1", "--topic", "pwmp/{robot}"], "needs {robot} and {axis}"),
    ("mqtt", [], "no robot to bridge"),
])
def test_bad_options_are_one_line_errors(router_endpoint, capsys, verb, args, reason):
    from pwmp.cli import main

    assert main([verb, "--connect", router_endpoint, *args]) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"pwmp {verb}: ") and reason in err and err.count("\n") == 1


ANONYMOUS = ("--policy", "NoSecurity", "--allow-anonymous")


@pytest.mark.parametrize("verb,args", [("opcua", ANONYMOUS), ("mqtt", ())])
def test_no_router_waits_then_fails_in_one_line(verb, args):
    nothing = f"tcp/127.0.0.1:{free_port()}"
    p = subprocess.run([sys.executable, "-m", "pwmp.cli", verb, "--robots", "r1",
                        "--connect", nothing, "--wait", "1", *args],
                       capture_output=True, text=True, timeout=60, stdin=subprocess.DEVNULL)
    assert p.returncode == 3, p.stderr
    lines = p.stderr.strip().splitlines()
    assert len(lines) == 2 and "Traceback" not in p.stderr, p.stderr
    assert lines[0] == f"pwmp {verb}: waiting up to 1 s for {nothing}"
    assert lines[1].startswith(f"pwmp {verb}: cannot open the zenoh session")


def test_a_bridge_started_before_its_router_waits_for_it():
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    url = f"opc.tcp://127.0.0.1:{free_port()}/pwmp"
    verb = Verb("opcua", "--connect", endpoint, "--robots", "r1", "--endpoint", url,
                "--wait", str(WAIT), *ANONYMOUS)
    try:
        verb.wait_line("waiting up to", stream="stderr")
        with zenoh.open(router_config(endpoint)):
            verb.wait_line("serving r1")
            assert verb.interrupt() == 0
    finally:
        if verb.p.poll() is None:
            verb.p.kill()
