"""Stream epochs: a restarted producer starts over, a late sample is refused.

The rule (``agent/join.py``, ``docs/wire.md``): a message whose first ``t`` is earlier
than its stream's previous sample by more than ``join.epoch_back``, or whose ``seq`` goes
back while ``t`` goes forward, starts a new epoch; a smaller step back is
``out_of_order``. Checked on the join alone, through :class:`RobotInput` (the log line)
and on the status reply's dictionary.
"""

from __future__ import annotations

import logging

import msgpack
import numpy as np
import pytest

from pwmp.agent.ingest import RobotInput
from pwmp.agent.join import Joiner, JoinParams
from pwmp.agent.wire import SampleBatch, StateBatch, TorqueBatch

N = 2
DT = 4e-3


def _q(t):
    return np.column_stack([t, -t])


def states(t, seq=None):
    t = np.atleast_1d(np.asarray(t, float))
    return StateBatch(t=t, q=_q(t), qd=None,
                      seq=None if seq is None else np.atleast_1d(seq).astype(np.int64))


def torques(t, seq=None, scale=100.0):
    t = np.atleast_1d(np.asarray(t, float))
    return TorqueBatch(t=t, tau=scale * _q(t),
                       seq=None if seq is None else np.atleast_1d(seq).astype(np.int64))


def samples(t, seq=None):
    t = np.atleast_1d(np.asarray(t, float))
    return SampleBatch(t=t, q=_q(t), tau=100 * _q(t), qd=None,
                       seq=None if seq is None else np.atleast_1d(seq).astype(np.int64))


def feed_pairs(j, t, seq=None, scale=100.0):
    """States then torques of the same rows, one message per row."""
    out = []
    for i, ti in enumerate(t):
        s = None if seq is None else seq[i]
        out += j.add_states(states(ti, s))
        out += j.add_torques(torques(ti, s, scale))
    return out


def test_time_jumping_back_starts_an_epoch_with_a_reset_and_no_mixing():
    j = Joiner()
    old = np.arange(100) * DT + 50.0          # a replay, 50.0 .. 50.396 s
    new = np.arange(100) * DT                 # the same producer again, from 0
    out = feed_pairs(j, old) + feed_pairs(j, new, scale=-100.0)
    c = j.counts
    assert c["epochs"] == 1 and c["joined"] == 200 and j.dropped_total == 0
    assert c["last_epoch"] == {"stream": "state", "cause": "time",
                               "from_t": old[-1], "to_t": 0.0, "epoch": 1}
    resets = [s for s in out if s.reset]
    assert len(resets) == 1 and resets[0].t[0] == 0.0
    t = np.concatenate([s.t for s in out])
    tau = np.concatenate([s.tau for s in out])
    np.testing.assert_array_equal(t, np.concatenate([old, new]))
    # every new state paired with a new torque (sign -), every old with an old one
    np.testing.assert_array_equal(np.sign(tau[:100, 0]), np.sign(old))
    assert (tau[101:, 0] < 0).all()


def test_a_sample_late_by_less_than_the_bound_is_out_of_order_not_an_epoch():
    j = Joiner(JoinParams(epoch_back=1.0))
    feed_pairs(j, np.arange(400) * DT)        # up to 1.596 s
    j.add_states(states(1.596 - 0.9))         # 0.9 s late: refused, counted
    j.add_torques(torques(1.0))
    c = j.counts
    assert c["epochs"] == 0 and c["last_epoch"] is None
    assert c["dropped"]["state"]["out_of_order"] == 1
    assert c["dropped"]["torque"]["out_of_order"] == 1
    # and the stream goes on where it was
    feed_pairs(j, 1.6 + np.arange(3) * DT)
    assert j.counts["joined"] == 403 and j.counts["epochs"] == 0


def test_the_bound_is_a_parameter():
    j = Joiner(JoinParams(epoch_back=0.5))
    feed_pairs(j, np.arange(400) * DT)
    j.add_states(states(1.596 - 0.9))         # 0.9 s back > 0.5 s: a restart
    assert j.counts["epochs"] == 1
    with pytest.raises(ValueError, match="epoch_back"):
        JoinParams(epoch_back=0.0)


def test_seq_reset_with_time_going_on_is_an_epoch():
    """A restarted controller on a wall clock: t goes on, seq starts again."""
    j = Joiner()
    t = np.arange(50) * DT
    feed_pairs(j, t, seq=np.arange(1000, 1050))
    out = feed_pairs(j, t[-1] + DT + t, seq=np.arange(50))
    c = j.counts
    assert c["epochs"] == 1 and c["last_epoch"]["cause"] == "seq"
    assert c["joined"] == 100 and j.dropped_total == 0
    assert out[0].reset


def test_seq_back_with_time_back_within_the_bound_is_late():
    j = Joiner()
    feed_pairs(j, np.arange(50) * DT, seq=np.arange(50))
    j.add_states(states(10 * DT, 10))
    assert j.counts["epochs"] == 0
    assert j.counts["dropped"]["state"]["out_of_order"] == 1


