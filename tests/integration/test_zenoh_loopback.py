"""The agent runtime on real zenoh sessions over 127.0.0.1 (in-process router).

Every wait is bounded (``WAIT``); synchronisation uses matching listeners, queues and
events, never sleeps. The pipeline is the ``ThresholdPipeline`` test fixture of
``conftest.py`` (alarm while ``|tau| > 10``).
"""

import json
import os
import queue
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import msgpack
import numpy as np
import pytest
import zenoh

from pwmp.agent import wire
from pwmp.agent.config import parse_config
from pwmp.agent.runtime import AgentRuntime

# the helpers live in conftest.py so that a subprocess agent can import the fixture
# pipeline too; --import-mode=importlib does not put this folder on sys.path
sys.path.insert(0, str(Path(__file__).parent))
from conftest import (
    STARTUP,
    WAIT,
    Collector,
    ThresholdPipeline,
    client_config,
    wait_matching,
)

pytestmark = pytest.mark.network

MSGPACK = zenoh.Encoding("application/msgpack")


def agent_config(endpoint, **agent):
    return parse_config({
        "agent": agent,
        "zenoh": {"mode": "client", "connect": [endpoint]},
        "detector": {"publish_period": 0.05},
        "robots": [{"name": "r1", "model": "unused.pwmp"}],
    }, check_files=False)


def wait_alive(observer, robot="r1"):
    """Block until the router knows the agent's declarations.

    The liveliness token is declared last on the agent's single link to the router,
    so once ``observer`` sees it, the subscribers and queryables are routed too.
    """
    events = queue.Queue()
    sub = observer.liveliness().declare_subscriber(
        f"robots/{robot}/agent/alive", lambda s: events.put(s.kind), history=True)
    try:
        assert events.get(timeout=WAIT) == zenoh.SampleKind.PUT
    finally:
        sub.undeclare()


class Agent:
    """An AgentRuntime on its own client session, recording its pipelines."""

    def __init__(self, endpoint, observer, pipeline_cls=ThresholdPipeline, **agent):
        self.cfg = agent_config(endpoint, **agent)
        self.pipelines = {}
        self.session = zenoh.open(client_config(endpoint))

        def factory(robot, cfg):
            self.pipelines[robot.name] = pipeline_cls()
            return self.pipelines[robot.name]
        self.runtime = AgentRuntime(self.cfg, factory).start(self.session)
        wait_alive(observer)

    def close(self):
        self.runtime.stop()
        self.session.close()


@pytest.fixture
def agent(router_endpoint, client):
    a = Agent(router_endpoint, client)
    yield a
    a.close()


def publisher(session, key):
    pub = session.declare_publisher(key, encoding=MSGPACK,
                                    congestion_control=zenoh.CongestionControl.BLOCK)
    assert wait_matching(pub), f"agent never subscribed to {key}"
    return pub


def get_all(session, selector):
    replies = list(session.get(selector, timeout=WAIT))
    assert all(r.ok is not None for r in replies), [r.err for r in replies]
    return [(str(r.ok.key_expr), bytes(r.ok.payload), str(r.ok.encoding))
            for r in replies]


def status(session, robot="r1"):
    (reply,) = get_all(session, f"robots/{robot}/agent/status")
    return wire.decode_output(reply[1], reply[2])


def status_until(session, pred, robot="r1"):
    """Query status until ``pred(status)`` holds (each query is a round trip through
    the agent's worker, so this waits on the agent, with a deadline)."""
    deadline = time.monotonic() + WAIT
    s = status(session, robot)
    while not pred(s) and time.monotonic() < deadline:
        s = status(session, robot)
    return s


def batch(t, tau_axis2, n=3):
    t = np.asarray(t, dtype=float)
    q = np.zeros((len(t), n))
    tau = np.ones((len(t), n))
    tau[:, 1] = tau_axis2
    return ({"t": t.tolist(), "q": q.tolist()}, {"t": t.tolist(), "tau": tau.tolist()})


