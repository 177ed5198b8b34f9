"""Joiner: pairs by seq or time, never loses a sample without counting it."""

import numpy as np
import pytest

from pwmp.agent.join import DROP_REASONS, Joiner, JoinParams, Segment
from pwmp.agent.wire import SampleBatch, StateBatch, TorqueBatch

N = 2
DT = 1e-3


def states(t, seq=None, qd=False):
    t = np.atleast_1d(np.asarray(t, dtype=float))
    q = np.column_stack([t, -t])
    return StateBatch(t=t, q=q, qd=q * 10 if qd else None,
                      seq=None if seq is None else np.atleast_1d(seq).astype(np.int64))


def torques(t, seq=None):
    t = np.atleast_1d(np.asarray(t, dtype=float))
    return TorqueBatch(t=t, tau=np.column_stack([100 * t, 200 * t]),
                       seq=None if seq is None else np.atleast_1d(seq).astype(np.int64))


def cat(segments: list[Segment]):
    if not segments:
        return np.empty(0), np.empty((0, N)), np.empty((0, N))
    return (np.concatenate([s.t for s in segments]),
            np.concatenate([s.q for s in segments]),
            np.concatenate([s.tau for s in segments]))


def dropped(j: Joiner, stream: str) -> dict:
    return {k: v for k, v in j.counts["dropped"][stream].items() if v}


def test_exact_times_join_in_order_and_carry_partner_values():
    j = Joiner()
    t = np.arange(10) * DT
    assert j.add_states(states(t)) == []          # nothing to pair with yet
    seg = j.add_torques(torques(t))
    tt, q, tau = cat(seg)
    np.testing.assert_array_equal(tt, t)
    np.testing.assert_array_equal(q[:, 0], t)
    np.testing.assert_array_equal(tau[:, 0], 100 * t)   # the torque of the same time
    assert j.counts["joined"] == 10 and j.dropped_total == 0
    assert len(seg) == 1 and seg[0].reset is False and seg[0].qd is None


def test_time_within_tolerance_pairs_and_outside_does_not():
    j = Joiner(JoinParams(tolerance=2e-4))
    t = np.arange(5) * DT
    j.add_states(states(t))
    tt, _, _ = cat(j.add_torques(torques(t + 1.5e-4)))
    np.testing.assert_allclose(tt, t)              # state time stamps are emitted
    j2 = Joiner(JoinParams(tolerance=1e-4))
    j2.add_states(states(t))
    assert cat(j2.add_torques(torques(t + 1.5e-4)))[0].size == 0
    # each torque is later than its state by more than tol: the state is passed by
    c = j2.counts
    assert c["dropped"]["state"]["unmatched"] == 5
    assert c["pending"]["torque"] == 1             # the last torque still waits


def test_interleaved_one_by_one_arrival():
    j = Joiner()
    out = []
    for i in range(20):
        t = i * DT
        if i % 2:
            out += j.add_torques(torques(t))
            out += j.add_states(states(t))
        else:
            out += j.add_states(states(t))
            out += j.add_torques(torques(t))
    tt, _, _ = cat(out)
    np.testing.assert_allclose(tt, np.arange(20) * DT)
    assert np.all(np.diff(tt) > 0)


def test_seq_pairs_even_when_times_disagree():
    j = Joiner(JoinParams(tolerance=1e-6))
    t = np.arange(4) * DT
    j.add_states(states(t, seq=np.arange(4) + 100))
    tt, _, tau = cat(j.add_torques(torques(t + 0.3 * DT, seq=np.arange(4) + 100)))
    np.testing.assert_allclose(tt, t)
    np.testing.assert_allclose(tau[:, 0], 100 * (t + 0.3 * DT))


def test_seq_mismatch_counts_unmatched_on_the_earlier_side():
    j = Joiner()
    t = np.arange(6) * DT
    j.add_states(states(t, seq=[0, 1, 2, 3, 4, 5]))
    tt, _, _ = cat(j.add_torques(torques(t[[0, 2, 3, 5]], seq=[0, 2, 3, 5])))
    np.testing.assert_allclose(tt, t[[0, 2, 3, 5]])
    assert dropped(j, "state") == {"unmatched": 2}
    assert dropped(j, "torque") == {}


