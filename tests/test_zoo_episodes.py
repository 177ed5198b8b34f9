"""The zoo benchmark's fault episodes: the fault only inside its window, the onsets
counted in the detection window, the chattering summary."""

from __future__ import annotations

import math
import sys
from pathlib import Path

import numpy as np
import pytest

from pwmp.models.core.alarms import AlarmParams
from pwmp.models.core.features import FeatureSpec
from pwmp.models.fit import autotune as at
from pwmp.models.sim.zoo import robot

BENCH = Path(__file__).resolve().parents[1] / "benchmarks"
sys.path.insert(0, str(BENCH))

import zoo_episodes as ze  # noqa: E402
import zoo_scoring as zs  # noqa: E402


def test_faulty_tau_adds_the_fault_on_its_window_only():
    tau = np.arange(10.0)
    d = np.full(10, 2.0)
    f = ze.faulty_tau(tau, d, 0.5, 3, 6)
    np.testing.assert_array_equal(f[:3], tau[:3])
    np.testing.assert_array_equal(f[6:], tau[6:])
    np.testing.assert_array_equal(f[3:6], tau[3:6] + 1.0)
    assert tau[4] == 4.0  # the input is not modified


def test_chattering_counts_detected_episodes_and_minutes_of_window():
    # (excited, detected, delay, loc, onsets, window s)
    ex = [(True, True, 0.1, True, 1, 6.0), (True, True, 0.2, True, 3, 6.0),
          (True, False, math.nan, None, 0, 6.0), (True, True, 0.3, True, None, 6.0)]
    c = ze.chattering(ex)
    assert c["onsets_per_episode"] == 2.0          # (1 + 3) / 2 counted detections
    assert c["one_onset_share"] == 0.5
    assert c["onsets_max"] == 3
    assert c["onsets_per_minute"] == pytest.approx(4 / (18 / 60))
    assert math.isnan(ze.chattering([])["onsets_per_episode"])


@pytest.fixture(scope="module")
def oracle_episodes():
    bot = robot("scara-7")
    rec, truth = bot.simulate(4, 9.0, seed=2)
    spec = FeatureSpec(n_axes=4, dt=1.0 / bot.rate_hz)
    scale = np.percentile(np.abs(rec.tau), 99, axis=0)
    s = zs.Scored("oracle", None, zs.oracle_factory(bot, {rec.source: truth}, spec, scale))
    cals = {"oracle": zs.calibrate(s, rec.select_trajectories([0, 1]))}
    grid = {"bias": (ze.PAPER["bias"],)}
    ep_rec = rec.select_trajectories([2, 3])

    def run(params):
        return ze.episodes([s], cals, ep_rec, grid, at.Excitation(rec), params)
    return run


def test_a_held_alarm_does_not_hide_the_fault_onset(oracle_episodes):
    """The fault starts at the window: an off-delay longer than the trajectory gives
    the same first onsets (no alarm from a fault before its start) and one onset."""
    free = oracle_episodes(AlarmParams(off_delay=0.0))
    held = oracle_episodes(AlarmParams(off_delay=100.0))
    assert free.keys() == held.keys()
    hits = [k for k, v in free.items() if v[1]]
    assert hits, "the oracle detects the paper's bias fault"
    for k in free:
        assert free[k][1] == held[k][1]
        if free[k][1]:
            assert held[k][2] == free[k][2]      # same delay: same first onset
            assert held[k][4] == 1 <= free[k][4]  # held: one onset in the window
