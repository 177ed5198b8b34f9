"""A lost sample must not become a false alarm.

The feature stencils assume the model's sample period; fed across a missing sample they
see a wrong spacing, q̈ spikes and so does the residual. The agent caps the join's
``max_gap`` at 1.5 sample periods of the robot's model (``pwmp.agent.worker.sample_join``), so a
missing sample is a gap: derivative buffers reset, counted in ``status.samples.gaps``.
Real model (the session fixture of ``conftest.py``), real pipeline, the runtime's worker
step; no network needed.
"""

import sys
from pathlib import Path

import msgpack
import numpy as np
import pytest

from pwmp.agent import wire
from pwmp.agent.config import parse_config
from pwmp.agent.join import JoinParams
from pwmp.agent.runtime import default_pipeline_factory
from pwmp.agent.worker import AgentWorker, sample_join

sys.path.insert(0, str(Path(__file__).parent))


def test_max_gap_is_capped_at_the_models_period():
    class Model:
        class features:
            dt = 0.004

    class Pipeline:
        model = Model

    assert sample_join(JoinParams(), Pipeline()).max_gap == pytest.approx(0.006)
    assert sample_join(JoinParams(max_gap=0.005), Pipeline()).max_gap == 0.005
    assert sample_join(JoinParams(), object()) == JoinParams()      # no model: as is


def _onsets(model_file, rec, drop_every: int) -> tuple[int, int]:
    """Alarm onsets and gaps when every ``drop_every``-th sample never arrives."""
    cfg = parse_config({"zenoh": {"mode": "client", "connect": ["tcp/127.0.0.1:9"]},
                        "robots": [{"name": "r1", "model": str(model_file)}]})
    pipeline = default_pipeline_factory(cfg.robots[0], cfg)
    worker = AgentWorker(cfg, [pipeline])
    robot = worker.robots[0]
    onsets = []
    dt = pipeline.model.features.dt
    keep = np.ones(rec.q.shape[0], bool)
    if drop_every:
        keep[drop_every::drop_every] = False
    items = []
    for i in np.flatnonzero(keep):
        items.append((0, "sample", msgpack.packb({
            "t": float(i * dt), "q": rec.q[i].tolist(), "tau": rec.tau[i].tolist(),
            "segment": int(rec.trajectory[i])}), wire.MSGPACK, 0.0))
    for k in range(0, len(items), 500):
        onsets += [out.message.get("kind")
                   for out in worker.step(items[k:k + 500], 0.0)]
    return onsets.count("active"), robot.input.joiner.counts["gaps"]


def test_a_lost_sample_is_a_gap_not_a_false_alarm(model_file):
    from pwmp.models.sim.simulate import simulate

    rec = simulate(2, 20.0, seed=7)
    base, base_gaps = _onsets(model_file, rec, 0)
    lossy, gaps = _onsets(model_file, rec, 250)         # one sample a second lost
    n_lost = (rec.q.shape[0] - 1) // 250
    assert base_gaps == 0 and gaps == n_lost
    assert lossy <= base                                  # no alarm the losses made