def test_a_straggler_of_the_old_epoch_is_never_joined_with_new_samples():
    """State restarted; one old torque still arrives, then the new torques."""
    j = Joiner()
    feed_pairs(j, np.arange(10) * DT + 40.0)
    out = j.add_states(states(0.0))                       # epoch 1
    out += j.add_torques(torques(40.0 + 10 * DT))          # old straggler
    out += feed_pairs(j, (np.arange(10) + 1) * DT, scale=-100.0)
    c = j.counts
    assert c["epochs"] == 2
    tau = np.concatenate([s.tau for s in out]) if out else np.empty((0, N))
    # only new with new: the new state at 0 timed out behind the straggler, the one at
    # DT passed it unmatched, then the new torque's jump back from the straggler started
    # epoch 2 and dropped the straggler as restart; all counted
    assert (tau[:, 0] < 0).all() and len(tau) == 9
    assert c["dropped"]["torque"]["restart"] == 1
    n_in = {"state": 21, "torque": 21}
    for stream, n in n_in.items():
        assert c["joined"] + c["pending"][stream] + sum(
            c["dropped"][stream].values()) == n


def test_pending_samples_of_the_old_epoch_are_counted_as_restart():
    j = Joiner()
    t = np.arange(10) * DT + 20.0
    j.add_states(states(t))                   # no torques came: 10 pending
    assert j.counts["pending"]["state"] == 10
    j.add_states(states(0.0))
    c = j.counts
    assert c["epochs"] == 1 and c["pending"]["state"] == 1
    assert c["dropped"]["state"]["restart"] == 10
    # conservation: 11 states = joined 0 + pending 1 + dropped 10
    assert c["joined"] + c["pending"]["state"] + sum(c["dropped"]["state"].values()) == 11


def test_joint_samples_restart_in_batches_takes_the_fast_path_after():
    j = Joiner()
    a = j.add_samples(samples(np.arange(250) * DT + 5.0, np.arange(250)))
    b = j.add_samples(samples(np.arange(250) * DT, np.arange(250)))
    assert j.counts["epochs"] == 1 and j.counts["direct"] == 500
    assert [s.reset for s in a + b] == [False, True]
    # a whole second replay as a run of single-sample messages: refused as a run (it
    # goes back), so the caller goes one by one, where the epoch starts
    assert j.add_sample_run(samples([0.0, DT], [0, 1])) is None


def _payload(kind, t, seq):
    d = {"t": t, "q": [t, -t], "seq": seq}
    if kind == "torque":
        d = {"t": t, "tau": [t, -t], "seq": seq}
    return (kind, msgpack.packb(d), "application/msgpack")


def test_robot_input_logs_the_new_epoch_once(caplog):
    ri = RobotInput("r1", N)
    first = [_payload(k, 30.0 + i * DT, i) for i in range(20) for k in ("state", "torque")]
    again = [_payload(k, i * DT, i) for i in range(20) for k in ("state", "torque")]
    with caplog.at_level(logging.WARNING, logger="pwmp.agent"):
        ri.take(first)
        assert not caplog.records
        segs = ri.take(again)
    assert sum(s.t.shape[0] for s in segs) == 20
    lines = [r.getMessage() for r in caplog.records]
    assert len(lines) == 1, lines
    assert "r1: stream restarted (time went back on state" in lines[0]
    assert "epoch 1" in lines[0]
    assert ri.joiner.counts["epochs"] == 1 and ri.joiner.dropped_total == 0
    assert ri.samples_in == {"state": 40, "torque": 40, "sample": 0}


def test_status_publishes_epochs():
    from pwmp.agent.counters import RobotCounters
    from pwmp.agent.status import sample_status

    j = Joiner()
    feed_pairs(j, np.arange(5) * DT + 9.0)
    feed_pairs(j, np.arange(5) * DT)
    d = sample_status({"in_state": 10}, {}, j.counts, {}, RobotCounters(N), (),
                      {"state": 10, "torque": 10}).to_dict()
    assert d["in"] == {"state": 10, "torque": 0, "sample": 0}      # messages
    assert d["in_samples"] == {"state": 10, "torque": 10, "sample": 0}
    assert d["epochs"] == 1
    assert d["last_epoch"]["from_t"] == pytest.approx(9.016)
    assert d["last_epoch"]["to_t"] == 0.0
    assert d["dropped"]["state"]["restart"] == 0


def test_the_detector_restarts_its_clock_and_its_running_timers():
    """After an epoch, times earlier than the last are accepted, and an on-delay that
    ran on the old clock does not count across the restart."""
    from pwmp.models.core.alarms import AlarmParams, Condition, DetectorError
    from pwmp.models.core.detector import Detector
    from pwmp.models.core.metrics import MeanMetric

    det = Detector(1, [MeanMetric(1)], [1.0], AlarmParams(on_delay=0.5))
    hot = [np.full((1, 1), 2.0)]
    det.update(np.array([100.0]), hot)
    assert det.states[0].condition is Condition.PENDING
    with pytest.raises(DetectorError, match="non-decreasing"):
        det.update(np.array([0.0]), hot)
    det.new_epoch()
    assert det.states[0].condition is Condition.NORMAL
    det.update(np.array([0.0]), hot)          # accepted: the clock starts over
    assert det.states[0].condition is Condition.PENDING
    det.update(np.array([0.6]), hot)
    assert det.states[0].condition is Condition.ACTIVE