def test_alarm_localisation_residuals_status_and_late_joiner(agent, client,
                                                             router_endpoint):
    seen = Collector()
    sub = client.declare_subscriber("robots/r1/**", seen)
    try:
        for key, pub in agent.runtime.publishers("r1").items():
            assert wait_matching(pub), key          # our subscriber reached the agent
        states_pub = publisher(client, "robots/r1/joint_states")
        torques_pub = publisher(client, "robots/r1/joint_torques")

        st, tq = batch(np.arange(10) * 1e-3, 1.0)                 # healthy
        states_pub.put(msgpack.packb(st))
        torques_pub.put(msgpack.packb(tq))
        st, tq = batch(10e-3 + np.arange(5) * 1e-3, 50.0)         # axis 2 over bound
        torques_pub.put(msgpack.packb(tq))                        # order must not matter
        states_pub.put(msgpack.packb(st))
        states_pub.put(b"\xc1")                                   # malformed
        states_pub.put(msgpack.packb({"t": 1.0, "q": [1.0]}))     # wrong axis count

        key, payload, enc, _ = seen.wait_for(lambda s: s[0].endswith("/alarms/axis2"))
        assert enc == "application/msgpack"
        alarm = wire.decode_output(payload)
        assert alarm["v"] == 1 and alarm["axis"] == 2 and alarm["kind"] == "active"
        assert alarm["t"] == pytest.approx(10e-3)
        _, payload, _, _ = seen.wait_for(lambda s: s[0].endswith("/localisation"))
        loc = wire.decode_output(payload)
        assert loc["faulty_axis"] == 2 and loc["active"] == [2]
        assert loc["ranking"][0] == {"axis": 2, "ratio": 5.0}
        _, payload, _, _ = seen.wait_for(lambda s: s[0].endswith("/residuals"))
        res = wire.decode_output(payload)
        assert len(res["M"]) == len(res["eta"]) == len(res["ratio"]) == 3

        s = status_until(client, lambda s: sum(s["samples"]["rejected"].values()) >= 2)
        assert s["robot"] == "r1" and s["model_id"] == "threshold-10"
        assert s["samples"]["in"] == {"state": 4, "torque": 2, "sample": 0}
        assert s["samples"]["joined"] == 15 and s["samples"]["processed"] == 15
        assert s["samples"]["rejected"] == {"malformed": 1, "wrong_axis_count": 1}
        assert s["samples"]["queue_overflow"] == 0
        assert s["uptime_s"] > 0 and s["lag_s"]["max"] >= 0
        assert [a["state"] for a in s["axes"]] == ["normal", "alarm", "normal"]

        # a late joiner asks for the current state of every axis
        with zenoh.open(client_config(router_endpoint)) as late:
            replies = sorted(get_all(late, "robots/r1/alarms/**"))
            assert [k for k, _, _ in replies] == [
                f"robots/r1/alarms/axis{a}" for a in (1, 2, 3)]
            states = [wire.decode_output(p) for _, p, _ in replies]
            assert [m["state"] for m in states] == ["normal", "alarm", "normal"]
            assert all(m["type"] == "state" and m["v"] == 1 for m in states)
            (one,) = get_all(late, "robots/r1/alarms/axis2")
            assert wire.decode_output(one[1])["axis"] == 2
        for pub in (states_pub, torques_pub):
            pub.undeclare()
    finally:
        sub.undeclare()


def test_joint_samples_gap_resets_the_pipeline(agent, client):
    pub = publisher(client, "robots/r1/joint_samples")
    t = np.concatenate([np.arange(3) * 1e-3, 5.0 + np.arange(3) * 1e-3])
    pub.put(msgpack.packb({"t": t.tolist(), "q": np.zeros((6, 3)).tolist(),
                           "tau": np.ones((6, 3)).tolist(),
                           "qd": np.zeros((6, 3)).tolist(), "seq": list(range(6))}))
    s = status_until(client, lambda s: s["samples"]["processed"] >= 6)
    assert s["samples"]["processed"] == 6 and s["samples"]["gaps"] == 1
    p = agent.pipelines["r1"]
    assert p.resets == 1 and [len(u[0]) for u in p.updates] == [3, 3]
    assert p.updates[0][1] is not None                 # qd passed through
    pub.undeclare()


