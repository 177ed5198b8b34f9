"""Fault (b) and (d) on a real agent process: SIGKILL and restart, SIGHUP reload.

The agent runs as ``python -m pwmp.cli.agent -c agent.toml`` connected (client mode) to
an in-process router on 127.0.0.1; its pipeline is :class:`DerivativePipeline`, a
fixture with the real :class:`pwmp.models.core.detector.Detector` (so the alarm states are the
real ``AxisAlarmState``, latching included) fed by a one-sample derivative buffer.
Its "model file" is a small JSON document (``{"bound": 5.0}``), so a restart and a
reload cost milliseconds; the real model file's reload is in ``test_faults_runtime``.

Also the shared helpers of the ``test_faults_*`` modules.
"""

from __future__ import annotations

import hashlib
import json
import os
import queue
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path
from types import SimpleNamespace

import msgpack
import numpy as np
import pytest
import zenoh

sys.path.insert(0, str(Path(__file__).parent))
from conftest import STARTUP, WAIT, Collector, wait_matching

from pwmp.agent import wire
from pwmp.models.core.errors import ModelFileError

ROOT = Path(__file__).parents[2]
HERE = Path(__file__).parent
DT = 0.004
"""250 Hz, the robots' rate."""
MSGPACK = zenoh.Encoding("application/msgpack")


# --------------------------------------------------------------------------- fixture pipeline


class DerivativePipeline:
    """Axis S is in alarm while ``|q̇_S| > bound``, q̇ by backward difference.

    The previous sample is the *derivative buffer*: :meth:`reset` empties it (the first
    sample after a reset is out of domain, as during the real stencil's warm-up) and
    keeps the alarm states, exactly like ``RobotPipeline.reset``. A discontinuity in q
    that is not preceded by a reset therefore raises a (false) alarm.
    """

    def __init__(self, bound: float = 5.0, n_axes: int = 3, latching: bool = False,
                 model_id: str = "derivative"):
        from pwmp.models.core.detector import AlarmParams, Detector
        from pwmp.models.core.metrics import make_metric

        self.n_axes, self.model_id, self.bound = n_axes, model_id, bound
        self.detector = Detector(n_axes, [make_metric("mean", 1) for _ in range(n_axes)],
                                 [bound] * n_axes,
                                 AlarmParams(latching=latching, off_delay=0.0,
                                             clear_ratio=0.8),  # immediate clears
                                 model_id=model_id)
        self._prev: tuple[float, np.ndarray] | None = None
        self.events: list = []
        self.resets = 0
        self.rows = 0

    @property
    def states(self):
        return self.detector.states

    @property
    def unmonitored_axes(self):
        return self.detector.unmonitored_axes

    def reset(self) -> None:
        self._prev = None
        self.resets += 1
        self.detector.reset_buffers()

    def update(self, t, q, tau, qd=None):
        t, q = np.asarray(t, float), np.asarray(q, float)
        if self._prev is None:
            tt, qq = t, q
            v = np.vstack([np.full((1, self.n_axes), np.nan),
                           np.diff(qq, axis=0) / np.diff(tt)[:, None]])
        else:
            tt = np.concatenate([[self._prev[0]], t])
            qq = np.vstack([self._prev[1], q])
            v = np.diff(qq, axis=0) / np.diff(tt)[:, None]
        self._prev = (float(t[-1]), q[-1].copy())
        out = self.detector.update(t, [np.abs(v[:, a:a + 1]) for a in range(self.n_axes)])
        self.events += out.events
        self.rows += t.shape[0]
        return SimpleNamespace(t=out.t, M=out.M, ratio=out.ratio, in_domain=out.in_domain,
                               eta=self.detector.eta, events=list(out.events))


def make_detector_pipeline(robot, cfg) -> DerivativePipeline:
    """Pipeline factory (``--pipeline-factory test_faults_restart:make_detector_pipeline``):
    reads the robot's "model file" ``{"bound": b, "n_axes": n}``; anything else is a
    :class:`ModelFileError`, as a corrupted real model file is."""
    data = Path(robot.model).read_bytes()
    try:
        doc = json.loads(data)
        bound, n_axes = float(doc["bound"]), int(doc.get("n_axes", 3))
    except (ValueError, KeyError, TypeError, UnicodeDecodeError) as exc:
        raise ModelFileError(robot.model, f"not a test model ({type(exc).__name__})") \
            from None
    return DerivativePipeline(bound, n_axes, cfg.detector.latching,
                              hashlib.sha256(data).hexdigest()[:12])


