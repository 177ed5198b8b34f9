"""Detector: the alarm transition table, batch ≡ stream, localisation, OOD, intervals."""

from __future__ import annotations

import itertools
import json

import numpy as np
import pytest
from numpy.testing import assert_array_equal

from pwmp.models.core.detector import (
    AlarmEvent,
    AlarmParams,
    AxisAlarmState,
    Condition,
    Detector,
    DetectorError,
    Localisation,
    Severity,
    ack_state,
    alarm_intervals,
    localise,
    next_state,
    reset_state,
    severity_of,
    transition_kinds,
)
from pwmp.models.core.errors import PwmpError
from pwmp.models.core.metrics import make_metric

N, P, A, C = Condition.NORMAL, Condition.PENDING, Condition.ACTIVE, Condition.CLEARING

# ---------------------------------------------------------------------------------
# the transition table, exhaustively
# ---------------------------------------------------------------------------------

STATES = {
    "normal": AxisAlarmState(),
    "pending": AxisAlarmState(P, since=0.0),
    "active": AxisAlarmState(A, acked=False, severity=Severity.LOW, active_since=0.0,
                             peak_ratio=1.2),
    "active_acked": AxisAlarmState(A, acked=True, severity=Severity.MEDIUM,
                                   active_since=0.0, peak_ratio=2.0),
    "clearing": AxisAlarmState(C, acked=False, severity=Severity.LOW, since=0.0,
                               active_since=-1.0, peak_ratio=1.2),
    "latched": AxisAlarmState(N, acked=False, latched=True, severity=Severity.MEDIUM,
                              active_since=-5.0, peak_ratio=2.0),
}
RATIOS = {"nan": float("nan"), "low": 0.5, "dead": 0.9, "hi_low": 1.2, "hi_med": 2.0,
          "hi_high": 5.0}
TIMES = {"early": 0.5, "late": 1.0}  # delay 1 s not elapsed / exactly elapsed
SEV = {"hi_low": Severity.LOW, "hi_med": Severity.MEDIUM, "hi_high": Severity.HIGH}
DELAYED = AlarmParams(on_delay=1.0, off_delay=1.0, clear_ratio=0.8)
#: no delays and the 0.8 deadband: the mechanics these tests were written for (the
#: shipped defaults, docs/alarm_timing.md, add a 3 s off-delay)
IMMEDIATE = dict(on_delay=0.0, off_delay=0.0, clear_ratio=0.8)


def _expected_condition(state: str, ratio: str, time: str) -> Condition:
    """The table of docs/detection.md, written independently of the implementation."""
    hi = ratio.startswith("hi")
    if ratio == "nan":
        return STATES[state].condition
    if state in ("normal", "latched"):
        return P if hi else N
    if state == "pending":
        return (A if time == "late" else P) if hi else N
    if state in ("active", "active_acked"):
        return C if ratio == "low" else A
    # clearing
    if ratio == "low":
        return N if time == "late" else C
    return A


@pytest.mark.parametrize("latching", [False, True])
@pytest.mark.parametrize("state,ratio,time",
                         list(itertools.product(STATES, RATIOS, TIMES)))
def test_transition_table_with_delays(state, ratio, time, latching):
    params = AlarmParams(on_delay=1.0, off_delay=1.0, clear_ratio=0.8,
                         latching=latching)
    s0, r, t = STATES[state], RATIOS[ratio], TIMES[time]
    s1 = next_state(s0, r, t, params)
    assert s1.condition is _expected_condition(state, ratio, time)
    if ratio == "nan":
        assert s1 is s0
        return
    if s1.condition in (P, C) and s0.condition is not s1.condition:
        assert s1.since == t  # a delay starts now
    if s1.condition in (N, A):
        assert s1.since is None
    if s0.condition is P and s1.condition is A:  # activation
        assert s1.acked is False and s1.active_since == t
        assert s1.severity is SEV[ratio] and s1.peak_ratio == r
    if s0.in_alarm and s1.in_alarm:  # severity and peak only rise in an episode
        assert s1.severity == max(s0.severity, SEV.get(ratio, Severity.NONE))
        assert s1.peak_ratio == max(s0.peak_ratio, r)
        assert s1.acked == s0.acked
    if s0.in_alarm and s1.condition is N:  # cleared (RTN)
        assert s1.latched is latching
        assert s1.severity == (s0.severity if latching else Severity.NONE)
        assert s1.acked == s0.acked
    if not s0.in_alarm and s1.condition is not A:
        assert s1.latched == s0.latched and s1.acked == s0.acked
    kinds = transition_kinds(s0, s1)
    if s1.condition is A and not s0.in_alarm:
        assert kinds == ["active"]
    elif s0.in_alarm and not s1.in_alarm:
        assert kinds == ["cleared"]
    elif s0.in_alarm and s1.severity > s0.severity:
        assert kinds == ["severity"]
    else:
        assert kinds == []


