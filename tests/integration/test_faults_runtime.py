"""Faults (c), (d), (e) on the in-process runtime over a loopback router.

(c) a stuck SCADA subscriber does not stall the agent's input path;
(d) hot reload of the real model file: atomic between batches, a bad file refused with
    a counted reason while the old model keeps running and no sample is lost;
(e) input bursts far above 250 Hz: bounded queue, drops counted exactly.

Figures are printed (``pytest -s``) and attached with ``record_property``;
``docs/reliability.md`` quotes them.
"""

from __future__ import annotations

import hashlib
import os
import shutil
import sys
import threading
import time
from pathlib import Path

import msgpack
import numpy as np
import pytest
import zenoh

sys.path.insert(0, str(Path(__file__).parent))
from conftest import WAIT, Collector, ThresholdPipeline, client_config, wait_matching
from test_faults_restart import publisher, status, status_until

from pwmp.agent import wire
from pwmp.agent.config import parse_config
from pwmp.agent.runtime import AgentRuntime

pytestmark = pytest.mark.network
MSGPACK = zenoh.Encoding("application/msgpack")


def config(endpoint, model="unused", **agent):
    return parse_config({"agent": agent,
                         "zenoh": {"mode": "client", "connect": [endpoint]},
                         "detector": {"publish_period": 0.01},
                         "robots": [{"name": "r1", "model": str(model)}]},
                        check_files=False)


class Running:
    """An AgentRuntime on its own client session (closed by :meth:`close`)."""

    def __init__(self, endpoint, factory=None, model="unused", **agent):
        self.session = zenoh.open(client_config(endpoint))
        self.runtime = AgentRuntime(config(endpoint, model, **agent), factory)
        self.runtime.start(self.session)

    def close(self):
        self.runtime.stop()
        self.session.close()


# --------------------------------------------------------------------------- (c)


def _toggling_batches(n_batches: int, k: int = 10):
    """Axis 2 over the bound on every other sample: an alarm event and a localisation
    for every sample, i.e. a flood of BLOCK outputs."""
    for b in range(n_batches):
        t = (b * k + np.arange(k)) * 1e-3
        tau = np.ones((k, 3))
        tau[::2, 1] = 50.0
        yield msgpack.packb({"t": t.tolist(), "q": np.zeros((k, 3)).tolist(),
                             "tau": tau.tolist()})