def test_seq_ignored_when_disabled_or_missing_on_one_side():
    t = np.arange(3) * DT
    j = Joiner(JoinParams(use_seq=False))
    j.add_states(states(t, seq=[0, 1, 2]))
    assert cat(j.add_torques(torques(t, seq=[7, 8, 9])))[0].size == 3
    j = Joiner()
    j.add_states(states(t, seq=[0, 1, 2]))
    assert cat(j.add_torques(torques(t)))[0].size == 3      # falls back on time


def test_missing_torque_is_counted_when_torque_stream_moves_past():
    j = Joiner()
    t = np.arange(10) * DT
    j.add_states(states(t))
    keep = np.array([i for i in range(10) if i != 4])
    tt, _, _ = cat(j.add_torques(torques(t[keep])))
    np.testing.assert_allclose(tt, t[keep])
    assert dropped(j, "state") == {"unmatched": 1}


def test_stalled_partner_stream_times_out_after_max_wait():
    j = Joiner(JoinParams(max_wait=5.5 * DT))
    for i in range(10):                            # torques never come
        j.add_states(states(i * DT))
    c = j.counts
    # entries older than latest_t - max_wait = 9 ms - 5.5 ms have been given up
    assert c["dropped"]["state"]["timeout"] == 4
    assert c["pending"]["state"] == 6
    j.flush()
    assert j.counts["dropped"]["state"]["timeout"] == 10
    assert j.counts["pending"]["state"] == 0


def test_a_batch_longer_than_max_wait_waits_for_the_partner_batch():
    """The horizon moves with each message's first sample: a 10-sample batch does not
    time its own samples out before the torques of the same span arrive."""
    j = Joiner(JoinParams(max_wait=5.5 * DT))
    t = np.arange(10) * DT
    assert cat(j.add_states(states(t)))[0].size == 0
    tt, _, _ = cat(j.add_torques(torques(t)))
    np.testing.assert_allclose(tt, t)
    assert j.dropped_total == 0
    j.add_states(states(10 * DT + t))              # torques stall from here on
    assert j.counts["dropped"]["state"]["timeout"] == 0
    j.add_states(states(np.array([25 * DT])))      # a later message: horizon 19.5 DT
    assert j.counts["dropped"]["state"]["timeout"] == 10


def test_pending_buffer_is_bounded():
    j = Joiner(JoinParams(max_pending=8, max_wait=1e9))
    j.add_torques(torques(np.arange(100) * DT))
    c = j.counts
    assert c["pending"]["torque"] == 8
    assert c["dropped"]["torque"]["overflow"] == 92


def test_duplicates_out_of_order_and_late_are_counted():
    j = Joiner()
    j.add_states(states([0.0, DT, 2 * DT]))
    j.add_torques(torques([0.0, DT, 2 * DT]))
    assert j.counts["joined"] == 3
    j.add_states(states(2 * DT))                   # same time again
    j.add_states(states(DT))                       # older than the last state
    j.add_torques(torques(2 * DT, seq=None))       # duplicate torque
    assert dropped(j, "state") == {"duplicate": 1, "out_of_order": 1}
    assert dropped(j, "torque") == {"duplicate": 1}
    # a torque that arrives after its time has been joined past is late
    j2 = Joiner()
    j2.add_states(states([0.0, 2 * DT]))
    j2.add_torques(torques([0.0]))
    j2.add_torques(torques([2 * DT]))
    j2.add_states(states([3 * DT]))
    j3_before = j2.counts["joined"]
    j2.add_torques(torques([3 * DT]))
    assert j2.counts["joined"] == j3_before + 1
    j4 = Joiner()
    j4.add_samples(SampleBatch(t=np.array([0.0, 5 * DT]), q=np.zeros((2, N)),
                               tau=np.zeros((2, N))))
    j4.add_states(states([DT]))                    # behind what was emitted
    j4.add_torques(torques([DT]))
    assert dropped(j4, "state") == {"late": 1} and dropped(j4, "torque") == {"late": 1}


