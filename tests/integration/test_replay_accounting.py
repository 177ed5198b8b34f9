"""Published = received = processed + rejected, end to end, flat out.

``pwmp replay --speed 0`` (single samples and bursts of 25) through a router into a
``pwmp agent`` process, with a slow subscriber on the same keys beside it: the replay's
own balance line and the agent's status agree with what was sent, and a second replay of
the same stream (its time goes back to the start) is a new stream epoch: processed in
full, counted in the status and logged by the agent.
"""

from __future__ import annotations

import re
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).parent))
from conftest import STARTUP, WAIT, Proc, client_config  # noqa: E402

pytestmark = pytest.mark.network

BALANCE = re.compile(r"robots/r1: agent received (\d+) of (\d+) messages \((\d+) "
                     r"samples\): processed (\d+), rejected (.+?), dropped (.+?), "
                     r"pending (\d+)")


def _replay(csv, endpoint, *extra):
    return subprocess.run([sys.executable, "-m", "pwmp.cli", "replay", str(csv),
                           "--robot", "r1", "--speed", "0", "--connect", endpoint,
                           *extra], capture_output=True, text=True, timeout=120)


class SlowSubscriber:
    """Takes 0.2 ms per input sample in its callback: a consumer that lags."""

    def __init__(self):
        self.n = 0
        self.lock = threading.Lock()

    def __call__(self, sample):
        time.sleep(2e-4)  # the slowness under test, not a synchronisation
        with self.lock:
            self.n += 1


@pytest.fixture
def csv(tmp_path):
    from pwmp.models.core.recording import save_recording
    from pwmp.models.sim.simulate import simulate

    path = tmp_path / "healthy.csv"
    rec = simulate(2, 12.0, seed=4)
    save_recording(rec, path)
    return path, rec


@pytest.mark.parametrize("batch", ["1", "25"])
def test_replay_flat_out_balances_with_the_agent(router_endpoint, model_file, csv,
                                                 batch):
    import zenoh

    from pwmp.agent.delivery import query_status
    from pwmp.agent.replay import recording_messages

    path, rec = csv
    n = rec.n_samples
    messages = sum(1 for _ in recording_messages(rec, batch=int(batch)))
    agent = Proc("agent", "--model", str(model_file), "--robot", "r1",
                 "--connect", router_endpoint)
    slow = SlowSubscriber()
    try:
        agent.expect("pwmp-agent: ready", STARTUP)
        with zenoh.open(client_config(router_endpoint)) as s:
            sub = s.declare_subscriber("robots/r1/joint_$*", slow)
            first = _replay(path, router_endpoint, "--batch", batch)
            assert first.returncode == 0, first.stderr
            m = BALANCE.search(first.stdout)
            assert m, first.stdout
            received, sent, samples, processed = map(int, m.groups()[:4])
            assert samples == n and sent == received == messages
            assert processed == n and m.group(5) == "none" and m.group(6) == "none"
            assert int(m.group(7)) == 0

            again = _replay(path, router_endpoint, "--batch", batch)
            assert again.returncode == 0, again.stdout + again.stderr
            m = BALANCE.search(again.stdout)
            assert m, again.stdout
            assert int(m.group(4)) == n and m.group(6) == "none", again.stdout + again.stderr
            # on a session of its own: a reply to ``s`` queues behind the samples its
            # slow subscriber has yet to take (seconds of them on a loaded machine)
            with zenoh.open(client_config(router_endpoint)) as q:
                status = query_status(q, "robots/r1", WAIT)
            assert status is not None, "the agent did not answer its status query"
            assert status["samples"]["epochs"] == 1
            assert status["samples"]["last_epoch"]["to_t"] == 0.0
            assert status["samples"]["processed"] == 2 * n
            sub.undeclare()
    finally:
        rc, err = agent.interrupt() if agent.p.poll() is None else (0, "")
        agent.kill()
    assert rc == 0, err
    assert "r1: stream restarted (time went back" in err and "epoch 1" in err
    assert slow.n > 0


def test_replay_without_agent_says_it_could_not_check(router_endpoint, csv):
    """A subscriber that is not an agent: delivered, and the balance is 'not checked'."""
    import zenoh

    path, _ = csv
    got = SlowSubscriber()
    with zenoh.open(client_config(router_endpoint)) as s:
        sub = s.declare_subscriber("robots/r1/joint_$*", got)
        p = _replay(path, router_endpoint, "--batch", "50")
        sub.undeclare()
    assert p.returncode == 0, p.stderr
    assert "not checked" in p.stdout and "no agent answered" in p.stderr
    assert got.n > 0