@pytest.mark.parametrize("stuck", ["none", "callback", "channel"])
def test_stuck_scada_subscriber_does_not_stall_input(stuck, router_endpoint, client,
                                                     record_property):
    n_batches, k = int(os.environ.get("PWMP_STUCK_BATCHES", "1000")), 10
    agent = Running(router_endpoint, lambda r, c: ThresholdPipeline())
    scada_s = zenoh.open(client_config(router_endpoint))
    release = threading.Event()
    got = Collector()
    if stuck == "callback":        # the callback blocks (on an Event) from the start
        def handler(sample):
            release.wait(3 * WAIT)
            got(sample)
    elif stuck == "channel":       # a 1-slot FIFO nobody reads: zenoh's thread blocks
        handler = zenoh.handlers.FifoChannel(1)
    else:
        handler = got
    subs = [scada_s.declare_subscriber(key, handler)
            for key in ("robots/r1/alarms/**", "robots/r1/residuals",
                        "robots/r1/localisation")]
    try:
        for key, pub in agent.runtime.publishers("r1").items():
            assert wait_matching(pub), key
        pub = publisher(client)
        t0 = time.perf_counter()
        for payload in _toggling_batches(n_batches, k):
            pub.put(payload)
        s = status_until(client, lambda s: s["samples"]["processed"] == n_batches * k,
                         timeout=3 * WAIT)
        elapsed = time.perf_counter() - t0
        rate = n_batches * k / elapsed
        out = s["output"]
        print(f"\nstuck={stuck}: {n_batches * k} samples in {elapsed:.3f} s = "
              f"{rate:.0f} samples/s; outputs sent {out['sent']}, queued "
              f"{out['depth']}, overflow {out['overflow']}, residuals shed "
              f"{out['residuals_shed']}, lag max {s['lag_s']['max'] * 1e3:.1f} ms")
        record_property("rate", rate)
        record_property("output", out)
        # every output the worker produced is sent, queued, or counted as overflow
        generated = 2 * n_batches * k          # one alarm event + one localisation
        assert out["sent"] + out["depth"] + out["overflow"] \
            + out["residuals_shed"] >= generated
        # nothing lost on the input side, the input path kept its pace
        assert s["samples"]["queue_overflow"] == 0 and not s["samples"]["rejected"]
        assert s["samples"]["pipeline_errors"] == 0
        # the subscriber is released only in ``finally``: every sample processed while
        # it is still stuck is the proof that input never waited on it (a stalled path
        # would time out above); the rate and lag are loose sanity bounds, far from
        # what a stall gives, so that a loaded machine does not fail them
        assert s["samples"]["processed"] == n_batches * k, \
            "the input path waited on the stuck subscriber"
        assert rate > 300 and s["lag_s"]["max"] < WAIT
        pub.undeclare()
    finally:
        release.set()
        if stuck == "channel":     # unblock zenoh's thread before undeclaring
            # the receivers are taken here, on this thread: ``sb.handler`` borrows the
            # subscriber, which ``undeclare`` below borrows mutably ("Already mutably
            # borrowed" if the drain thread read it at that moment). The drain runs
            # until every channel reports "empty and closed": stopping earlier leaves
            # zenoh's thread blocked on a full channel that this test still holds,
            # and the session's close then times out.
            open_channels = [sb.handler for sb in subs]

            def drain():
                while open_channels:
                    for h in list(open_channels):
                        try:
                            while h.try_recv() is not None:
                                pass
                        except zenoh.ZError:        # empty and closed: undeclared
                            open_channels.remove(h)
                    time.sleep(0.01)                # a poll period, not a wait
            th = threading.Thread(target=drain, daemon=True)
            th.start()
        agent.close()
        for sb in subs:
            sb.undeclare()
        if stuck == "channel":
            th.join(WAIT)
            assert not open_channels, "a SCADA channel stayed open after undeclare"
        scada_s.close()


# --------------------------------------------------------------------------- (d)


def _repack(outer: dict, body_dict: dict | None = None, **fields) -> bytes:
    outer = dict(outer)
    if body_dict is not None:
        outer["body"] = msgpack.packb(body_dict, use_bin_type=True)
        outer["sha256"] = hashlib.sha256(outer["body"]).hexdigest()
    outer.update(fields)
    return msgpack.packb(outer, use_bin_type=True)


def reload(session) -> dict:
    (reply,) = list(session.get("robots/r1/agent/reload", timeout=3 * WAIT))
    assert reply.ok is not None, reply.err
    return wire.decode_output(bytes(reply.ok.payload), str(reply.ok.encoding))


