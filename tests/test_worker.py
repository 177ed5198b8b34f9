"""The zenoh-free worker (:class:`pwmp.agent.worker.AgentWorker`) = ``pwmp detect``.

A real model (the session fixture of ``tests/conftest.py``) and a faulty two-trajectory
recording go through the worker's public API as the replayer's messages; its outputs
must give the alarm rows and the M per row of
:func:`pwmp.models.core.pipeline.detect_recording` on the same data (the bus version of
this test is ``tests/integration/test_real_pipeline.py``). No network, no threads.
"""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import msgpack
import numpy as np
import pytest

from pwmp.agent import wire
from pwmp.agent.config import parse_config
from pwmp.agent.observe import Received, intervals_from_messages, residual_rows
from pwmp.agent.replay import recording_dt, recording_messages
from pwmp.agent.runtime import default_pipeline_factory
from pwmp.agent.status import BusFigures, robot_status
from pwmp.agent.worker import AgentWorker, NotAPipeline, Output
from pwmp.models.core.errors import PwmpError
from pwmp.models.core.modelfile import load_model
from pwmp.models.core.pipeline import (AlarmCommands, Pipeline, RobotPipeline,
                                       detect_recording)


def _fixtures():
    """``tests/integration/conftest.py`` (its stand-in pipelines), by path."""
    path = Path(__file__).parent / "integration" / "conftest.py"
    spec = importlib.util.spec_from_file_location("integration_fixtures", path)
    module = sys.modules.get(spec.name)
    if module is None:
        module = sys.modules[spec.name] = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(module)
    return module


def worker_for(model_file, **detector) -> AgentWorker:
    cfg = parse_config({"zenoh": {"mode": "client", "connect": ["tcp/127.0.0.1:9"]},
                        "detector": {"publish_period": 0.02, **detector},
                        "robots": [{"name": "r1", "model": str(model_file)}]})
    return AgentWorker(cfg, [default_pipeline_factory(cfg.robots[0], cfg)])


def run(worker: AgentWorker, rec, *, batch: int, combined: bool = False,
        per_step: int = 40) -> list[Received]:
    """The recording's messages through ``worker``, ``per_step`` a step at their send
    time; every output as the bus watcher would receive it (encoded, decoded)."""
    got: list[Received] = []

    def collect(outputs: list[Output]) -> None:
        for out in outputs:
            body = wire.decode_output(out.payload("msgpack"))
            kind = "alarm" if "/alarms/" in out.key else out.key.rsplit("/", 1)[1]
            got.append(Received(kind, out.key, body))

    messages = list(recording_messages(rec, batch=batch, combined=combined))
    for i in range(0, len(messages), per_step):
        chunk = messages[i:i + per_step]
        now = chunk[-1].at
        collect(worker.step([worker.message(0, f"robots/r1/{m.suffix}", m.payload,
                                            m.encoding, received_at=m.at)
                             for m in chunk], now))
        collect(worker.due_residuals(now + 1.0))
    return got


def _alarm_rows(ivs):
    return [(a["axis"], a["start"], a["end"], a["localised_axis"]) for a in ivs]


def test_worker_outputs_equal_detect_recording(model_file, faulty):
    model = load_model(model_file)
    report, M, _ratio, rows = detect_recording(model, faulty)
    assert report["alarms"], "the injected fault must raise an alarm offline"
    dt = recording_dt(faulty)
    worker = worker_for(model_file, full_rate_residuals=True)
    got = run(worker, faulty, batch=25)

    got_rows, got_M = residual_rows(got, dt)       # one row per pipeline output row
    np.testing.assert_array_equal(got_rows, rows)
    np.testing.assert_allclose(got_M, M, rtol=1e-12, atol=0, equal_nan=True)
    live = intervals_from_messages(got, faulty.n_samples, dt)
    assert _alarm_rows(live) == _alarm_rows(report["alarms"])
    for a, b in zip(live, report["alarms"]):
        assert a["peak_ratio"] == pytest.approx(b["peak_ratio"], rel=1e-12)
    status = robot_status(worker, 0, BusFigures.idle()).to_dict()
    assert status["samples"]["processed"] == faulty.n_samples
    assert status["samples"]["joined"] == faulty.n_samples
    assert status["samples"]["segments"] == 1 and not status["samples"]["rejected"]
    assert status["model_id"] == model.model_id


def test_single_sample_messages_and_rate_limited_residuals(model_file, faulty):
    """One ``joint_samples`` message a sample: the same alarm rows; each rate-limited
    residual equals the offline M at its row."""
    rec = faulty.select(np.arange(faulty.n_samples) < 5500)
    model = load_model(model_file)
    report, M, _ratio, rows = detect_recording(model, rec)
    dt = recording_dt(rec)
    got = run(worker_for(model_file), rec, batch=1, combined=True, per_step=7)
    live = intervals_from_messages(got, rec.n_samples, dt)
    assert _alarm_rows(live) == _alarm_rows(report["alarms"]) and live
    got_rows, got_M = residual_rows(got, dt)
    assert got_rows.size >= 1
    where = np.searchsorted(rows, got_rows)
    assert np.all(rows[where] == got_rows)
    np.testing.assert_allclose(got_M, M[where], rtol=1e-12, equal_nan=True)