def test_conservation_every_sample_is_emitted_pending_or_dropped():
    rng = np.random.default_rng(0)
    j = Joiner(JoinParams(max_pending=16, max_wait=20 * DT))
    t = np.arange(500) * DT
    ts = np.sort(rng.choice(t, 450, replace=False))
    tq = np.sort(rng.choice(t, 470, replace=False))
    out = []
    si = qi = 0
    while si < len(ts) or qi < len(tq):
        k = int(rng.integers(1, 8))
        if rng.random() < 0.5 and si < len(ts):
            out += j.add_states(states(ts[si:si + k]))
            si += k
        elif qi < len(tq):
            out += j.add_torques(torques(tq[qi:qi + k]))
            qi += k
    tt, q, tau = cat(out)
    assert np.all(np.diff(tt) > 0)
    np.testing.assert_allclose(q[:, 0], tt)                 # states' own values
    np.testing.assert_allclose(tau[:, 0], 100 * tt)          # matched by time
    c = j.counts
    for stream, n in (("state", len(ts)), ("torque", len(tq))):
        assert c["joined"] + c["pending"][stream] + sum(
            c["dropped"][stream].values()) == n
    # without overflow/timeout every common time stamp is joined
    assert c["joined"] <= len(np.intersect1d(ts, tq))
    assert c["joined"] >= len(np.intersect1d(ts, tq)) - sum(
        c["dropped"][s]["overflow"] + c["dropped"][s]["timeout"]
        for s in ("state", "torque")) - c["pending"]["state"] - c["pending"]["torque"]


def test_gap_starts_a_reset_segment():
    j = Joiner(JoinParams(max_gap=10 * DT))
    t = np.concatenate([np.arange(5) * DT, 1.0 + np.arange(5) * DT])
    j.add_states(states(t[:5]))
    seg = j.add_torques(torques(t[:5]))
    j.add_states(states(t[5:]))
    seg += j.add_torques(torques(t[5:]))
    assert [s.reset for s in seg] == [False, True]
    assert [len(s.t) for s in seg] == [5, 5]
    assert j.counts["gaps"] == 1
    # within one call the gap splits the returned segments
    j = Joiner(JoinParams(max_gap=10 * DT, max_wait=10.0))
    j.add_states(states(t))
    seg = j.add_torques(torques(t))
    assert [(len(s.t), s.reset) for s in seg] == [(5, False), (5, True)]
    # a gap across calls marks the first segment of the next call
    seg = j.add_samples(SampleBatch(t=np.array([2.0]), q=np.zeros((1, N)),
                                    tau=np.zeros((1, N))))
    assert seg[0].reset is True and j.counts["gaps"] == 2
    assert j.dropped_total == 0


def test_qd_presence_change_splits_segments():
    j = Joiner()
    j.add_states(states([0.0, DT], qd=True))
    j.add_states(states([2 * DT]))
    seg = j.add_torques(torques([0.0, DT, 2 * DT]))
    assert [None if s.qd is None else s.qd.shape for s in seg] == [(2, N), None]
    assert [s.reset for s in seg] == [False, False]


def test_joint_samples_pass_through_with_order_checks():
    j = Joiner()
    b = SampleBatch(t=np.array([0.0, DT]), q=np.ones((2, N)), tau=np.ones((2, N)),
                    qd=np.zeros((2, N)))
    seg = j.add_samples(b)
    assert len(seg) == 1 and seg[0].qd.shape == (2, N)
    assert j.add_samples(b) == []
    assert j.counts["direct"] == 2
    assert dropped(j, "sample") == {"duplicate": 1, "out_of_order": 1}


def test_counts_have_every_reason_for_every_stream():
    c = Joiner().counts
    assert set(c["dropped"]) == {"state", "torque", "sample"}
    for reasons in c["dropped"].values():
        assert tuple(reasons) == DROP_REASONS


@pytest.mark.parametrize("bad", [{"tolerance": -1.0}, {"max_wait": 0.0},
                                 {"max_pending": 0}, {"max_gap": -1.0},
                                 {"tolerance": float("nan")}])
def test_params_are_validated(bad):
    with pytest.raises(ValueError):
        JoinParams(**bad)
