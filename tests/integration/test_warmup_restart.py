"""The drives' warm-up estimate kept across an agent restart, over the bus.

A zoo arm fitted with its warm-up tracked (``warm_arm``, tests/conftest.py) runs in
``AgentRuntime`` with a state file; a healthy trajectory is replayed through zenoh on
loopback (in-process router). At a clean stop the file holds the estimate the offline
detection reaches over the same rows; a second agent on the same file resumes it
(``state_file.restored_warmup``) instead of starting from the prior. Every wait is
bounded.
"""

import sys
import time
from pathlib import Path

import pytest
import zenoh

from pwmp.agent import state as state_file
from pwmp.agent import wire
from pwmp.agent.config import parse_config
from pwmp.agent.replay import Replayer, recording_messages
from pwmp.agent.runtime import AgentRuntime

sys.path.insert(0, str(Path(__file__).parent))
from conftest import WAIT, client_config

pytestmark = pytest.mark.network


def _status(session) -> dict:
    (reply,) = list(session.get("robots/r1/agent/status", timeout=WAIT))
    return wire.decode_output(bytes(reply.ok.payload), str(reply.ok.encoding))


def _status_until(session, ok) -> dict:
    deadline = time.monotonic() + WAIT      # each query: a worker round trip
    s = _status(session)
    while not ok(s) and time.monotonic() < deadline:
        s = _status(session)
    assert ok(s), s
    return s


def test_the_estimate_survives_a_restart_of_the_agent(router_endpoint, warm_arm,
                                                      tmp_path):
    from pwmp.models.core.modelfile import save_model
    from pwmp.models.fit.fitting import training_matrix

    model = warm_arm.model
    save_model(model, tmp_path / "arm.pwmp")
    path = tmp_path / "agent-state.json"
    cfg = parse_config({
        "agent": {"queue_size": 100_000, "state_file": str(path)},
        "zenoh": {"mode": "client", "connect": [router_endpoint]},
        "robots": [{"name": "r1", "model": str(tmp_path / "arm.pwmp")}]})
    one = warm_arm.test.select_trajectories([warm_arm.test.trajectory_ids()[0]])
    offline = model.warmup.state(model.features.dt)
    X, tau, _ = training_matrix(one, model.features)
    model.detection_errors(X, tau, warmup=offline)     # the rows in order, as detect

    with zenoh.open(client_config(router_endpoint)) as agent_s, \
            zenoh.open(client_config(router_endpoint)) as client:
        first = AgentRuntime(cfg).start(agent_s)
        try:
            stats = Replayer(client, "r1", speed=0.0, wait_subscribers=WAIT).run(
                [recording_messages(one, batch=50)])
            assert stats.samples == one.n_samples
            s = _status_until(client, lambda s: s["samples"]["processed"]
                              == one.n_samples)
            assert s["warmup"]["samples"] == offline.n_rows
            assert s["warmup"]["estimate"] == pytest.approx(offline.value, rel=1e-9)
            assert s["state_file"]["restored_warmup"] is False
        finally:
            first.stop()
        saved = state_file.load_state(path)["robots/r1"]["warmup"]
        assert saved["n_rows"] == offline.n_rows
        assert saved["b"] / saved["N"] == pytest.approx(offline.value, rel=1e-9)

        second = AgentRuntime(cfg).start(agent_s)
        try:
            s = _status(client)
            assert s["state_file"]["restored_warmup"] is True
            assert not s["state_file"]["errors"]
            assert s["warmup"]["samples"] == offline.n_rows
            # resumed, forgotten over the seconds the agent was down (τ_w = 300 s)
            assert s["warmup"]["estimate"] == pytest.approx(offline.value, rel=0.05)
            assert offline.value != 0.0
        finally:
            second.stop()
