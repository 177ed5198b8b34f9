"""Localisation against each axis' own recent baseline (models/core/localisation.py)."""

import math
from dataclasses import replace

import numpy as np
import pytest

from pwmp.models.core.alarms import AlarmParams, AxisAlarmState, Condition, DetectorError
from pwmp.models.core.detector import Detector
from pwmp.models.core.localisation import (
    BASELINE_BLOCKS,
    Localisation,
    RatioBaseline,
    localise,
)
from pwmp.models.core.metrics import make_metric

IMMEDIATE = {"on_delay": 0.0, "off_delay": 0.0, "clear_ratio": 1.0}


def _detector(n_axes):
    """Mean metric, window 1, η = 1: ρ equals the candidate error."""
    return Detector(n_axes, [make_metric("mean", 1) for _ in range(n_axes)],
                    np.ones(n_axes), AlarmParams(**IMMEDIATE), "m")


def _chattering(seed=0, dt=0.01, k=9000, fault_at=6110):
    """Axis 2 chatters (bursts of ρ up to 24 every ~3 s), axes 1, 3 healthy (ρ ~ 0.2);
    from ``fault_at`` a fault lifts axis 3 to ρ 1.5."""
    rng = np.random.default_rng(seed)
    t = np.arange(k) * dt
    e = rng.uniform(0.05, 0.3, size=(k, 3))
    for s in range(100, k, 300):
        e[s:s + 40, 1] = rng.uniform(2.0, 24.0)
    e[fault_at:, 2] = 1.5
    return t, e


def _localisations(out):
    return [ev for ev in out.events if isinstance(ev, Localisation)]


def test_a_chattering_axis_does_not_capture_a_new_fault():
    t, e = _chattering()
    out = _detector(3).update(t, [e[:, [a]] for a in range(3)])
    at_fault = next(lo for lo in _localisations(out) if 3 in lo.active)
    assert at_fault.t == pytest.approx(t[6110])
    assert 2 in at_fault.active            # axis 2 was in a burst at that moment
    assert at_fault.faulty_axis == 3 and not at_fault.several
    assert at_fault.ranking[0][0] == 3
    # the rule without baseline (ρ alone) named the chattering axis
    states = [AxisAlarmState(condition=Condition.ACTIVE if a + 1 in at_fault.active
                             else Condition.NORMAL) for a in range(3)]
    plain = localise(at_fault.t, e[6110].tolist(), states)
    assert plain.faulty_axis == 2 and plain.several


def test_two_axes_moving_together_are_several():
    t, e = _chattering()
    e[6110:, 0] = 3.0                      # a contact lifting axes 1 and 3 at once
    out = _detector(3).update(t, [e[:, [a]] for a in range(3)])
    lo = next(lo for lo in _localisations(out) if {1, 3} <= set(lo.active))
    assert lo.several and lo.faulty_axis == 1


def test_without_history_the_largest_ratio_is_named():
    st = [AxisAlarmState(condition=Condition.ACTIVE)] * 2
    lo = localise(0.0, [1.5, 4.0], st, peak=[math.nan, 0.3])
    assert lo.faulty_axis == 2 and lo.several
    # an axis at its own recent peak does not move
    lo = localise(0.0, [1.5, 4.0], st, peak=[0.2, 8.0])
    assert lo.faulty_axis == 1 and not lo.several
    assert [a for a, _ in lo.ranking] == [1, 2]


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_baseline_batches_equal_samples(seed):
    rng = np.random.default_rng(seed)
    k, n = 3000, 3
    t = np.cumsum(rng.exponential(0.05, k)) + 100.0
    t[1500:] += 200.0                      # a gap longer than the horizon
    r = rng.exponential(1.0, (k, n))
    r[rng.random((k, n)) < 0.2] = np.nan
    one, batch = RatioBaseline(n), RatioBaseline(n)
    cuts = np.sort(rng.choice(np.arange(1, k), 40, replace=False))
    peaks_one = []
    for i in range(k):
        one.observe1(float(t[i]), r[i].tolist())
        peaks_one.append(one.peak(float(t[i])))
    peaks_batch = []
    for lo, hi in zip(np.r_[0, cuts], np.r_[cuts, k]):
        batch.observe(t[lo:hi], r[lo:hi])
        peaks_batch += [batch.peak(float(ti)) for ti in t[lo:hi]]
    np.testing.assert_array_equal(np.array(peaks_one), np.array(peaks_batch))
    # the peak is the max over the completed blocks of the horizon, nothing newer
    i = 1200
    b = math.floor(t[i])
    sel = (np.floor(t) >= b - BASELINE_BLOCKS) & (np.floor(t) < b)
    np.testing.assert_array_equal(peaks_one[i], np.nanmax(r[sel], axis=0))
    assert len(one._done) <= BASELINE_BLOCKS + 1      # bounded memory