@pytest.mark.parametrize("state,ratio", list(itertools.product(STATES, RATIOS)))
def test_transition_table_without_delays(state, ratio):
    params = AlarmParams(**IMMEDIATE)
    s0, r = STATES[state], RATIOS[ratio]
    s1 = next_state(s0, r, 0.25, params)
    hi, low = ratio.startswith("hi"), ratio == "low"
    if ratio == "nan":
        expected = s0.condition
    elif s0.condition in (N, P):
        expected = A if hi else N
    else:  # ACTIVE / CLEARING
        expected = N if low else A
    assert s1.condition is expected
    assert s1.condition is not P and s1.condition is not C or ratio == "nan"


def test_pending_needs_continuous_high_ratio():
    s = AxisAlarmState()
    for t, r in [(0.0, 1.1), (0.4, 1.1), (0.6, 0.95), (0.8, 1.1), (1.5, 1.1)]:
        s = next_state(s, r, t, DELAYED)
    assert s.condition is P and s.since == 0.8  # the dip at 0.6 restarted the delay
    s = next_state(s, 1.1, 1.8, DELAYED)
    assert s.condition is A and s.active_since == 1.8


def test_ack_and_reset_rules():
    latched = STATES["latched"]
    assert reset_state(latched) is latched  # not acknowledged: refused
    acked = ack_state(latched)
    assert acked.acked and ack_state(acked) is acked
    done = reset_state(acked)
    assert done == AxisAlarmState(N, acked=True, latched=False, severity=Severity.NONE,
                                  active_since=-5.0, peak_ratio=2.0)
    active = ack_state(STATES["active"])
    assert reset_state(active) is active  # cannot reset while in alarm
    assert reset_state(AxisAlarmState()) == AxisAlarmState()


def test_severity_bands():
    p = AlarmParams(severity_bands=(2.0, 4.0))
    assert [severity_of(r, p) for r in (0.99, 1.0, 1.99, 2.0, 3.99, 4.0)] == [
        Severity.NONE, Severity.LOW, Severity.LOW, Severity.MEDIUM, Severity.MEDIUM,
        Severity.HIGH]


def test_alarm_params_validation_and_round_trip():
    p = AlarmParams(on_delay=0.5, off_delay=2, clear_ratio=0.7, severity_bands=[2, 5],
                    latching=True)
    d = p.to_dict()
    json.dumps(d)
    assert AlarmParams.from_dict(d) == p
    for bad in ({"on_delay": -1}, {"clear_ratio": 0.0}, {"clear_ratio": 1.2},
                {"severity_bands": (0.5, 2.0)}, {"severity_bands": (3.0, 2.0)},
                {"off_delay": float("inf")}):
        with pytest.raises(DetectorError):
            AlarmParams(**bad)
    with pytest.raises(DetectorError, match="unknown"):
        AlarmParams.from_dict({"delay": 1})
    assert issubclass(DetectorError, PwmpError)


def test_localise_rule():
    st = [AxisAlarmState(), AxisAlarmState(A), AxisAlarmState(A), AxisAlarmState()]
    loc = localise(3.0, [0.2, 1.5, 4.0, float("nan")], st, "m1", 7)
    assert loc.faulty_axis == 3 and loc.several is True and loc.active == [2, 3]
    assert [a for a, _ in loc.ranking] == [3, 2, 1, 4]
    one = localise(3.0, [5.0, 1.5, 0.1, 0.1], [st[0], st[1], st[0], st[0]])
    assert one.faulty_axis == 2 and not one.several  # the axis in alarm, not the max
    none = localise(3.0, [0.1] * 4, [AxisAlarmState()] * 4)
    assert none.faulty_axis is None and none.active == [] and not none.several
    d = loc.to_dict()
    json.dumps(d)
    assert d["ranking"][-1] == [4, None]


