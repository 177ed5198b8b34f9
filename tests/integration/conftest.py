"""Loopback zenoh fixtures: an in-process router on a free 127.0.0.1 port.

The real model (``model_file``) and the faulty recording (``faulty``) are session
fixtures of ``tests/conftest.py``.

And :class:`ThresholdPipeline`, a *test fixture* pipeline with the interface of
``pwmp.models.core.pipeline.RobotPipeline`` (the ``Pipeline`` protocol; alarm when
``|tau| > bound``), so the runtime can be
tested before and independently of the real pipeline. It is importable by a subprocess
agent as ``conftest:make_threshold_pipeline`` with this folder on ``PYTHONPATH``.
"""

from __future__ import annotations

import json
import os
import queue
import signal
import socket
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field

import numpy as np
import pytest
import zenoh

from pwmp.agent.replay import wait_matching as _wait_matching

WAIT = 10.0
"""Upper bound of every wait in these tests (seconds); the happy path takes ms."""

STARTUP = 60.0
"""Upper bound for a ``pwmp`` subprocess to say it is ready (seconds): an interpreter,
numpy, zenoh and a model to load take a second or two alone, over ten on a loaded 2-core
machine, and the OPC UA server's standard address space more (asyncua)."""


def _ephemeral_low() -> int:
    try:
        with open("/proc/sys/net/ipv4/ip_local_port_range") as f:
            return int(f.read().split()[0])
    except (OSError, ValueError, IndexError):
        return 32768                     # Linux's default


_EPHEMERAL_LOW = _ephemeral_low()
_PORT_LOW = 20000
_handed_out: set[int] = set()


def _bindable(port: int) -> bool:
    with socket.socket() as s:
        try:
            s.bind(("127.0.0.1", port))
        except OSError:
            return False
    return True


def free_port() -> int:
    """A TCP port of 127.0.0.1 that is free now, below the kernel's ephemeral range and
    never handed out twice by this process.

    ``bind(0)`` gives an ephemeral port: released again, the next outgoing connection
    (any zenoh, MQTT or OPC UA client of the machine) may take it as its source port
    before the server under test binds it. The scan starts at an offset of the pid, so
    test sessions running side by side do not walk the same ports.
    """
    span = _EPHEMERAL_LOW - _PORT_LOW
    if span < 1000:                      # an unusual range: the kernel's choice
        with socket.socket() as s:
            s.bind(("127.0.0.1", 0))
            return s.getsockname()[1]
    start = (os.getpid() * 7919) % span
    for k in range(span):
        port = _PORT_LOW + (start + len(_handed_out) + k) % span
        if port not in _handed_out and _bindable(port):
            _handed_out.add(port)
            return port
    raise RuntimeError(f"no free port in {_PORT_LOW}..{_EPHEMERAL_LOW - 1}")


def router_config(endpoint: str) -> zenoh.Config:
    return zenoh.Config.from_json5(json.dumps({
        "mode": "router",
        "listen": {"endpoints": [endpoint]},
        "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": False}},
    }))


def client_config(endpoint: str) -> zenoh.Config:
    cfg = zenoh.Config()
    cfg.insert_json5("mode", '"client"')
    cfg.insert_json5("connect/endpoints", json.dumps([endpoint]))
    cfg.insert_json5("scouting/multicast/enabled", "false")
    return cfg


