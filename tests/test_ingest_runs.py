"""A backlog worked off as runs gives what message-by-message ingestion gives.

The agent's worker (:class:`pwmp.agent.ingest.RobotInput`) decodes and joins a backlog of
single-sample messages of one robot as one run (:func:`pwmp.agent.wire.decode_single_run`, :meth:`Joiner.add_pair_run`,
:meth:`Joiner.add_sample_run`). Random streams — alternating or not, states or torques
first, with and without ``seq``/``segment``/``qd``, gaps, duplicates, time going
backwards, partners outside the tolerance or the timeout, malformed and NaN payloads,
JSON messages — are fed through the real worker step (:meth:`pwmp.agent.worker.AgentWorker.step`) in random chunks, once as it is
and once with the run path switched off; the pipeline inputs, the join counters and
the rejection counters must be identical.
"""

from __future__ import annotations

import json
import random
from pathlib import Path

import msgpack
import numpy as np
import pytest

from pwmp.agent import wire
from pwmp.agent.config import AgentConfig, RobotConfig
from pwmp.agent.join import JoinParams, Joiner
from pwmp.agent.worker import AgentWorker
from pwmp.agent.wire import StateBatch, TorqueBatch

N_AXES = 4


class RecordingPipeline:
    """What the worker hands a pipeline: every update's arrays and every reset."""

    n_axes = N_AXES
    model_id = "recording"
    states: tuple = ()
    unmonitored_axes: tuple = ()

    def __init__(self):
        self.calls: list = []

    def update(self, t, q, tau, qd=None):
        self.calls.append(("update", t.tobytes(), q.tobytes(), tau.tobytes(),
                           None if qd is None else qd.tobytes()))
        return _Out()

    def reset(self):
        self.calls.append(("reset",))

    def rows(self) -> tuple:
        """The rows in order, which rows carry qd, and the row numbers where resets
        fall (how the rows are cut into updates is free)."""
        t, q, tau, qd, has_qd, resets, n = [], [], [], [], [], [], 0
        for call in self.calls:
            if call[0] == "reset":
                resets.append(n)
                continue
            rows = np.frombuffer(call[1])
            t.append(call[1])
            q.append(call[2])
            tau.append(call[3])
            has_qd += [call[4] is not None] * rows.shape[0]
            if call[4] is not None:
                qd.append(call[4])
            n += rows.shape[0]
        return (b"".join(t), b"".join(q), b"".join(tau), b"".join(qd), has_qd,
                sorted(set(resets)), n)


class _Out:
    t = np.zeros(0)
    events: tuple = ()
    in_domain = None


def runtime(params: JoinParams) -> AgentWorker:
    rc = RobotConfig("r", Path("unused.pwmp"), "robots")
    cfg = AgentConfig(robots=(rc,))
    rt = AgentWorker(cfg, [RecordingPipeline()])
    rt.robots[0].input.joiner = Joiner(params)
    return rt


def stream(seed: int) -> tuple[JoinParams, list]:
    """A random input stream of one robot: (kind, payload, encoding) items."""
    rng = random.Random(seed)
    params = JoinParams(tolerance=rng.choice([0.5e-3, 2e-3]),
                        max_wait=rng.choice([0.02, 0.1]),
                        max_gap=rng.choice([0.01, 0.1]),
                        use_seq=rng.random() < 0.8)
    mode = rng.choice(["pairs", "pairs", "torque_first", "samples", "mixed"])
    use_seq, use_seg, use_qd = (rng.random() < 0.6 for _ in range(3))
    offset = rng.choice([0.0, 0.0, 0.0, -0.05, 0.02])     # the torques' clock offset
    t, seq, seg, items = 1.0, 0, 0, []
    vec = np.random.default_rng(seed)

    def pack(msg, bad=None):
        if bad == "json":
            return json.dumps(msg).encode(), wire.JSON
        if bad == "garbage":
            return b"\xc1\x00garbage", wire.MSGPACK
        return msgpack.packb(msg), wire.MSGPACK

    for _ in range(rng.randint(1, 120)):
        r = rng.random()
        t += 0.004 if r < 0.85 else rng.choice([0.2, 0.03, -0.01, 0.0])
        seq += 1 if rng.random() < 0.95 else rng.choice([0, -1, 5])
        seg += rng.random() < 0.05
        q = vec.random(N_AXES).tolist()
        tau = vec.random(N_AXES).tolist()
        if rng.random() < 0.02:
            q[1] = float("nan")
        common = {}
        if use_seq:
            common["seq"] = seq
        if use_seg:
            common["segment"] = seg
        bad = rng.choice(["json", "garbage"]) if rng.random() < 0.03 else None
        skew = 0.0 if rng.random() < 0.9 else rng.choice([1e-3, 0.05, 0.3, -1e-3, -0.05])
        s_msg = {"t": t, "q": q, **common}
        if use_qd or rng.random() < 0.02:
            s_msg["qd"] = vec.random(N_AXES).tolist()
        t_msg = {"t": t + offset + skew, "tau": tau, **common}
        if use_seq and rng.random() < 0.02:
            t_msg["seq"] = seq + 1                          # seq mismatch
        kind_now = mode if mode != "mixed" else rng.choice(
            ["pairs", "torque_first", "samples", "states_only", "pairs"])
        if kind_now == "samples":
            msg = {**s_msg, "tau": tau}
            items.append(("sample", *pack(msg, bad)))
            continue
        pair = [("state", *pack(s_msg, bad)), ("torque", *pack(t_msg))]
        if kind_now == "torque_first":
            pair.reverse()
        if kind_now == "states_only" or rng.random() < 0.03:
            pair = pair[:1]                                # partner never comes
        if rng.random() < 0.03:
            pair = pair + pair[-1:]                        # duplicate message
        items.extend(pair)
    return params, items


