"""The real pipeline behind the bus equals ``pwmp detect`` on the same file.

A model is fitted once per module; a faulty two-trajectory recording is replayed through
zenoh on loopback (in-process router) into ``AgentRuntime`` with ``RobotPipeline``; the
published alarms, localisation and full-rate residuals must give the same alarm rows and
the same M per row as :func:`pwmp.models.core.pipeline.detect_recording`. Every wait is bounded.
"""

import sys
import time
from pathlib import Path

import numpy as np
import pytest
import zenoh

from pwmp.agent.config import parse_config
from pwmp.agent.observe import BusWatcher, intervals_from_messages, residual_rows
from pwmp.models.core.pipeline import detect_recording
from pwmp.agent.replay import Replayer, recording_dt, recording_messages
from pwmp.agent.runtime import AgentRuntime

sys.path.insert(0, str(Path(__file__).parent))
from conftest import WAIT, client_config, wait_matching

pytestmark = pytest.mark.network


def agent_cfg(endpoint, model, **detector):
    return parse_config({
        "agent": {"queue_size": 100_000},
        "zenoh": {"mode": "client", "connect": [endpoint]},
        "detector": {"publish_period": 0.02, **detector},
        "robots": [{"name": "r1", "model": str(model)}],
    })


def status(session):
    from pwmp.agent import wire

    (reply,) = list(session.get("robots/r1/agent/status", timeout=WAIT))
    return wire.decode_output(bytes(reply.ok.payload), str(reply.ok.encoding))


def run_replay(endpoint, model_file, rec, *, batch, combined=False, until=None,
               **detector):
    """Replay ``rec`` into an agent; return (watcher messages, final status).

    ``until(watcher)``: what must have arrived before the agent and the watcher close
    (outputs still in flight when the last sample is processed would be lost).
    """
    with zenoh.open(client_config(endpoint)) as agent_s, \
            zenoh.open(client_config(endpoint)) as client:
        runtime = AgentRuntime(agent_cfg(endpoint, model_file, **detector))
        runtime.start(agent_s)
        try:
            with BusWatcher(client, "r1") as watch:
                for key, pub in runtime.publishers("r1").items():
                    assert wait_matching(pub), key
                stats = Replayer(client, "r1", speed=0.0, wait_subscribers=WAIT).run(
                    [recording_messages(rec, batch=batch, combined=combined)])
                assert stats.samples == rec.n_samples
                deadline = time.monotonic() + WAIT  # each query: a worker round trip
                s = status(client)
                while s["samples"]["processed"] < rec.n_samples \
                        and time.monotonic() < deadline:
                    s = status(client)
                assert s["samples"]["processed"] >= rec.n_samples, s["samples"]
                if until is not None:
                    assert watch.wait_for(until, WAIT), "outputs did not all arrive"
                return watch, s
        finally:
            runtime.stop()


def test_replay_through_agent_equals_detect_recording(router_endpoint, model_file,
                                                      faulty):
    from pwmp.models.core.modelfile import load_model

    model = load_model(model_file)
    report, M, _ratio, rows = detect_recording(model, faulty)
    assert report["alarms"], "the injected fault must raise an alarm offline"
    dt = recording_dt(faulty)

    def key(ivs):
        return [(a["axis"], a["start"], a["end"], a["localised_axis"]) for a in ivs]

    def arrived(w):  # every residual row and every alarm interval
        return (residual_rows(w.messages, dt)[0].size >= rows.size
                and key(intervals_from_messages(w.messages, faulty.n_samples, dt))
                == key(report["alarms"]))

    watch, s = run_replay(router_endpoint, model_file, faulty, batch=25,
                          full_rate_residuals=True, until=arrived)
    # full-rate residuals: one row per pipeline output row
    got_rows, got_M = residual_rows(watch.messages, dt)
    np.testing.assert_array_equal(got_rows, rows)
    np.testing.assert_allclose(got_M, M, rtol=1e-12, atol=0, equal_nan=True)

    live = intervals_from_messages(watch.messages, faulty.n_samples, dt)
    assert [(a["axis"], a["start"], a["end"], a["localised_axis"]) for a in live] == \
        [(a["axis"], a["start"], a["end"], a["localised_axis"]) for a in report["alarms"]]
    for a, b in zip(live, report["alarms"]):
        assert a["peak_ratio"] == pytest.approx(b["peak_ratio"], rel=1e-12)

    samples = s["samples"]
    assert samples["processed"] == faulty.n_samples
    assert samples["joined"] == faulty.n_samples and samples["segments"] == 1
    assert samples["queue_overflow"] == 0 and not samples["rejected"]
    assert all(v == 0 for d in samples["dropped"].values() for v in d.values())


def test_single_sample_joint_samples_rate_limited_residuals(router_endpoint, model_file,
                                                            faulty):
    """One sample a message on ``joint_samples``: same alarms; each rate-limited
    residual message equals the offline M at its t."""
    from pwmp.models.core.modelfile import load_model

    rec = faulty.select(np.arange(faulty.n_samples) < 5500)   # 22 s: faster test
    model = load_model(model_file)
    report, M, _ratio, rows = detect_recording(model, rec)
    dt = recording_dt(rec)
    def key(ivs):
        return [(a["axis"], a["start"], a["end"]) for a in ivs]

    watch, s = run_replay(router_endpoint, model_file, rec, batch=1, combined=True,
                          until=lambda w: key(intervals_from_messages(
                              w.messages, rec.n_samples, dt)) == key(report["alarms"]))
    assert s["samples"]["direct"] == rec.n_samples
    live = intervals_from_messages(watch.messages, rec.n_samples, dt)
    assert [(a["axis"], a["start"], a["end"]) for a in live] == \
        [(a["axis"], a["start"], a["end"]) for a in report["alarms"]]
    got_rows, got_M = residual_rows(watch.messages, dt)
    assert got_rows.size >= 1
    where = np.searchsorted(rows, got_rows)
    assert np.all(rows[where] == got_rows)
    np.testing.assert_allclose(got_M, M[where], rtol=1e-12, equal_nan=True)