# ---------------------------------------------------------------------------------
# the Detector
# ---------------------------------------------------------------------------------

def _direct_detector(n_axes=3, params=None, window=1):
    """Mean metric with window 1 and η = 1: ρ equals the residual e."""
    metrics = [make_metric("mean", window) for _ in range(n_axes)]
    return Detector(n_axes, metrics, np.ones(n_axes), params or AlarmParams(**IMMEDIATE),
                    "m")


def _scenario(seed=0, k=4000, n_axes=3, dt=0.01):
    rng = np.random.default_rng(seed)
    t = np.arange(k) * dt
    cand = []
    for a in range(n_axes):
        c = rng.exponential(0.02, size=(k, 3))
        c[rng.random(c.shape) < 0.3] = np.nan
        c[rng.random(k) < 0.02] = np.nan
        cand.append(c)
    cand[1][1000:1600] += 0.2   # a fault on axis 2
    cand[0][2500:2900] += 0.1   # then axes 1 and 3 together
    cand[2][2500:2900] += 0.3
    cand[1][3800:] += 0.15      # still active at the end
    return t, cand


def _windowed_detector(params, n_axes=3):
    metrics = [make_metric(name, 50, **p) for name, p in
               [("mean", {}), ("switching", {"penalty": 0.05}),
                ("cusum", {"mu0": 0.02, "drift": 0.01, "cap": 5.0})][:n_axes]]
    return Detector(n_axes, metrics, np.array([0.05, 0.05, 0.5]), params, "model-x")


def _events_dicts(events):
    return [e.to_dict() for e in events]


@pytest.mark.parametrize("params", [
    AlarmParams(),
    AlarmParams(on_delay=0.2, off_delay=0.5, clear_ratio=0.7, latching=True),
])
def test_batch_and_single_sample_give_identical_outputs_and_events(params):
    t, cand = _scenario()
    batch = _windowed_detector(params).update(t, cand)
    single = _windowed_detector(params)
    outs = [single.update(t[i:i + 1], [c[i:i + 1] for c in cand])
            for i in range(t.size)]
    rng = np.random.default_rng(3)
    cuts = np.unique(np.r_[0, rng.integers(0, t.size, 30), t.size])
    chunked = _windowed_detector(params)
    couts = [chunked.update(t[a:b], [c[a:b] for c in cand])
             for a, b in itertools.pairwise(cuts)]
    for parts in (outs, couts):
        assert_array_equal(batch.M, np.concatenate([o.M for o in parts]))
        assert_array_equal(batch.ratio, np.concatenate([o.ratio for o in parts]))
        assert_array_equal(batch.in_domain,
                           np.concatenate([o.in_domain for o in parts]))
        evs = [e for o in parts for e in o.events]
        assert _events_dicts(evs) == _events_dicts(batch.events)
    kinds = {e.kind for e in batch.events if isinstance(e, AlarmEvent)}
    assert {"active", "cleared"} <= kinds
    assert single.states == chunked.states


def test_single_axis_fault_is_localised_and_clears():
    det = _direct_detector()
    k = 300
    t = np.arange(k) * 0.01
    e = np.full((k, 3), 0.1)
    e[100:150, 1] = 2.0  # axis 2 only, MEDIUM severity
    out = det.update(t, [e[:, [a]] for a in range(3)])
    alarms = [ev for ev in out.events if isinstance(ev, AlarmEvent)]
    locs = [ev for ev in out.events if isinstance(ev, Localisation)]
    assert [(ev.kind, ev.axis, ev.t) for ev in alarms] == [
        ("active", 2, t[100]), ("cleared", 2, t[150])]
    assert alarms[0].severity == Severity.MEDIUM and alarms[0].model_id == "m"
    assert alarms[0].ratio == 2.0 and alarms[0].eta == 1.0 and alarms[0].sample == 100
    assert locs[0].faulty_axis == 2 and not locs[0].several and locs[0].active == [2]
    assert locs[1].faulty_axis is None and locs[1].active == []
    # the events are in time order, each localisation right after the alarm event
    assert out.events.index(locs[0]) == out.events.index(alarms[0]) + 1
    assert det.states[1].condition is N and det.n_samples == k