def feed(items: list, params: JoinParams, seed: int, runs: bool, monkeypatch) -> tuple:
    rt = runtime(params)
    if not runs:
        monkeypatch.setattr(rt.robots[0].input, "_run", lambda messages: None)
    rng = random.Random(seed + 1000)
    i = 0
    while i < len(items):
        k = rng.choice([1, 2, 3, 7, 40, 1000])
        rt.step([(0, kind, payload, enc, 0.0) for kind, payload, enc in items[i:i + k]],
                0.0)
        i += k
    robot = rt.robots[0]
    return (robot.pipeline.rows(), repr(robot.input.joiner.counts),
            dict(robot.input.rejected))


@pytest.mark.parametrize("seed", range(300))
def test_runs_are_message_by_message(seed, monkeypatch):
    params, items = stream(seed)
    fast = feed(items, params, seed, True, monkeypatch)
    slow = feed(items, params, seed, False, monkeypatch)
    assert fast == slow


def _pair_items(n, skip=()):
    rng = np.random.default_rng(2)
    items = []
    for i in range(n):
        t = 1.0 + 0.004 * i
        for kind, name in (("state", "q"), ("torque", "tau")):
            if (kind, i) not in skip:
                items.append((0, kind, msgpack.packb({"t": t, name: rng.random(4).tolist(),
                                                      "seq": i}), wire.MSGPACK, 0.0))
    return items



def spy_pair_runs(monkeypatch) -> list:
    """``(pairs, taken)`` of every :meth:`Joiner.add_pair_run` call from now on."""
    calls = []
    original = Joiner.add_pair_run

    def spy(self, states, torques, **kw):
        out = original(self, states, torques, **kw)
        calls.append((states.t.shape[0], out is not None))
        return out
    monkeypatch.setattr(Joiner, "add_pair_run", spy)
    return calls

def test_runs_are_taken_on_a_clean_backlog(monkeypatch):
    """The run path is not only equivalent but used: a clean alternating backlog goes
    through one add_pair_run call and one pipeline update."""
    items = _pair_items(50)
    rt = runtime(JoinParams())
    calls = spy_pair_runs(monkeypatch)
    rt.step(items[:-1], 0.0)                  # 49 pairs and one state left waiting
    robot = rt.robots[0]
    assert calls == [(49, True)]
    assert [c[0] for c in robot.pipeline.calls] == ["update"]
    assert robot.input.joiner.counts["joined"] == 49
    assert robot.input.joiner.counts["pending"]["state"] == 1
    rt.step(items[-1:], 0.0)
    assert robot.input.joiner.counts["joined"] == 50


def test_decode_single_run_stacks_the_single_decodes():
    rng = np.random.default_rng(1)
    msgs = [{"t": 0.1 * i, "q": rng.random(4).tolist(), "qd": rng.random(4).tolist(),
             "seq": i, "segment": 3} for i in range(20)]
    payloads = [msgpack.packb(m) for m in msgs]
    run = wire.decode_single_run("state", payloads, 4)
    one = [wire.decode_joint_states(p, 4) for p in payloads]
    assert isinstance(run, StateBatch)
    for name in ("t", "q", "qd", "seq", "segment"):
        want = np.concatenate([getattr(b, name) for b in one])
        got = getattr(run, name)
        assert got.dtype == want.dtype and np.array_equal(got, want)
    # anything unusual: None, and the caller decodes one by one
    assert wire.decode_single_run("state", payloads[:3] + [b"\xc1"], 4) is None
    assert wire.decode_single_run("state", payloads, 5) is None
    mixed = payloads[:3] + [msgpack.packb({"t": 9.0, "q": [0.0] * 4, "seq": 9})]
    assert wire.decode_single_run("state", mixed, 4) is None       # qd on some only
    batch = msgpack.packb({"t": [1.0, 2.0], "q": [[0.0] * 4] * 2})
    assert wire.decode_single_run("state", [batch], 4) is None      # not single
    nan = msgpack.packb({"t": 1.0, "tau": [0.0, float("nan"), 0.0, 0.0]})
    assert wire.decode_single_run("torque", [nan], 4) is None
    assert isinstance(wire.decode_single_run(
        "torque", [msgpack.packb({"t": 1.0, "tau": [0.0] * 4})], 4), TorqueBatch)


