"""CDR JointState over a real zenoh session on 127.0.0.1 (in-process router), under the
zenoh-bridge-ros2dds and the rmw_zenoh key layouts, joints shuffled: a subscriber with
:class:`pwmp.agent.ros2.Ros2Input` decodes and joins them; DiagnosticArray goes back."""

from __future__ import annotations

import queue
import sys
from pathlib import Path

import numpy as np
import pytest
import zenoh

pytest.importorskip("rosbags")

sys.path.insert(0, str(Path(__file__).parent))     # --import-mode=importlib
from conftest import WAIT, client_config, wait_matching  # noqa: E402

from pwmp.agent.ros2 import CDR, Diagnostics, Ros2Input, parse_input  # noqa: E402
from pwmp.models.io import ros2msg  # noqa: E402

pytestmark = pytest.mark.network

JOINTS = ("j_a", "j_b", "j_c", "j_d")
T0 = 1_765_000_000_000_000_000


def _drain(q: queue.Queue, n: int) -> list:
    """``n`` items, each within WAIT seconds (bounded, event-driven by the queue)."""
    return [q.get(timeout=WAIT) for _ in range(n)]


@pytest.mark.parametrize("layout", ["bridge", "rmw_zenoh"])
def test_joint_states_over_zenoh(router_endpoint, layout):
    settings = parse_input({"format": "ros2-jointstate", "layout": layout,
                            "namespace": "cell1/r7"}, list(JOINTS), "r7")
    rng = np.random.default_rng(11)
    k = 60
    q, qd, tau = (rng.normal(size=(k, 4)) for _ in range(3))
    inbox: queue.Queue = queue.Queue()
    with zenoh.open(client_config(router_endpoint)) as sub_session, \
            zenoh.open(client_config(router_endpoint)) as pub_session:
        # the callback only copies: decoding is the worker's (below)
        sub = sub_session.declare_subscriber(
            settings.input_key, lambda s: inbox.put((str(s.key_expr), bytes(s.payload),
                                                     str(s.encoding))))
        pub = pub_session.declare_publisher(settings.joint_state_key(),
                                            encoding=zenoh.Encoding(CDR))
        assert wait_matching(pub)
        for i in range(k):
            perm = rng.permutation(4)
            pub.put(ros2msg.encode_joint_state(
                T0 + i * 1_000_000, [JOINTS[j] for j in perm], q[i, perm], qd[i, perm],
                tau[i, perm]))
        n_bad = 0
        if layout == "rmw_zenoh":                    # a publisher of another hash
            key = settings.joint_state_key().rsplit("/", 1)[0] + "/RIHS01_" + "ab" * 32
            pub_session.put(key, ros2msg.encode_joint_state(T0, JOINTS, q[0], (),
                                                            tau[0]))
            n_bad = 1
        items = _drain(inbox, k + n_bad)
        sub.undeclare()
        pub.undeclare()
    inp = Ros2Input("r7", 4, settings)
    segs = inp.take(items)
    assert inp.rejected == ({"wrong_type_hash": 1} if n_bad else {})
    assert {key for key, _, _ in items[:k]} == {settings.joint_state_key()}
    np.testing.assert_array_equal(np.concatenate([s.q for s in segs]), q)
    np.testing.assert_array_equal(np.concatenate([s.qd for s in segs]), qd)
    np.testing.assert_array_equal(np.concatenate([s.tau for s in segs]), tau)
    assert inp.joiner.counts["direct"] == k


@pytest.mark.parametrize("layout", ["bridge", "rmw_zenoh"])
def test_diagnostic_array_over_zenoh(router_endpoint, layout):
    settings = parse_input({"format": "ros2-jointstate", "layout": layout},
                           list(JOINTS), "r7")
    got: queue.Queue = queue.Queue()
    diag = Diagnostics("r7", 4, JOINTS)
    diag.alarm({"axis": 3, "t": 5.0, "state": "active", "M": 4.0, "eta": 2.0,
                "ratio": 2.0})
    with zenoh.open(client_config(router_endpoint)) as a, \
            zenoh.open(client_config(router_endpoint)) as b:
        sub = b.declare_subscriber(settings.diagnostics_key,
                                   lambda s: got.put(bytes(s.payload)))
        pub = a.declare_publisher(settings.diagnostics_key,
                                  encoding=zenoh.Encoding(CDR))
        assert wait_matching(pub)
        pub.put(diag.encode())
        status = ros2msg.decode_diagnostic_array(got.get(timeout=WAIT))
        sub.undeclare()
        pub.undeclare()
    assert [s["level"] for s in status] == [ros2msg.OK, ros2msg.OK, ros2msg.ERROR,
                                            ros2msg.OK]
    assert status[2]["values"]["joint"] == "j_c"