def test_hot_reload_of_the_real_model_file(tmp_path, model_file, router_endpoint,
                                           client, record_property):
    from pwmp.agent.replay import recording_messages
    from pwmp.models.sim.simulate import simulate

    model = tmp_path / "r1.pwmp"
    shutil.copy(model_file, model)
    good = model.read_bytes()
    outer = msgpack.unpackb(good, raw=False)
    body = msgpack.unpackb(outer["body"], raw=False, strict_map_key=False)
    body["axes"][0]["calibration"]["eta"]["eta"] *= 1.01     # another model id
    v2 = _repack(outer, body)
    flipped = bytearray(good)
    flipped[len(good) // 2] ^= 0x10
    bad_files = {"truncated": good[: len(good) // 3], "bit-flipped": bytes(flipped),
                 "garbage": b"\x00not a model\xff" * 10,
                 "newer schema": _repack(outer, schema=99),
                 # axes out of the robot's order (a model of some axes, in order, is
                 # valid: pwmp fit --axes)
                 "inconsistent": _repack(outer, {**body, "axes": body["axes"][1::-1]
                                                 + body["axes"][2:]})}

    rec = simulate(1, 12.0, seed=7)
    msgs = list(recording_messages(rec, batch=25))
    agent = Running(router_endpoint, model=model)     # the default factory: real model
    try:
        pubs = {k: publisher(client, f"robots/r1/{k}")
                for k in {m.suffix for m in msgs}}
        model_id = status(client)["model_id"]
        sent = threading.Event()

        def stream():      # data keep flowing while the files are swapped
            for i, m in enumerate(msgs):
                pubs[m.suffix].put(m.payload)
                if i == len(msgs) // 3:
                    half.set()
            sent.set()
        half = threading.Event()
        th = threading.Thread(target=stream)
        th.start()
        assert half.wait(WAIT)
        reasons = {}
        for name, data in bad_files.items():
            model.write_bytes(data)
            r = reload(client)
            assert r["ok"] is False and r["model_id"] == model_id, (name, r)
            assert r["detail"], name                    # every rejection has a reason
            reasons[name] = r["reason"]
        model.write_bytes(v2)
        r = reload(client)
        assert r["ok"] is True and r["previous"] == model_id and r["model_id"] != model_id
        th.join(3 * WAIT)
        assert sent.is_set()
        s = status_until(client, lambda s: s["samples"]["processed"] == rec.n_samples,
                         timeout=3 * WAIT)
        print(f"\nreload rejections: {reasons}; counters {s['model']}")
        record_property("reasons", reasons)
        assert reasons == {"truncated": "unreadable", "bit-flipped": "unreadable",
                           "garbage": "unreadable", "newer schema": "unreadable",
                           "inconsistent": "invalid"}
        assert sum(s["model"]["reload_rejected"].values()) == len(bad_files)
        assert s["model"]["reloads"] == 1 and s["model_id"] == r["model_id"]
        assert s["samples"]["pipeline_errors"] == 0          # swapped between batches
        assert s["samples"]["queue_overflow"] == 0
        for p in pubs.values():
            p.undeclare()
    finally:
        agent.close()


# --------------------------------------------------------------------------- (e)


@pytest.mark.parametrize("queue_size", [256, 65536])
def test_input_burst_bounded_queue_counted_drops(queue_size, router_endpoint, client,
                                                 record_property):
    n = 20_000
    payloads = [msgpack.packb({"t": i * 1e-4, "q": [0.0, 0.0, 0.0],
                               "tau": [1.0, 1.0, 1.0]}) for i in range(n)]
    agent = Running(router_endpoint, lambda r, c: ThresholdPipeline(),
                    queue_size=queue_size)
    try:
        pub = publisher(client)
        t0 = time.perf_counter()
        for p in payloads:               # 10 kHz sample times, sent as fast as possible
            pub.put(p)
        send_s = time.perf_counter() - t0
        s = status_until(client, lambda s: s["samples"]["in"]["sample"] == n
                         and s["queue"]["depth"] == 0
                         and s["samples"]["processed"] + s["samples"]["queue_overflow"]
                         >= n, timeout=6 * WAIT)
        done_s = time.perf_counter() - t0
        smp = s["samples"]
        print(f"\nqueue {queue_size}: {n} messages sent at {n / send_s:.0f} msg/s "
              f"({n / send_s / 250:.0f}x 250 Hz); processed {smp['processed']}, "
              f"queue_overflow {smp['queue_overflow']}, max depth "
              f"{s['queue']['max_depth']}, {smp['processed'] / done_s:.0f} samples/s")
        record_property("burst", {"queue": queue_size, "send_rate": n / send_s,
                                  "processed": smp["processed"],
                                  "overflow": smp["queue_overflow"],
                                  "max_depth": s["queue"]["max_depth"]})
        # every message accounted for: processed or counted as overflow, nothing else
        assert smp["processed"] + smp["queue_overflow"] == n
        assert not smp["rejected"]
        assert all(v == 0 for r in smp["dropped"].values() for v in r.values())
        assert s["queue"]["max_depth"] <= queue_size              # bounded memory
        if queue_size >= n:
            assert smp["queue_overflow"] == 0                     # it all fits: 0 lost
        pub.undeclare()
    finally:
        agent.close()