def test_pair_run_refuses_what_it_cannot_vouch_for():
    def batches(ts, tt, ss=None, st=None):
        k = len(ts)
        return (StateBatch(np.array(ts), np.zeros((k, 4)),
                           seq=None if ss is None else np.array(ss)),
                TorqueBatch(np.array(tt), np.ones((k, 4)),
                            seq=None if st is None else np.array(st)))
    j = Joiner(JoinParams(tolerance=1e-3, max_wait=0.1))
    before = repr(j.counts)
    assert j.add_pair_run(*batches([1.0, 1.004], [1.0, 1.1])) is None    # tolerance
    assert j.add_pair_run(*batches([1.0, 1.004], [1.0, 1.004], [0, 1], [0, 2])) is None
    assert j.add_pair_run(*batches([1.0, 1.0], [1.0, 1.0])) is None      # duplicate
    assert j.add_pair_run(*batches([1.0, 1.2], [1.15, 1.3], [0, 1], [0, 1])) is None
    assert repr(j.counts) == before                                      # unchanged
    segs = j.add_pair_run(*batches([1.0, 1.004], [1.0002, 1.0041]))
    assert [s.t.tolist() for s in segs] == [[1.0, 1.004]] and j.counts["joined"] == 2
    j.add_states(batches([1.008], [1.008])[0])          # a state waits for its torque
    assert j.has_pending
    assert j.add_pair_run(*batches([1.012], [1.012])) is None


@pytest.mark.parametrize("case", ["pending partner", "lost torque", "malformed"])
def test_a_step_is_cut_into_runs_around_what_breaks_them(case, monkeypatch):
    """A step that starts with the partner of a sample left pending by the previous
    step, or with a lost or malformed message in the middle, still takes the clean
    stretches as runs (and gives what one by one gives: the random streams above)."""
    calls = spy_pair_runs(monkeypatch)
    rt = runtime(JoinParams())
    robot = rt.robots[0]
    if case == "pending partner":
        items = _pair_items(50)
        rt.step(items[:1], 0.0)              # s0 waits for its torque
        rt.step(items[1:], 0.0)              # τ0 one by one, then 49 pairs as a run
        assert calls == [(49, True)] and robot.input.joiner.counts["joined"] == 50
    elif case == "lost torque":
        # 20 pairs; s20 and s21 wait, τ21 drops s20 (unmatched) and pairs s21; 28 pairs
        rt.step(_pair_items(50, skip={("torque", 20)}), 0.0)
        assert calls == [(20, True), (28, True)]
        assert robot.input.joiner.counts["joined"] == 49
        assert robot.input.joiner.counts["dropped"]["state"]["unmatched"] == 1
    else:
        items = _pair_items(50)
        items[41] = (0, "torque", b"\xc1", wire.MSGPACK, 0.0)     # τ20 malformed
        rt.step(items, 0.0)
        assert calls == []           # the decoder refuses the run: one by one, once
        assert robot.input.rejected == {"malformed": 1}
        assert robot.input.joiner.counts["joined"] == 49


def test_an_integer_no_float_holds_is_one_rejection_not_a_lost_step():
    """JSON integers have no bound: 10**400 as a time or a joint value is a
    ``wrong_type`` rejection of that message; the rest of the step is processed."""
    huge = b'{"t": 1' + b"0" * 400 + b', "q": [1, 2, 3, 4], "tau": [1, 2, 3, 4]}'
    vec = b'{"t": 1.0, "q": [1' + b"0" * 400 + b', 2, 3, 4], "tau": [1, 2, 3, 4]}'
    good = [(0, "sample", msgpack.packb({"t": 2.0 + 0.004 * i, "q": [0.0] * 4,
                                         "tau": [0.0] * 4}), wire.MSGPACK, 0.0)
            for i in range(5)]
    rt = runtime(JoinParams())
    rt.step([(0, "sample", huge, wire.JSON, 0.0), (0, "sample", vec, wire.JSON, 0.0),
             *good], 0.0)
    robot = rt.robots[0]
    assert robot.input.rejected == {"wrong_type": 2}
    assert robot.pipeline.rows()[-1] == 5