# --------------------------------------------------------------------------- helpers


def ramp(t0: float, n: int, q0, v) -> tuple[np.ndarray, np.ndarray]:
    """``n`` samples from ``t0`` at 250 Hz, q moving from ``q0`` at velocity ``v``."""
    t = t0 + np.arange(n) * DT
    q = np.asarray(q0, float)[None, :] + (t - t0)[:, None] * np.asarray(v, float)[None, :]
    return t, q


def samples_msg(t, q) -> bytes:
    return msgpack.packb({"t": np.asarray(t).tolist(), "q": np.asarray(q).tolist(),
                          "tau": np.zeros_like(q).tolist()})


def publisher(session, key="robots/r1/joint_samples"):
    pub = session.declare_publisher(key, encoding=MSGPACK,
                                    congestion_control=zenoh.CongestionControl.BLOCK)
    assert wait_matching(pub), f"the agent never subscribed to {key}"
    return pub


def status(session, robot="r1", timeout=WAIT) -> dict | None:
    replies = [r.ok for r in session.get(f"robots/{robot}/agent/status", timeout=timeout)
               if r.ok is not None]
    if not replies:
        return None
    return wire.decode_output(bytes(replies[0].payload), str(replies[0].encoding))


def status_until(session, pred, robot="r1", timeout=WAIT) -> dict:
    """Query status until ``pred`` holds; each query is a round trip through the
    agent's worker, so this waits on the agent, with a deadline."""
    deadline = time.monotonic() + timeout
    while True:
        s = status(session, robot)
        if s is not None and pred(s):
            return s
        if time.monotonic() > deadline:
            raise AssertionError(f"status never satisfied the condition: {s}")


def saved_states(session, path: Path, pred, robot="robots/r1", timeout=WAIT) -> dict:
    """The state file once ``pred(robot's entry)`` holds (or at the deadline): written
    with temp file + ``os.replace``, so every read sees one whole document."""
    deadline = time.monotonic() + timeout
    while True:
        doc = json.loads(path.read_text())
        if pred(doc["robots"][robot]) or time.monotonic() > deadline:
            return doc
        status(session)                   # a round trip through the agent's worker


def states_seen(collector: Collector, axes=(1, 2, 3), timeout=WAIT) -> dict[int, dict]:
    """Collect ``"type": "state"`` messages until every axis was seen."""
    seen: dict[int, dict] = {}
    deadline = time.monotonic() + timeout
    while set(axes) - set(seen):
        _key, payload, enc, _ = collector.get(max(deadline - time.monotonic(), 1e-3))
        msg = wire.decode_output(payload, enc)
        if msg.get("type") == "state":
            seen[msg["axis"]] = msg
    return seen


def alarm_events(collector: Collector, kind: str, axis: int, timeout=WAIT) -> dict:
    def pred(item):
        msg = wire.decode_output(item[1], item[2])
        return msg.get("kind") == kind and msg.get("axis") == axis
    return wire.decode_output(*collector.wait_for(pred, timeout)[1:3])


# --------------------------------------------------------------------------- process


class AgentProcess:
    """``python -m pwmp.cli.agent -c cfg`` with stdout read by a thread."""

    def __init__(self, config: Path):
        env = dict(os.environ, PYTHONPATH=os.pathsep.join(
            [str(HERE), str(ROOT), os.environ.get("PYTHONPATH", "")]))
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "pwmp.cli.agent", "-c", str(config),
             "--pipeline-factory", "test_faults_restart:make_detector_pipeline",
             "--log-level", "INFO"],
            cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
            text=True)
        self.lines: queue.Queue = queue.Queue()
        self.log: list[str] = []
        threading.Thread(target=self._read, daemon=True).start()

    def _read(self):
        for line in self.proc.stdout:
            self.log.append(line)
            self.lines.put(line)

    def wait_ready(self):
        deadline = time.monotonic() + STARTUP
        while True:
            line = self.lines.get(timeout=max(deadline - time.monotonic(), 1e-3))
            if "pwmp-agent: ready" in line:
                return

    def kill(self):
        self.proc.send_signal(signal.SIGKILL)
        self.proc.wait(WAIT)

    def stop(self):
        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(WAIT)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(WAIT)