def test_pipelines_satisfy_the_protocol(model_file):
    """RobotPipeline and the stand-ins the runtime tests use are ``Pipeline``s; only
    those with alarm commands are ``AlarmCommands``."""
    fx = _fixtures()
    real = RobotPipeline(load_model(model_file))
    for p in (real, fx.ThresholdPipeline(), fx.DetectorPipeline()):
        assert isinstance(p, Pipeline), type(p).__name__
    assert isinstance(real, AlarmCommands)
    assert isinstance(fx.DetectorPipeline(), AlarmCommands)
    assert not isinstance(fx.ThresholdPipeline(), AlarmCommands)
    assert not isinstance(object(), Pipeline)


def test_a_pipeline_without_the_interface_is_refused_by_name():
    cfg = parse_config({"zenoh": {"mode": "client", "connect": ["tcp/127.0.0.1:9"]},
                        "robots": [{"name": "r1", "model": "unused.pwmp"}]},
                       check_files=False)

    class NoStates:
        n_axes, model_id, unmonitored_axes = 3, "x", ()

        def update(self, t, q, tau, qd=None):
            return None

        def reset(self):
            pass
    with pytest.raises(NotAPipeline, match="r1: NoStates is not a pwmp Pipeline .*"
                       "missing states"):
        AgentWorker(cfg, [NoStates()])
    assert issubclass(NotAPipeline, PwmpError)      # `pwmp agent`: a one-line error


def test_commands_through_the_worker():
    """ack of an active alarm: an "acked" event on its alarm key, counted; a pipeline
    without alarm commands, or a bad axis, is a ValueError that changes nothing."""
    fx = _fixtures()
    cfg = parse_config({"zenoh": {"mode": "client", "connect": ["tcp/127.0.0.1:9"]},
                        "robots": [{"name": "r1", "model": "unused.pwmp"},
                                   {"name": "r2", "model": "unused.pwmp"}]},
                       check_files=False)
    worker = AgentWorker(cfg, [fx.DetectorPipeline(latching=False),
                               fx.ThresholdPipeline()])
    msgs = [worker.message(0, "robots/r1/joint_samples", msgpack.packb(
        {"t": 0.004 * k, "q": [0.0] * 3, "tau": [50.0 if k > 3 else 0.0, 0.0, 0.0],
         "seq": k})) for k in range(60)]
    out = worker.step(msgs, 1.0)
    kinds = [(o.key, o.message.get("kind")) for o in out]
    assert ("robots/r1/alarms/axis1", "active") in kinds
    assert worker.take_dirty() and not worker.take_dirty()
    axes, acked = worker.command(0, "ack", "1")
    assert axes == [1]
    assert [(o.key, o.message["kind"]) for o in acked] == [("robots/r1/alarms/axis1",
                                                            "acked")]
    assert acked[0].message["t"] == pytest.approx(0.004 * 59)   # the latest sample
    assert worker.robots[0].counters.commands == {"ack": 1, "reset": 0}
    with pytest.raises(ValueError, match="axis '9'"):
        worker.command(0, "ack", "9")
    with pytest.raises(ValueError, match="no alarm ack"):
        worker.command(1, "ack", "1")
    assert worker.robots[1].counters.commands == {"ack": 0, "reset": 0}
    states = worker.current_states(0)
    assert [o.message["type"] for o in states] == ["state"] * 3
    assert states[0].message["acked"] is True


def test_status_keys_are_the_wire_contract(model_file):
    """``docs/wire.md``'s ``agent/status`` reply, key for key and in order."""
    worker = worker_for(model_file)
    s = robot_status(worker, 0, BusFigures.idle(8192, 4096)).to_dict()
    assert list(s) == ["v", "robot", "model_id", "uptime_s", "samples", "lag_s",
                       "queue", "output", "link", "errors", "commands", "model",
                       "state_file", "axes", "domain"]
    assert s["domain"] == {"not_monitored": [],
                           "not_monitored_samples": [0] * worker.robots[0].n_axes}
    assert list(s["samples"]) == [
        "in", "in_samples", "unknown_key", "unknown_robot", "joined", "direct",
        "processed", "rejected", "dropped", "pending", "gaps", "segments", "epochs",
        "last_epoch", "queue_overflow", "out_of_domain", "pipeline_errors",
        "link_resets"]
    assert list(s["samples"]["in"]) == ["state", "torque", "sample"]
    assert s["queue"] == {"depth": 0, "capacity": 8192, "max_depth": 0}
    assert list(s["output"]) == ["depth", "capacity", "sent", "residuals_shed",
                                 "overflow", "errors"]
    assert list(s["link"]) == ["drops", "reconnects", "down_s", "up"]
    assert list(s["errors"]) == ["worker", "shared_input", "query_overflow",
                                 "reload_overflow"]
    assert s["commands"] == {"ack": 0, "reset": 0, "rejected": 0}
    assert s["model"] == {"reloads": 0, "reload_rejected": {
        "unreadable": 0, "incompatible": 0, "invalid": 0, "error": 0},
        "last_reload_error": None}
    assert list(s["state_file"]) == ["path", "restored_axes", "saves", "errors",
                                     "restored_warmup"]
    assert len(s["axes"]) == worker.robots[0].n_axes
    assert s["v"] == wire.WIRE_SCHEMA