def test_json_format_and_per_query_override(router_endpoint, client):
    a = Agent(router_endpoint, client, format="json")
    try:
        (reply,) = get_all(client, "robots/r1/agent/status")
        assert reply[2] == "application/json"
        assert json.loads(reply[1])["robot"] == "r1"
        (reply,) = get_all(client, "robots/r1/agent/status?format=msgpack")
        assert reply[2] == "application/msgpack"
        assert msgpack.unpackb(reply[1])["robot"] == "r1"
    finally:
        a.close()


def test_liveliness_token_follows_the_runtime(router_endpoint, client):
    events = queue.Queue()
    sub = client.liveliness().declare_subscriber(
        "robots/*/agent/alive", lambda s: events.put((str(s.key_expr), s.kind)),
        history=True)
    try:
        a = Agent(router_endpoint, client)
        assert events.get(timeout=WAIT) == ("robots/r1/agent/alive",
                                            zenoh.SampleKind.PUT)
        a.close()
        assert events.get(timeout=WAIT) == ("robots/r1/agent/alive",
                                            zenoh.SampleKind.DELETE)
    finally:
        sub.undeclare()


class BlockingPipeline(ThresholdPipeline):
    """Fixture: the first update blocks until ``release`` is set (a busy worker)."""

    entered = threading.Event()
    release = threading.Event()

    def update(self, t, q, tau, qd=None):
        if not self.updates:
            self.entered.set()
            self.release.wait(WAIT)
        return super().update(t, q, tau, qd)


def test_queue_overflow_is_counted_not_blocking(router_endpoint, client):
    a = Agent(router_endpoint, client, pipeline_cls=BlockingPipeline, queue_size=4)
    try:
        pub = publisher(client, "robots/r1/joint_samples")

        def msg(i):
            return msgpack.packb({"t": i * 1e-3, "q": [0.0] * 3, "tau": [1.0] * 3})
        pub.put(msg(0))
        assert BlockingPipeline.entered.wait(WAIT)
        for i in range(1, 21):
            pub.put(msg(i))
        counters = a.runtime._robots[0].counters
        deadline = time.monotonic() + WAIT
        while counters.get("in_sample") < 21 and time.monotonic() < deadline:
            threading.Event().wait(0.005)          # condition poll with a deadline
        assert counters.get("in_sample") == 21     # every callback returned at once
        BlockingPipeline.release.set()
        s = status(client)
        assert s["samples"]["queue_overflow"] > 0
        assert s["samples"]["processed"] + s["samples"]["queue_overflow"] <= 21
        pub.undeclare()
    finally:
        BlockingPipeline.release.set()
        a.close()