def test_baseline_parameters_are_checked():
    with pytest.raises(DetectorError, match="block_s"):
        RatioBaseline(2, block_s=0.0)
    with pytest.raises(DetectorError, match="n_blocks"):
        RatioBaseline(2, n_blocks=0)


def test_single_samples_give_the_batch_localisations():
    t, e = _chattering(k=7000)
    a, b = _detector(3), _detector(3)
    batch = _localisations(a.update(t, [e[:, [j]] for j in range(3)]))
    one = []
    for i in range(t.size):
        one += _localisations(b.update(t[i:i + 1], [e[i:i + 1, [j]] for j in range(3)]))
    assert [lo.to_dict() for lo in one] == [lo.to_dict() for lo in batch]


def test_several_is_carried_to_the_wire_the_view_and_mqtt():
    from pwmp.agent import wire
    from pwmp.agent.bridges.mqtt import localisation_payload
    from pwmp.agent.bridges.view import RobotView

    body = Localisation(1.0, 1, [1, 3], [(1, 3.0), (3, 1.5)], True, "m", 7).to_dict()
    msg = wire.localisation_message(body)
    assert msg["several"] is True and wire.localisation_message({})["several"] is False
    v = RobotView("r1")
    v.apply_status({"axes": [{"type": "state", "axis": a, "condition": "normal",
                              "acked": True, "latched": False, "severity": 0,
                              "peak_ratio": None} for a in (1, 2, 3)]})
    assert v.apply_localisation(msg)
    assert localisation_payload(v)["several"] is True and v.to_dict()["several"]
    # the flag alone changing is a change
    assert v.apply_localisation({**msg, "several": False})
    assert localisation_payload(v)["several"] is False


def test_pwmp_detect_report_carries_several():
    """Two axes faulted at the same instant: the offline report (``pwmp detect``
    JSON) flags the second onset as several, with its localisation."""
    from pwmp.models.core.calibration import CalibrationConfig
    from pwmp.models.core.pipeline import detect_recording
    from pwmp.models.fit import autotune as at
    from pwmp.models.sim.faults import inject_fault
    from pwmp.models.sim.oracle import OracleModel
    from pwmp.models.sim.simulate import simulate

    rec = simulate(4, 6.0, seed=11)
    oracle = OracleModel.from_recording(rec)
    cals = at.calibrate_metrics(oracle, rec.select_trajectories([0, 1, 2]), ["mean"],
                                CalibrationConfig(window=100))["mean"]
    for a, c in zip(oracle.axes, cals):
        a.calibration = c
    test = rec.select_trajectories([3])
    faulty = inject_fault(test, "bias", 1, 0.5, 2.0, 5.0)
    both = faulty.tau + inject_fault(test, "bias", 2, 0.5, 2.0, 5.0).tau - test.tau
    faulty = replace(faulty, tau=both)     # the fault column holds one axis a row
    report, *_ = detect_recording(oracle, faulty)
    assert report["alarms"] and all("several" in iv for iv in report["alarms"])
    first = {iv["axis"]: iv for iv in report["alarms"] if iv["start"] >= 2.0 * 250}
    assert {1, 2} <= set(first)
    assert any(iv["several"] for iv in first.values())
