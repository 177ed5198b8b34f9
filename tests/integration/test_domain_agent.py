"""Not monitored through the bus: the agent publishes on ``robots/R/domain/axisS``
what ``pwmp detect`` finds offline, and ``agent/status`` counts it.

A real model (``model_file``) and a recording whose elbow is turned far out of its
training range for 4 s; replayed through zenoh on loopback into ``AgentRuntime``.
"""

import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import zenoh

from pwmp.agent import wire
from pwmp.models.core.alarms import AlarmParams
from pwmp.models.core.modelfile import load_model
from pwmp.models.core.pipeline import detect_recording

sys.path.insert(0, str(Path(__file__).parent))
from conftest import Collector, client_config  # noqa: E402
from test_real_pipeline import run_replay  # noqa: E402

pytestmark = pytest.mark.network


def _turned():
    from pwmp.models.sim.simulate import simulate

    rec = simulate(1, 12.0, seed=5)
    q = rec.q.copy()
    q[1000:2000, 1] += 10.0          # 4 s at 250 Hz far outside the training range
    return replace(rec, q=q)


def test_domain_events_on_the_bus_equal_detect(router_endpoint, model_file):
    rec = _turned()
    model = load_model(model_file)
    report, *_ = detect_recording(model, rec)
    want = [(iv["axis"], iv["start"], iv["end"])
            for iv in report["not_monitored_intervals"]]
    assert want, "the turned elbow must put an axis out of its domain offline"
    n_events = 2 * len(want)
    got = Collector()
    with zenoh.open(client_config(router_endpoint)) as sub_s:
        sub = sub_s.declare_subscriber("robots/r1/domain/**", got)
        try:
            def arrived(_watch):
                return got.q.qsize() >= n_events
            _, status = run_replay(router_endpoint, model_file, rec, batch=25,
                                   until=arrived)
        finally:
            sub.undeclare()
    msgs = []
    while not got.q.empty():
        key, payload, encoding, _ = got.q.get_nowait()
        body = wire.decode_output(payload, encoding)
        assert key == f"robots/r1/domain/axis{body['axis']}"
        msgs.append(body)
    assert [m["kind"] for m in msgs].count("not_monitored") == len(want)
    assert all(m["v"] == wire.WIRE_SCHEMA and m["type"] == "domain" for m in msgs)
    # the same events as offline: the detector's samples are the rows with features
    X, valid = model.features.transform(rec)
    rows = np.flatnonzero(valid)
    live = {}
    for m in sorted(msgs, key=lambda m: (m["sample"], m["axis"])):
        if m["kind"] == "not_monitored":
            live[m["axis"]] = [m["axis"], int(rows[m["sample"]]), None]
        else:
            live[m["axis"]][2] = int(rows[m["sample"] - 1])
    assert sorted(tuple(v) for v in live.values()) == sorted(want)
    # agent/status: nothing out of domain now, and the samples spent so, per axis
    dom = status["domain"]
    assert dom["not_monitored"] == []
    share = report["not_monitored_share"]
    assert dom["not_monitored_samples"] == [
        None if share[str(a)] is None else round(share[str(a)] * rows.size)
        for a in range(1, model.n_axes + 1)]


def test_detect_report_puts_the_intervals_where_the_turn_was(model_file):
    rec = _turned()
    model = load_model(model_file)
    report, *_ = detect_recording(model, rec)
    # entered domain_delay after the turn began, left domain_delay after it ended
    # (give or take the derivative stencil's half-width and its spike at each jump)
    delay = round(AlarmParams().domain_delay / model.features.dt)
    h = model.features.half_width + 2
    ivs = report["not_monitored_intervals"]
    assert ivs and all(abs(iv["start"] - (1000 + delay)) <= h
                       and abs(iv["end"] - (2000 + delay)) <= h for iv in ivs), ivs
    assert report["mostly_out_of_domain"] == []
    # no rows of an axis are counted twice: not monitored ≤ 1000 rows + delay + stencil
    for ax, share in report["not_monitored_share"].items():
        assert share is None or share * np.count_nonzero(
            model.features.transform(rec)[1]) <= 1000 + 2 * h