def test_agent_process_stops_cleanly_on_sigint(router_endpoint, client, tmp_path):
    (tmp_path / "agent.toml").write_text(
        f'[zenoh]\nmode = "client"\nconnect = ["{router_endpoint}"]\n'
        '[[robots]]\nname = "rp"\nmodel = "m.pwmp"\n')
    (tmp_path / "m.pwmp").write_bytes(b"unused by the fixture pipeline")
    here = Path(__file__).parent
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(
        [str(here), str(here.parents[1]), os.environ.get("PYTHONPATH", "")]))
    proc = subprocess.Popen(
        [sys.executable, "-m", "pwmp.cli.agent", "-c", str(tmp_path / "agent.toml"),
         "--pipeline-factory", "conftest:make_threshold_pipeline"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
    lines, alive, err = queue.Queue(), queue.Queue(), []
    threading.Thread(target=lambda: [(err.append(x), lines.put(x)) for x in proc.stderr],
                     daemon=True).start()
    token_sub = client.liveliness().declare_subscriber(
        "robots/rp/agent/alive", lambda s: alive.put(s.kind), history=True)
    try:
        end = time.monotonic() + STARTUP
        while (line := lines.get(timeout=max(end - time.monotonic(), 1e-3)).strip()) \
                != "pwmp-agent: ready":
            assert line.startswith("20"), line      # only log lines before it
        assert alive.get(timeout=WAIT) == zenoh.SampleKind.PUT
        assert status(client, "rp")["robot"] == "rp"
        proc.send_signal(signal.SIGINT)
        assert proc.wait(timeout=WAIT) == 0, "".join(err)
        assert proc.stdout.read() == ""                 # stdout is for data only
        assert alive.get(timeout=WAIT) == zenoh.SampleKind.DELETE
    finally:
        token_sub.undeclare()
        if proc.poll() is None:
            proc.kill()
            proc.wait(timeout=WAIT)


@pytest.mark.parametrize("subscribe", ["prefix", "auto"])
def test_robots_under_one_prefix_share_one_subscriber(router_endpoint, client,
                                                      subscribe):
    """``agent.subscribe = "prefix"`` (or "auto" with 8 robots): one input subscriber
    for the prefix; each robot's samples reach its own pipeline, a robot nobody
    configured is counted as ``unknown_robot``, and stopping leaves nothing declared."""
    names = [f"r{i}" for i in range(1, 9)]
    cfg = parse_config({
        "agent": {"subscribe": subscribe},
        "zenoh": {"mode": "client", "connect": [router_endpoint]},
        "detector": {"publish_period": 0.05},
        "robots": [{"name": n, "model": "unused.pwmp"} for n in names],
    }, check_files=False)
    pipelines = {}

    def factory(robot, _):
        pipelines[robot.name] = ThresholdPipeline()
        return pipelines[robot.name]
    session = zenoh.open(client_config(router_endpoint))
    runtime = AgentRuntime(cfg, factory).start(session)
    try:
        assert len(runtime._session_entities) >= 1
        assert all(not r.entities or all(
            "joint" not in str(getattr(e, "key_expr", "")) for e in r.entities)
            for r in runtime._robots)
        wait_alive(client, names[-1])
        pubs = {n: publisher(client, f"robots/{n}/joint_samples") for n in names}
        stranger = publisher(client, "robots/stranger/joint_samples")
        for k in range(5):
            for i, n in enumerate(names):
                pubs[n].put(msgpack.packb({"t": 0.004 * k, "q": [0.0] * 3,
                                           "tau": [float(i)] * 3, "seq": k}))
        stranger.put(msgpack.packb({"t": 0.0, "q": [0.0] * 3, "tau": [0.0] * 3}))
        s = status_until(client, lambda s: s["samples"]["processed"] == 5
                         and s["samples"]["unknown_robot"] == 1, robot=names[-1])
        assert s["samples"]["processed"] == 5 and s["samples"]["unknown_robot"] == 1
        assert s["errors"] == {"worker": 0, "shared_input": 0, "query_overflow": 0,
                               "reload_overflow": 0}
        for n in names:
            st = status_until(client, lambda s: s["samples"]["processed"] == 5, robot=n)
            assert st["samples"]["in"]["sample"] == 5 and st["samples"]["processed"] == 5
        for i, n in enumerate(names):     # each robot's rows in its own pipeline
            t = np.concatenate([u[0] for u in pipelines[n].updates])
            assert np.allclose(t, 0.004 * np.arange(5))
        for p in (*pubs.values(), stranger):
            p.undeclare()
    finally:
        runtime.stop()
        session.close()
    assert not runtime._session_entities


def test_a_failing_delivery_is_counted_and_the_shared_input_goes_on(
        router_endpoint, client, monkeypatch):
    """A bug in one robot's input handler costs that message (counted in
    ``errors.shared_input``, logged), not the shared subscriber: the other robot's
    samples still arrive."""
    original = AgentRuntime._input_handler

    def handler(self, idx, put=None):
        handle = original(self, idx, put)
        if self._robots[idx].cfg.name != "bad":
            return handle

        def broken(key, sample):
            raise RuntimeError("injected")
        return broken
    monkeypatch.setattr(AgentRuntime, "_input_handler", handler)
    cfg = parse_config({
        "agent": {"subscribe": "prefix"},
        "zenoh": {"mode": "client", "connect": [router_endpoint]},
        "robots": [{"name": "bad", "model": "unused.pwmp"},
                   {"name": "good", "model": "unused.pwmp"}],
    }, check_files=False)
    session = zenoh.open(client_config(router_endpoint))
    runtime = AgentRuntime(cfg, lambda r, c: ThresholdPipeline()).start(session)
    try:
        wait_alive(client, "good")
        bad = publisher(client, "robots/bad/joint_samples")
        good = publisher(client, "robots/good/joint_samples")
        for k in range(3):
            msg = msgpack.packb({"t": 0.004 * k, "q": [0.0] * 3, "tau": [0.0] * 3})
            bad.put(msg)
            good.put(msg)
        s = status_until(client, lambda s: s["samples"]["processed"] == 3
                         and s["errors"]["shared_input"] == 3, robot="good")
        assert s["samples"]["processed"] == 3 and s["errors"]["shared_input"] == 3
        bad.undeclare()
        good.undeclare()
    finally:
        runtime.stop()
        session.close()


class _Held(ThresholdPipeline):
    """Its first update waits (bounded) until released: the worker is busy while
    more input queues up behind it."""

    def __init__(self):
        super().__init__()
        self.entered, self.release = threading.Event(), threading.Event()

    def update(self, t, q, tau, qd=None):
        self.entered.set()
        assert self.release.wait(WAIT), "never released"
        return super().update(t, q, tau, qd)


def test_stop_works_off_what_was_received(router_endpoint, client):
    """SIGTERM while a backlog waits: every message the agent had received when
    stop() began reaches the pipeline before the worker ends."""
    held = _Held()
    cfg = parse_config({
        "agent": {"subscribe": "robot"},
        "zenoh": {"mode": "client", "connect": [router_endpoint]},
        "robots": [{"name": "r1", "model": "unused.pwmp"}],
    }, check_files=False)
    session = zenoh.open(client_config(router_endpoint))
    runtime = AgentRuntime(cfg, lambda r, c: held).start(session)
    try:
        wait_alive(client)
        pub = publisher(client, "robots/r1/joint_samples")

        def put(k):
            pub.put(msgpack.packb({"t": 0.004 * k, "q": [0.0] * 3, "tau": [0.0] * 3,
                                   "seq": k}))
        put(0)
        assert held.entered.wait(WAIT)               # the worker is in update 1
        for k in range(1, 20):                       # 19 more queue up behind it
            put(k)
        counters = runtime._robots[0].counters
        deadline = time.monotonic() + WAIT
        while counters.get("in_sample") < 20 and time.monotonic() < deadline:
            time.sleep(0.01)                          # polling a counter, bounded
        assert counters.get("in_sample") == 20        # all 20 received, 19 queued
        stopper = threading.Thread(target=runtime.stop)
        stopper.start()
        assert runtime._stop.wait(WAIT)    # stop() is past its undeclarations: the
        held.release.set()                 # worker's loop ends after this step
        stopper.join(3 * WAIT)
        assert not stopper.is_alive()
        assert runtime.worker.robots[0].counters.processed == 20
        assert runtime.counters.get("unprocessed_at_stop") == 0
        pub.undeclare()
    finally:
        held.release.set()
        runtime.stop()
        session.close()