def write_config(folder: Path, endpoint: str, model: Path, state: Path) -> Path:
    cfg = folder / "agent.toml"
    cfg.write_text(f"""
[agent]
state_file = "{state}"
[zenoh]
mode = "client"
connect = ["{endpoint}"]
[detector]
latching = true
publish_period = 0.05
[[robots]]
name = "r1"
model = "{model}"
""")
    return cfg


@pytest.mark.network
def test_sigkill_restart_keeps_model_and_latched_alarm_sighup_reload(
        tmp_path, router_endpoint, client):
    model = tmp_path / "r1.model.json"
    model.write_text(json.dumps({"bound": 5.0}))
    state = tmp_path / "agent-state.json"
    cfg = write_config(tmp_path, router_endpoint, model, state)
    scada = Collector()
    sub = client.declare_subscriber("robots/r1/alarms/**", scada)
    alive: queue.Queue = queue.Queue()
    live = client.liveliness().declare_subscriber(
        "robots/r1/agent/alive", lambda s: alive.put(s.kind), history=True)
    agent = AgentProcess(cfg)
    try:
        agent.wait_ready()
        assert alive.get(timeout=WAIT) == zenoh.SampleKind.PUT
        pub = publisher(client)
        # axis 2 moves at 10 rad/s (> 5) for 0.2 s, then stops: active, cleared, latched
        t, q = ramp(0.0, 50, [0, 0, 0], [0, 0, 0])
        pub.put(samples_msg(t, q))
        t, q = ramp(50 * DT, 50, [0, 0, 0], [0, 10.0, 0])
        pub.put(samples_msg(t, q))
        t, q = ramp(100 * DT, 50, q[-1], [0, 0, 0])
        pub.put(samples_msg(t, q))
        alarm_events(scada, "active", 2)
        assert alarm_events(scada, "cleared", 2)["latched"] is True
        before = status_until(client, lambda s: s["samples"]["processed"] == 150
                              and s["state_file"]["saves"] >= 1
                              and s["axes"][1]["latched"])
        # the persister writes the latest states after the step that changed them (a
        # status reply of that step can already count an earlier save): wait for the
        # file, each poll a round trip through the agent, with a deadline
        saved = saved_states(client, state, lambda d: d["axes"][1]["latched"])
        assert saved["robots"]["robots/r1"]["axes"][1]["latched"] is True

        agent.kill()                                   # no clean-up of any kind
        assert alive.get(timeout=WAIT) == zenoh.SampleKind.DELETE
        agent = AgentProcess(cfg)
        agent.wait_ready()
        assert alive.get(timeout=WAIT) == zenoh.SampleKind.PUT   # announces itself
        states = states_seen(scada)                    # SCADA learns the states
        assert states[2]["latched"] is True and states[2]["state"] == "normal"
        assert not states[1]["latched"] and not states[3]["latched"]
        after = status(client)
        assert after["model_id"] == before["model_id"]          # same model
        assert after["state_file"]["restored_axes"] == 3
        assert after["axes"][1]["latched"] is True

        # SIGHUP with a corrupted file: refused, counted, the old model keeps running
        model.write_bytes(b'{"bound": 5.0')
        agent.proc.send_signal(signal.SIGHUP)
        s = status_until(client, lambda s: s["model"]["reload_rejected"]["unreadable"])
        assert s["model_id"] == before["model_id"] and s["model"]["reloads"] == 0
        assert "not a test model" in s["model"]["last_reload_error"]
        # an incompatible one (other axis count): refused under its own reason
        model.write_text(json.dumps({"bound": 5.0, "n_axes": 2}))
        agent.proc.send_signal(signal.SIGHUP)
        s = status_until(client, lambda s: s["model"]["reload_rejected"]["incompatible"])
        assert s["model_id"] == before["model_id"]
        # a good one: swapped, the latched alarm carried over, data keep flowing
        model.write_text(json.dumps({"bound": 6.0}))
        agent.proc.send_signal(signal.SIGHUP)
        s = status_until(client, lambda s: s["model"]["reloads"] == 1)
        assert s["model_id"] != before["model_id"] and s["axes"][1]["latched"] is True
        t, q = ramp(1.0, 50, [0, 0, 0], [0, 0, 0])
        pub.put(samples_msg(t, q))
        s = status_until(client, lambda s: s["samples"]["processed"] == 50)
        assert s["samples"]["pipeline_errors"] == 0
        pub.undeclare()
    finally:
        agent.stop()
        live.undeclare()
        sub.undeclare()
    assert agent.proc.returncode == 0, "".join(agent.log)