def test_several_axes_flagged_and_largest_ratio_named():
    det = _direct_detector()
    k = 50
    t = np.arange(k) * 0.01
    e = np.full((k, 3), 0.1)
    e[10:, 0] = 1.5
    e[20:, 2] = 4.0
    out = det.update(t, [e[:, [a]] for a in range(3)])
    locs = [ev for ev in out.events if isinstance(ev, Localisation)]
    assert [(lo.faulty_axis, lo.several, lo.active) for lo in locs] == [
        (1, False, [1]), (3, True, [1, 3])]
    assert locs[1].ranking[0] == (3, 4.0)


def test_on_delay_filters_short_bursts_and_off_delay_holds():
    params = AlarmParams(on_delay=0.1, off_delay=0.2, clear_ratio=0.8)
    det = _direct_detector(1, params)
    t = np.arange(200) * 0.01
    e = np.full(200, 0.1)
    e[20:29] = 2.0     # 0.08 s: shorter than the on-delay
    e[50:100] = 2.0    # activates at t = 0.60 (0.10 s after 0.50)
    e[100:110] = 0.9   # deadband: stays active
    e[110:115] = 0.5   # below clear for 0.04 s only
    e[115:120] = 0.85  # back in deadband: CLEARING -> ACTIVE
    # from 120 on e = 0.1: clears at t = 1.40 (0.20 s after 1.20)
    out = det.update(t, [e[:, None]])
    alarms = [(ev.kind, round(ev.t, 6)) for ev in out.events
              if isinstance(ev, AlarmEvent)]
    assert alarms == [("active", 0.6), ("cleared", 1.4)]


def test_severity_escalation_event():
    det = _direct_detector(1)
    e = np.array([0.1, 1.2, 2.0, 1.2, 5.0, 0.1])
    out = det.update(np.arange(6.0), [e[:, None]])
    kinds = [(ev.kind, ev.severity) for ev in out.events if isinstance(ev, AlarmEvent)]
    assert kinds == [("active", 1), ("severity", 2), ("severity", 3), ("cleared", 0)]


def test_out_of_domain_neither_raises_nor_masks():
    params = AlarmParams(**{**IMMEDIATE, "on_delay": 0.05})
    det = _direct_detector(1, params)
    # a high sample starts the on-delay, then the axis goes out of domain for 1 s: the
    # repeated M must not complete the on-delay
    e = np.r_[0.1, 2.0, np.full(100, np.nan)][:, None]
    out = det.update(np.arange(102) * 0.01, [e])
    # no alarm event; the axis is published not monitored after domain_delay (0.5 s)
    assert [(ev.kind, ev.sample) for ev in out.events] == [("not_monitored", 52)]
    assert det.states[0].condition is P and det.not_monitored_axes == [1]
    assert not out.in_domain[2:, 0].any() and (out.M[2:, 0] == 2.0).all()
    assert det.n_out_of_domain[0] == 100
    # an active alarm is not cleared by out-of-domain samples
    out = det.update([1.02, 1.03], [np.array([[2.0], [2.0]])])
    assert [ev.kind for ev in out.events if isinstance(ev, AlarmEvent)] == ["active"]
    out = det.update(np.arange(1.04, 2.0, 0.01), [np.full((96, 1), np.nan)])
    assert not out.events and det.states[0].in_alarm and det.not_monitored_axes == [1]


def test_reset_buffers_keeps_alarms_through_warm_up():
    det = _direct_detector(1, window=20)
    t = np.arange(100) * 0.01
    det.update(t, [np.full((100, 1), 3.0)])
    assert det.states[0].in_alarm
    det.reset_buffers()
    out = det.update(t[-1] + 1 + t[:10], [np.full((10, 1), 0.1)])
    assert np.isnan(out.M).all() and det.states[0].in_alarm and not out.events
    out = det.update(t[-1] + 2 + t[:20], [np.full((20, 1), 0.1)])
    assert [ev.kind for ev in out.events if isinstance(ev, AlarmEvent)] == ["cleared"]


