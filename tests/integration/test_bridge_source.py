"""The bridges' zenoh side (``AgentSource``) sees the agent's messages in the order the
agent published them, across keys: an alarm and the localisation that follows it are two
keys (two subscribers), and a bridge that folded them in another order would announce a
localisation before the alarm it localises (OPC UA: an inactive condition "localised
axis 1"; MQTT: the localisation topic before the axis topic)."""

from __future__ import annotations

import queue
import sys
from pathlib import Path

import pytest
import zenoh

sys.path.insert(0, str(Path(__file__).parent))
from conftest import WAIT, client_config, wait_matching  # noqa: E402

from pwmp.agent import wire  # noqa: E402
from pwmp.agent.bridges.source import AgentSource  # noqa: E402

pytestmark = pytest.mark.network

N = 300         # alarm/localisation pairs: the order of a few could be luck


def test_alarms_and_localisations_keep_the_published_order(router_endpoint, client):
    changes: queue.Queue = queue.Queue()
    source = AgentSource(["r1"], timeout=WAIT)
    source.add_listener(changes.put)
    with zenoh.open(client_config(router_endpoint)) as session:
        source.start(session)
        try:
            # the probe (no agent: "gone") comes first; every later change is ours
            assert changes.get(timeout=WAIT).what == "alive"
            pubs = {k: client.declare_publisher(
                        f"robots/r1/{k}", encoding=zenoh.Encoding(wire.MSGPACK),
                        congestion_control=zenoh.CongestionControl.BLOCK,
                        reliability=zenoh.Reliability.RELIABLE,
                        priority=zenoh.Priority.DATA_HIGH)    # as the agent's
                    for k in ("alarms/axis1", "localisation")}
            for pub in pubs.values():
                assert wait_matching(pub)
            for k in range(N):              # every message changes the view
                active = k % 2 == 0
                pubs["alarms/axis1"].put(wire.encode(
                    {"type": "alarm", "axis": 1, "t": float(k),
                     "kind": "active" if active else "cleared",
                     "condition": "active" if active else "normal"}))
                pubs["localisation"].put(wire.encode(
                    {"type": "localisation", "t": float(k),
                     "faulty_axis": 1 if active else None,
                     "active": [1] if active else []}))
            got = [changes.get(timeout=WAIT) for _ in range(2 * N)]
        finally:
            source.stop()
    order, want = [c.what for c in got], ["alarm", "localisation"] * N
    wrong = sum(a != b for a, b in zip(order, want))
    assert order == want, f"{wrong} of {2 * N} changes out of the published order"
    # each localisation's view holds the alarm it follows
    assert all(c.view.axis(1).active == (c.view.faulty_axis == 1)
               for c in got if c.what == "localisation")