@pytest.fixture(scope="module")
def router_endpoint():
    """Open a router in this process on tcp/127.0.0.1:<free port>; yield its endpoint."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    with zenoh.open(router_config(endpoint)):
        yield endpoint


@pytest.fixture
def client(router_endpoint):
    """A client session connected to the router, closed after the test."""
    with zenoh.open(client_config(router_endpoint)) as session:
        yield session


class Collector:
    """Subscriber callback target: a queue plus helpers with bounded waits."""

    def __init__(self):
        self.q: queue.Queue = queue.Queue()

    def __call__(self, sample: zenoh.Sample) -> None:
        self.q.put((str(sample.key_expr), bytes(sample.payload), str(sample.encoding),
                    sample.kind))

    def get(self, timeout: float = WAIT):
        return self.q.get(timeout=timeout)

    def wait_for(self, pred, timeout: float = WAIT):
        """First item satisfying ``pred``; raises ``queue.Empty`` after ``timeout``."""
        import time

        end = time.monotonic() + timeout
        while True:
            item = self.q.get(timeout=max(end - time.monotonic(), 1e-3))
            if pred(item):
                return item


def wait_matching(publisher: zenoh.Publisher, timeout: float = WAIT) -> bool:
    """Block until ``publisher`` has a matching subscriber (Event set by a listener)."""
    return _wait_matching(publisher, timeout)


# --------------------------------------------------------------------------- fixture pipeline


@dataclass(frozen=True)
class _State:
    condition: str = "normal"
    since: float | None = None

    def to_dict(self):
        return {"state": self.condition, "since": self.since}


@dataclass(frozen=True)
class _Alarm:
    axis: int
    t: float
    kind: str
    ratio: float

    def to_dict(self):
        return {"type": "alarm", "axis": self.axis, "t": self.t, "kind": self.kind,
                "state": "alarm" if self.kind == "active" else "normal",
                "ratio": self.ratio}


@dataclass(frozen=True)
class _Localisation:
    t: float
    faulty_axis: int | None
    active: list
    ranking: list

    def to_dict(self):
        return {"type": "localisation", "t": self.t, "faulty_axis": self.faulty_axis,
                "active": self.active, "ranking": self.ranking}


@dataclass
class _Out:
    t: np.ndarray
    M: np.ndarray
    ratio: np.ndarray
    eta: np.ndarray
    in_domain: np.ndarray
    events: list = field(default_factory=list)


class ThresholdPipeline:
    """Test fixture: axis S (1-based) is in alarm while ``|tau_S| > bound``.

    ``M = |tau|``, ``eta = bound``, ``ratio = M / eta``; samples with ``|q| > q_max``
    are out of domain. Records every ``update`` and ``reset`` call for assertions.
    """

    unmonitored_axes = ()       # every axis watched

    def __init__(self, n_axes: int = 3, bound: float = 10.0, q_max: float = 100.0):
        self.n_axes, self.model_id = n_axes, f"threshold-{bound:g}"
        self.eta = np.full(n_axes, float(bound))
        self.q_max = q_max
        self.states = [_State() for _ in range(n_axes)]
        self.updates: list[tuple] = []
        self.resets = 0

    def reset(self) -> None:
        self.resets += 1

    def update(self, t, q, tau, qd=None) -> _Out:
        self.updates.append((np.array(t), None if qd is None else np.array(qd)))
        M = np.abs(tau)
        ratio = M / self.eta
        events = []
        for k in range(t.shape[0]):
            changed = False
            for a in range(self.n_axes):
                alarm = ratio[k, a] > 1.0
                if alarm != (self.states[a].condition == "alarm"):
                    self.states[a] = _State("alarm" if alarm else "normal", float(t[k]))
                    events.append(_Alarm(a + 1, float(t[k]),
                                         "active" if alarm else "cleared",
                                         float(ratio[k, a])))
                    changed = True
            if changed:
                active = [a + 1 for a in range(self.n_axes)
                          if self.states[a].condition == "alarm"]
                order = np.argsort(-ratio[k])
                ranking = [[int(a) + 1, float(ratio[k, a])] for a in order]
                faulty = max(active, key=lambda s: ratio[k, s - 1]) if active else None
                events.append(_Localisation(float(t[k]), faulty, active, ranking))
        return _Out(t=t, M=M, ratio=ratio, eta=self.eta,
                    in_domain=np.abs(q) <= self.q_max, events=events)


def make_threshold_pipeline(robot, cfg) -> ThresholdPipeline:
    """Pipeline factory for ``AgentRuntime`` / ``--pipeline-factory``."""
    return ThresholdPipeline()


class DetectorPipeline:
    """Test fixture on the real :class:`pwmp.models.core.detector.Detector` (state machine,
    latching, ack/reset, localisation): the residual of axis S is ``|tau_S|``, a window
    of one sample, η = ``bound``. For the agent's operator commands."""

    def __init__(self, n_axes: int = 3, bound: float = 10.0, latching: bool = True):
        from pwmp.models.core.detector import AlarmParams, Detector
        from pwmp.models.core.metrics import make_metric

        self.n_axes, self.model_id = n_axes, f"detector-{bound:g}"
        self.detector = Detector(n_axes, [make_metric("mean", 1) for _ in range(n_axes)],
                                 np.full(n_axes, float(bound)),
                                 AlarmParams(latching=latching, off_delay=0.0,
                                             clear_ratio=0.8))  # immediate clears

    @property
    def states(self):
        return self.detector.states

    @property
    def unmonitored_axes(self):
        return self.detector.unmonitored_axes

    def reset(self) -> None:
        self.detector.reset_buffers()

    def update(self, t, q, tau, qd=None):
        out = self.detector.update(t, [np.abs(tau[:, a:a + 1])
                                       for a in range(self.n_axes)])
        return _Out(out.t, out.M, out.ratio, self.detector.eta, out.in_domain,
                    list(out.events))

    def ack(self, axis, t):
        return self.detector.ack(axis, t)

    def reset_alarm(self, axis, t):
        return self.detector.reset(axis, t)


# --------------------------------------------------------------------------- processes


class Proc:
    """A ``pwmp`` subprocess whose stdout and stderr lines arrive on one queue (its
    "ready" line is on stderr, data on stdout); :meth:`interrupt` returns stderr."""

    def __init__(self, *argv):
        self.p = subprocess.Popen([sys.executable, "-m", "pwmp.cli", *argv],
                                  stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                  stdin=subprocess.DEVNULL, text=True)
        self.lines: queue.Queue = queue.Queue()
        self.err: list[str] = []
        self._ended = 0                  # streams at their end (None on the queue)
        threading.Thread(target=self._read, args=(self.p.stdout,), daemon=True).start()
        self._err_reader = threading.Thread(target=self._read, args=(self.p.stderr,),
                                            daemon=True)
        self._err_reader.start()

    def _read(self, stream):
        for line in stream:
            if stream is self.p.stderr:
                self.err.append(line)
            self.lines.put(line)
        self.lines.put(None)

    def expect(self, text, timeout=WAIT):
        """The first line containing ``text`` within ``timeout`` s (``queue.Empty``
        after it); fails at once when the process ends without it."""
        end = time.monotonic() + timeout
        while True:
            line = self.lines.get(timeout=max(end - time.monotonic(), 1e-3))
            if line is None:
                self._ended += 1
                if self._ended == 2:
                    pytest.fail(f"no line with {text!r}: exit code {self.p.wait(WAIT)}; "
                                f"stderr: {''.join(self.err)[-2000:]}")
            elif text in line:
                return line

    def interrupt(self):
        self.p.send_signal(signal.SIGINT)
        rc = self.p.wait(timeout=WAIT)
        self._err_reader.join(timeout=WAIT)     # stderr ends with the process
        return rc, "".join(self.err)

    def kill(self):
        if self.p.poll() is None:
            self.p.kill()
            self.p.wait(timeout=WAIT)
