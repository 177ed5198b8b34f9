"""pwmp.agent.replay sources: the t = row · dt timeline, seq, segment, batches, loops."""

import msgpack
import numpy as np
import pytest

from pwmp.agent import wire
from pwmp.agent.join import Joiner
from pwmp.agent.replay import ReplayError, recording_messages, source_passes
from pwmp.models.core.recording import Recording


def rec(n_traj=2, n=7, axes=2, qd=False):
    t = np.concatenate([np.arange(n) * 0.004 for _ in range(n_traj)])
    rows = n * n_traj
    rng = np.random.default_rng(0)
    return Recording(t=t, q=rng.normal(size=(rows, axes)), tau=rng.normal(size=(rows, axes)),
                     trajectory=np.repeat(np.arange(n_traj), n),
                     qd=rng.normal(size=(rows, axes)) if qd else None)


def decoded(messages):
    out = []
    for m in messages:
        dec = {"joint_states": wire.decode_joint_states,
               "joint_torques": wire.decode_joint_torques,
               "joint_samples": wire.decode_joint_samples}[m.suffix]
        out.append((m, dec(m.payload)))
    return out


def test_single_samples_on_the_row_timeline_with_seq_and_segment():
    r = rec()
    msgs = decoded(recording_messages(r))
    assert [m.suffix for m, _ in msgs[:2]] == ["joint_states", "joint_torques"]
    states = [b for m, b in msgs if m.suffix == "joint_states"]
    t = np.concatenate([b.t for b in states])
    np.testing.assert_allclose(t, np.arange(14) * 0.004, rtol=0, atol=1e-15)
    assert np.concatenate([b.seq for b in states]).tolist() == list(range(14))
    assert np.concatenate([b.segment for b in states]).tolist() == [0] * 7 + [1] * 7
    assert sum(m.samples for m, _ in msgs) == 14
    assert msgpack.unpackb(msgs[0][0].payload)["t"] == 0.0   # one sample: scalar t


def test_batches_never_span_trajectories_and_carry_qd():
    r = rec(qd=True)
    msgs = decoded(recording_messages(r, batch=5, combined=True))
    assert [b.t.shape[0] for _, b in msgs] == [5, 2, 5, 2]
    assert all(b.qd is not None and b.tau.shape == (b.t.shape[0], 2) for _, b in msgs)
    np.testing.assert_array_equal(np.concatenate([b.q for _, b in msgs]), r.q)


def test_joined_replay_resets_at_each_trajectory_and_loops_keep_increasing():
    r = rec()
    j = Joiner()
    segs = []
    for i in range(2):                               # two passes of --loop
        for m, b in decoded(recording_messages(r, batch=3, loop_index=i)):
            segs += j.add_states(b) if m.suffix == "joint_states" else j.add_torques(b)
    assert j.dropped_total == 0
    assert [s.reset for s in segs].count(True) == 3 and j.counts["segments"] == 3
    t = np.concatenate([s.t for s in segs])
    np.testing.assert_allclose(t, np.arange(28) * 0.004, atol=1e-12)


def test_source_errors(tmp_path):
    with pytest.raises(ReplayError, match="not found"):
        source_passes(tmp_path / "nope.csv")
    (tmp_path / "x.mcap").write_bytes(b"")
    with pytest.raises(ReplayError, match="--batch"):
        source_passes(tmp_path / "x.mcap", batch=5)
    with pytest.raises(ReplayError, match="batch"):
        list(recording_messages(rec(), batch=0))