def test_latching_ack_and_reset_through_the_detector():
    det = _direct_detector(2, AlarmParams(latching=True, **IMMEDIATE))
    e = np.array([[0.1, 0.1], [2.0, 0.1], [0.1, 0.1]])
    det.update([0.0, 1.0, 2.0], [e[:, [0]], e[:, [1]]])
    s = det.states[0]
    assert s.condition is N and s.latched and not s.acked and s.annunciated
    assert det.reset(1, 2.5) == []  # must acknowledge first
    (ack,) = det.ack(1, 3.0)
    assert ack.kind == "acked" and ack.t == 3.0 and ack.acked and ack.axis == 1
    assert det.ack(1, 3.1) == []
    (rst,) = det.reset(1, 4.0)
    assert rst.kind == "reset" and not rst.latched
    assert det.states[0] == AxisAlarmState(N, acked=True, latched=False,
                                           severity=Severity.NONE, active_since=1.0,
                                           peak_ratio=2.0)
    assert not det.states[0].annunciated
    with pytest.raises(DetectorError, match="axis"):
        det.ack(0, 1.0)
    with pytest.raises(DetectorError, match="axis"):
        det.reset(3, 1.0)


def test_states_are_read_only():
    det = _direct_detector(2)
    with pytest.raises(AttributeError):
        det.states = ()
    with pytest.raises(AttributeError):
        det.states[0].condition = A
    assert isinstance(det.states, tuple)
    with pytest.raises(ValueError):
        det.eta[0] = 5.0


def test_detector_input_validation():
    det = _direct_detector(2)
    c = [np.ones((3, 1)), np.ones((3, 1))]
    with pytest.raises(DetectorError, match="non-decreasing"):
        det.update([0.0, 2.0, 1.0], c)
    det.update([0.0, 1.0, 2.0], c)
    with pytest.raises(DetectorError, match="non-decreasing"):
        det.update([1.5, 3.0, 4.0], c)
    with pytest.raises(DetectorError, match="candidate arrays"):
        det.update([5.0, 6.0, 7.0], c[:1])
    with pytest.raises(DetectorError, match="shape"):
        det.update([5.0, 6.0], c)
    with pytest.raises(DetectorError, match="finite"):
        det.update([5.0, np.nan, 7.0], c)
    out = det.update(np.zeros(0), [np.ones((0, 1))] * 2)
    assert out.M.shape == (0, 2) and not out.events
    mets = [make_metric("mean", 1), make_metric("mean", 1)]
    with pytest.raises(DetectorError, match="eta"):
        Detector(2, mets, [1.0, 0.0])
    with pytest.raises(DetectorError, match="metrics"):
        Detector(3, mets, [1.0, 1.0, 1.0])
    with pytest.raises(DetectorError, match="own metric"):
        Detector(2, [mets[0], mets[0]], [1.0, 1.0])


def test_alarm_intervals_from_events():
    det = _direct_detector()
    k = 100
    t = 10.0 + np.arange(k) * 0.5
    e = np.full((k, 3), 0.1)
    e[10:20, 1] = 2.0
    e[15:30, 0] = 1.2
    e[25, 0] = 3.5
    e[90:, 2] = 1.1       # still active at the end
    out = det.update(t, [e[:, [a]] for a in range(3)])
    iv = alarm_intervals(out.events, k)
    assert iv == [
        {"axis": 2, "start": 10, "end": 19, "peak_ratio": 2.0, "localised_axis": 2,
         "several": False},
        # axis 2 has held ρ = 2 for 2.5 s (its own recent peak: change 1.0), axis 1
        # moves from 0.1 to 1.2: the mover is named, both count as moved
        {"axis": 1, "start": 15, "end": 29, "peak_ratio": 3.5, "localised_axis": 1,
         "several": True},
        {"axis": 3, "start": 90, "end": 99, "peak_ratio": 1.1, "localised_axis": 3,
         "several": False},
    ]
    assert alarm_intervals(out.events, k, row_of_t=t) == iv
    assert alarm_intervals(out.events, k, row_of_t=lambda x: round((x - 10) * 2),
                           ratio=out.ratio) == iv
    json.dumps(iv)
    assert alarm_intervals([], 10) == []
