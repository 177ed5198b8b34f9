"""The agent's Prometheus endpoint (``[metrics] port``): a real scrape over HTTP on
127.0.0.1 reads the counts the agent's status reports."""

from __future__ import annotations

import re
import sys
import urllib.request
from pathlib import Path

import pytest
import zenoh

pytest.importorskip("prometheus_client")

sys.path.insert(0, str(Path(__file__).parent))
from conftest import WAIT, client_config, free_port  # noqa: E402

from pwmp.agent.config import ConfigError, parse_config  # noqa: E402
from pwmp.agent.replay import Replayer, recording_messages  # noqa: E402
from pwmp.agent.runtime import AgentRuntime  # noqa: E402

pytestmark = pytest.mark.network


def _config(endpoint, model, port):
    return parse_config({"zenoh": {"mode": "client", "connect": [endpoint]},
                         "metrics": {"port": port},
                         "robots": [{"name": "r1", "model": str(model)}]}, "<test>")


def test_scrape_reads_the_status_counts(router_endpoint, model_file):
    from pwmp.models.sim.simulate import simulate

    port = free_port()
    rec = simulate(1, 4.0, seed=7)
    with zenoh.open(client_config(router_endpoint)) as agent_s, \
            zenoh.open(client_config(router_endpoint)) as client:
        runtime = AgentRuntime(_config(router_endpoint, model_file, port)).start(agent_s)
        try:
            replayer = Replayer(client, "r1", speed=0, wait_subscribers=WAIT,
                                check_timeout=WAIT)
            replayer.run([recording_messages(rec, batch=25)])
            (d,) = replayer.verify(timeout=WAIT)
            assert d.lost == 0 and d.counts.processed == rec.n_samples
            body = urllib.request.urlopen(f"http://127.0.0.1:{port}/metrics",
                                          timeout=WAIT).read().decode()
        finally:
            runtime.stop()
    processed = re.search(r'^pwmp_samples_processed_total\{robot="r1"\} (\S+)$', body,
                          re.M)
    assert processed and float(processed.group(1)) == rec.n_samples, body[:2000]
    assert re.search(r'^pwmp_agent_up\{robot="r1"\} 1\.0$', body, re.M)
    with pytest.raises(OSError):   # the endpoint is closed with the agent
        urllib.request.urlopen(f"http://127.0.0.1:{port}/metrics", timeout=2)


def test_metrics_port_is_validated():
    with pytest.raises(ConfigError, match="metrics.port"):
        parse_config({"metrics": {"port": 70000}, "robots": [{"name": "r1",
                                                            "model": "m.pwmp"}]},
                     "<test>", check_files=False)
