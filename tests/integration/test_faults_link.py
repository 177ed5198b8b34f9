"""Fault (a): the zenoh router restarts; the link is down for several seconds.

The router is a session of this process on 127.0.0.1:<free port>; it is closed and a
new one opened on the same port. The agent (client mode) must reconnect by itself,
count the outage, reset its derivative buffers across it (the robot moved while the
link was down: without a reset the jump in q is a huge q̇, a false alarm), and
publish every axis' current state again so that SCADA converges.
"""

from __future__ import annotations

import sys
import threading
from pathlib import Path

import numpy as np
import pytest
import zenoh

sys.path.insert(0, str(Path(__file__).parent))
from conftest import (
    WAIT,
    Collector,
    client_config,
    free_port,
    router_config,
    wait_matching,
)
from test_faults_restart import (
    DT,
    DerivativePipeline,
    alarm_events,
    publisher,
    ramp,
    samples_msg,
    states_seen,
    status_until,
)

from pwmp.agent.config import parse_config
from pwmp.agent.runtime import AgentRuntime

pytestmark = pytest.mark.network

OUTAGE_S = 3.0
"""How long the router stays down: the fault's duration, not a synchronisation."""


def kinds(pipe) -> list[tuple[int, str]]:
    """The alarm events (not localisations) the pipeline produced."""
    return [(e.axis, e.kind) for e in pipe.events if hasattr(e, "kind")]


@pytest.mark.parametrize("time_gap", [False, True],
                         ids=["timeline-continuous", "timeline-jumps"])
def test_router_restart_reconnects_resets_and_republishes(time_gap):
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    cfg = parse_config({"zenoh": {"mode": "client", "connect": [endpoint]},
                        "detector": {"latching": True, "publish_period": 0.05},
                        "robots": [{"name": "r1", "model": "unused"}]},
                       check_files=False)
    pipe = DerivativePipeline(latching=True)
    router = zenoh.open(router_config(endpoint))
    agent_s = zenoh.open(client_config(endpoint))
    scada_s = zenoh.open(client_config(endpoint))
    robot_s = zenoh.open(client_config(endpoint))
    runtime = AgentRuntime(cfg, lambda r, c: pipe).start(agent_s)
    scada = Collector()
    sub = scada_s.declare_subscriber("robots/r1/alarms/**", scada)
    try:
        assert runtime.wait_link(True, WAIT)
        for key, pub in runtime.publishers("r1").items():
            if "/alarms/" in key:
                assert wait_matching(pub), key
        pub = publisher(robot_s)
        # healthy, then axis 2 too fast (a real alarm), then still: latched on axis 2
        t, q = ramp(0.0, 100, [0, 0, 0], [0.5, 0, 0])
        pub.put(samples_msg(t, q))
        t, q = ramp(100 * DT, 25, q[-1] + [0.5 * DT, 0, 0], [0.5, 10.0, 0])
        pub.put(samples_msg(t, q))
        t, q = ramp(125 * DT, 100, q[-1] + [0.5 * DT, 0, 0], [0.5, 0, 0])
        pub.put(samples_msg(t, q))
        alarm_events(scada, "active", 2)
        alarm_events(scada, "cleared", 2)
        status_until(scada_s, lambda s: s["samples"]["processed"] == 225)
        assert kinds(pipe) == [(2, "active"), (2, "cleared")]      # nothing else
        t_last, q_last = float(t[-1]), q[-1]

        router.close()                                          # the fault
        assert runtime.wait_link(False, WAIT), "the agent never saw the link drop"
        threading.Event().wait(OUTAGE_S)                        # its duration
        assert not runtime.link_status()["up"]
        router = zenoh.open(router_config(endpoint))            # same port
        assert runtime.wait_link(True, 3 * WAIT), "the agent did not reconnect"

        # SCADA converges: every axis' current state, axis 2 still latched
        states = states_seen(scada, timeout=3 * WAIT)
        assert states[2]["latched"] is True and states[2]["state"] == "normal"
        assert [states[a]["state"] for a in (1, 3)] == ["normal", "normal"]

        # the robot moved 1 rad on every axis during the outage; its clock either
        # continued (samples timestamped on arrival) or jumped by the outage
        pub = publisher(robot_s)
        t0 = t_last + (OUTAGE_S if time_gap else DT)
        t, q = ramp(t0, 250, q_last + 1.0, [0.5, 0, 0])
        pub.put(samples_msg(t, q))
        s = status_until(scada_s, lambda s: s["samples"]["processed"] == 475)
        link = s["link"]
        assert link["drops"] == 1 and link["reconnects"] == 1 and link["up"]
        assert link["down_s"] >= OUTAGE_S
        assert s["samples"]["link_resets"] == 1          # buffers reset across it
        assert s["samples"]["gaps"] == (1 if time_gap else 0)
        # no false alarm from the discontinuity; nothing lost that reached the agent
        assert kinds(pipe) == [(2, "active"), (2, "cleared")]
        assert pipe.rows == 475 and s["samples"]["pipeline_errors"] == 0
        assert s["samples"]["queue_overflow"] == 0
        assert all(v == 0 for r in s["samples"]["dropped"].values() for v in r.values())
        pub.undeclare()
    finally:
        sub.undeclare()
        runtime.stop()
        for sess in (robot_s, scada_s, agent_s, router):
            sess.close()


def test_without_the_reset_the_jump_is_a_false_alarm():
    """The check above can fail: the same jump fed without a reset raises an alarm."""
    pipe = DerivativePipeline()
    t, q = ramp(0.0, 100, [0, 0, 0], [0.5, 0, 0])
    pipe.update(t, q, np.zeros_like(q))
    t2, q2 = ramp(float(t[-1]) + DT, 100, q[-1] + 1.0, [0.5, 0, 0])
    out = pipe.update(t2, q2, np.zeros_like(q2))
    assert any(e.kind == "active" for e in out.events)
