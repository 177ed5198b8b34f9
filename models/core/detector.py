"""Per-robot detector: windowed metric M of eq. (1) per axis, alarm state machine, localisation.

Pure: no I/O and no clock — time comes from the samples — so the offline ``pwmp detect``
and the streaming agent run this very code and agree row for row.

Per axis a, the detector feeds the candidate errors ``|τ_a − P_κ(x)|`` of the polynomial
set (eq. 5) to a streaming metric (:mod:`pwmp.models.core.metrics`) and compares ``M_a`` with the
threshold η_a of eq. (2) through the ratio ``ρ_a = M_a / η_a``; eq. (1) fires when
``ρ_a ≥ 1``. Around that comparison sits an alarm state machine in the manner of
ISA-18.2 / OPC UA Alarms & Conditions (on-delay, deadband, off-delay, severity,
acknowledgement, optional latching), the pure functions of :mod:`pwmp.models.core.alarms`, and a
localisation rule (:class:`Localisation`). See ``docs/detection.md`` for the table.

An axis without polynomial (n_m = 0) has no residual, no M and no η: it is given no
metric (None) and η NaN, and stays in the condition UNMONITORED — never in alarm, never
localised, left out of the localisation ranking.

Only numpy (and ``pwmp.models.core.errors``) is imported.
"""

from __future__ import annotations

import heapq
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from pwmp.models.core.alarms import (  # noqa: F401 (the state machine is re-exported)
    BUSY,
    TIME_TOLERANCE,
    UNMONITORED_STATE,
    AlarmEvent,
    AlarmParams,
    AxisAlarmState,
    Condition,
    DetectorError,
    Severity,
    ack_state,
    finite_number,
    next_state,
    plain_float,
    reset_state,
    severity_of,
    transition_kinds,
)

from pwmp.models.core import alarms as _alarms
from pwmp.models.core.domain import (MONITORED, NOT_MONITORED, WATCHED, DomainEvent,
                                     DomainState, domain_rows, next_domain)
from pwmp.models.core.localisation import Localisation, RatioBaseline, localise

#: the alarm state machine's names (pwmp.models.core.alarms) are part of the detector's interface
__all__ = [*(n for n in _alarms.__all__ if n not in _alarms.INTERNAL),
           "Detector", "DetectorOutput", "Localisation", "alarm_intervals", "localise"]


@dataclass(frozen=True)
class DetectorOutput:
    """Result of :meth:`Detector.update` for k samples.

    Attributes
    ----------
    t : ndarray, shape (k,)
    M : ndarray, shape (k, n_axes)
        Metric of eq. (1) per axis (NaN in warm-up, repeated on out-of-domain samples).
    ratio : ndarray, shape (k, n_axes)
        ``M / η``.
    in_domain : ndarray of bool, shape (k, n_axes)
    events : list of AlarmEvent, DomainEvent and Localisation, in time order (a
        sample's domain events first)
    """

    t: np.ndarray
    M: np.ndarray
    ratio: np.ndarray
    in_domain: np.ndarray
    events: list = field(default_factory=list)


class Detector:
    """Per-robot detector: metric M per axis, η of eq. (2), alarms and localisation.

    Parameters
    ----------
    n_axes : int
    metrics : list of metric objects or None, one per axis
        Streaming metrics of :mod:`pwmp.models.core.metrics` (owned by the detector from now on);
        None for an axis without polynomial, which is then UNMONITORED (M and ρ NaN,
        ``in_domain`` False, never an event). At least one axis must be monitored.
    eta : array_like, shape (n_axes,)
        Thresholds η of eq. (2): > 0 on a monitored axis, NaN (or None) on the others.
    params : AlarmParams
    model_id : str
        Copied into every event.

    Memory is O(window) per axis (the metrics' rings); the event list of one call is the
    only thing that grows, and the caller drains it.
    """

    def __init__(self, n_axes: int, metrics: Sequence[Any], eta: Any,
                 params: AlarmParams | None = None, model_id: str = ""):
        if isinstance(n_axes, bool) or not isinstance(n_axes, int | np.integer) \
                or n_axes < 1:
            raise DetectorError(f"n_axes must be a positive integer, got {n_axes!r}")
        self.n_axes = int(n_axes)
        if len(metrics) != self.n_axes:
            raise DetectorError(f"{len(metrics)} metrics for {self.n_axes} axes")
        self._monitored = [m is not None for m in metrics]
        if not any(self._monitored):
            raise DetectorError("no axis has a metric (every axis unmonitored): nothing "
                                "to watch")
        live = [id(m) for m in metrics if m is not None]
        if len(set(live)) != len(live):
            raise DetectorError("each axis needs its own metric object")
        eta_arr = np.asarray(eta, dtype=float).reshape(-1)
        if eta_arr.shape != (self.n_axes,):
            raise DetectorError(f"eta must have shape ({self.n_axes},), got "
                                f"{np.shape(eta)}")
        mon = np.array(self._monitored)
        if not np.all(np.isfinite(eta_arr[mon]) & (eta_arr[mon] > 0)):
            raise DetectorError(f"eta must be finite and > 0 on the monitored axes, got "
                                f"{eta_arr.tolist()}")
        stray = [a + 1 for a in np.flatnonzero(~mon & ~np.isnan(eta_arr))]
        if stray:
            raise DetectorError(f"axis {', '.join(map(str, stray))}: no metric "
                                "(unmonitored) but an η; give η NaN or None")
        self.params = params if params is not None else AlarmParams()
        if not isinstance(self.params, AlarmParams):
            raise DetectorError("params must be an AlarmParams")
        self.model_id = str(model_id)
        self._metrics = list(metrics)
        self._eta = eta_arr
        self._eta.setflags(write=False)
        self._states: list[AxisAlarmState] = [
            AxisAlarmState() if m else UNMONITORED_STATE for m in self._monitored]
        self._last_t = -math.inf
        self._n_samples = 0
        self._ood = np.zeros(self.n_axes, dtype=np.int64)
        self._last_M = np.full(self.n_axes, np.nan)
        self._last_ratio = np.full(self.n_axes, np.nan)
        self._eta_list = eta_arr.tolist()
        # the not monitored flag of each watched axis (pwmp.models.core.domain)
        self._domain: list[DomainState] = [WATCHED] * self.n_axes
        self._not_monitored = np.zeros(self.n_axes, dtype=np.int64)
        # per axis, the metric's one-sample update returning Python scalars, when it
        # has one (pwmp.models.core.metrics) and ``update`` is not overridden around it
        self._update1 = [_scalar_update(m) for m in self._metrics]
        self._baseline = RatioBaseline(self.n_axes)  # each axis' recent peak of ρ

    # -- read-only views ------------------------------------------------------------
    @property
    def eta(self) -> np.ndarray:
        return self._eta

    @property
    def states(self) -> tuple[AxisAlarmState, ...]:
        return tuple(self._states)

    @property
    def active_axes(self) -> list[int]:
        """1-based axes in alarm."""
        return [a + 1 for a, s in enumerate(self._states) if s.in_alarm]

    @property
    def unmonitored_axes(self) -> list[int]:
        """1-based axes without metric and η (no polynomial): never in alarm."""
        return [a + 1 for a, m in enumerate(self._monitored) if not m]

    @property
    def n_samples(self) -> int:
        return self._n_samples

    @property
    def n_out_of_domain(self) -> np.ndarray:
        """Out-of-domain samples per axis since construction."""
        return self._ood.copy()

    @property
    def domain_states(self) -> tuple[DomainState, ...]:
        """Per axis, the not monitored flag (:mod:`pwmp.models.core.domain`); always
        monitored on an UNMONITORED axis, which has no domain."""
        return tuple(self._domain)

    @property
    def not_monitored_axes(self) -> list[int]:
        """1-based axes out of their training domain now (not monitored)."""
        return [a + 1 for a, d in enumerate(self._domain) if not d.monitored]

    @property
    def n_not_monitored(self) -> np.ndarray:
        """Samples per axis after which the axis was not monitored, since
        construction (0 on an UNMONITORED axis)."""
        return self._not_monitored.copy()

    @property
    def last_t(self) -> float:
        return self._last_t

    # -- streaming -------------------------------------------------------------------
    def update(self, t: Any, cand: Sequence[np.ndarray]) -> DetectorOutput:
        """Consume k samples (time order) of every axis.

        Parameters
        ----------
        t : ndarray, shape (k,)
            Sample times in seconds, finite, non-decreasing, not before the last call's.
        cand : list of n_axes arrays, each (k, n_m_a)
            Candidate absolute errors of eq. (5) per axis (NaN outside validity domains).
        """
        t = np.asarray(t, dtype=float).reshape(-1)
        k = t.shape[0]
        if len(cand) != self.n_axes:
            raise DetectorError(f"{len(cand)} candidate arrays for {self.n_axes} axes")
        cand = [np.asarray(c, dtype=float) for c in cand]
        for a, c in enumerate(cand):
            if c.ndim != 2 or c.shape[0] != k:
                raise DetectorError(
                    f"axis {a + 1}: candidates must have shape ({k}, n_m), got {c.shape}"
                )
        if k == 0:
            z = np.zeros((0, self.n_axes))
            return DetectorOutput(t, z, z.copy(), z.astype(bool), [])
        if k == 1:
            return self._update_one(t, cand)
        return self._update_rows(t, cand)

    def _update_rows(self, t: np.ndarray, cand: list[np.ndarray]) -> DetectorOutput:
        """:meth:`update` of k >= 1 samples (validated shapes): the definition."""
        k = t.shape[0]
        if not np.all(np.isfinite(t)):
            raise DetectorError("sample times must be finite")
        if t[0] < self._last_t or np.any(np.diff(t) < 0):
            raise DetectorError(
                f"sample times must be non-decreasing (last {self._last_t}, got "
                f"{t[0]}..{t[-1]})"
            )
        M = np.empty((k, self.n_axes))
        ind = np.empty((k, self.n_axes), dtype=bool)
        for a, metric in enumerate(self._metrics):
            if metric is None:              # unmonitored: no M, no domain
                M[:, a] = np.nan
                ind[:, a] = False
                continue
            M[:, a] = metric.update(cand[a])
            ind[:, a] = metric.last_in_domain
        ratio = M / self._eta
        r_sm = np.where(ind, ratio, np.nan)  # the state machine ignores OOD samples
        with np.errstate(invalid="ignore"):
            high = r_sm >= 1.0
        high_rows = np.flatnonzero(high.any(axis=1))
        self._baseline.observe(t, r_sm)

        events: list = []
        states = self._states
        params = self.params
        base = self._n_samples
        domain_events = self._domain_rows(t, ind, base)
        NORMAL = Condition.NORMAL
        n_busy = sum(s.condition in BUSY for s in states)
        if n_busy or high_rows.size:
            # row by row in Python scalars (the same values as the arrays')
            tl, r_l, ratio_l, M_l, high_l = (t.tolist(), r_sm.tolist(), ratio.tolist(),
                                             M.tolist(), high.tolist())
            i = 0
            while i < k:
                if not n_busy:
                    j = int(np.searchsorted(high_rows, i))
                    if j == high_rows.size:
                        break
                    i = int(high_rows[j])  # nothing can happen before the next high row
                ti = tl[i]
                hi_row, r_row = high_l[i], r_l[i]
                changed = False
                for a in range(self.n_axes):
                    s = states[a]
                    if s.condition is NORMAL and not hi_row[a]:
                        continue
                    ns = next_state(s, r_row[a], ti, params)
                    if ns is s:
                        continue
                    for kind in transition_kinds(s, ns):
                        events.append(self._event(a, ti, kind, ns, M_l[i][a],
                                                  ratio_l[i][a], base + i))
                    changed |= ns.in_alarm != s.in_alarm
                    n_busy += (ns.condition is not NORMAL) - (s.condition is not NORMAL)
                    states[a] = ns
                if changed:
                    events.append(localise(ti, ratio_l[i], states, self.model_id,
                                           base + i, self._baseline.peak(ti)))
                i += 1

        self._last_t = float(t[-1])
        self._n_samples += k
        self._ood += k - ind.sum(axis=0)
        self._last_M = M[-1].copy()
        self._last_ratio = ratio[-1].copy()
        if domain_events:   # in sample order, a sample's domain events first
            events = list(heapq.merge(domain_events, events, key=_sample_of))
        return DetectorOutput(t, M, ratio, ind, events)

    def _domain_rows(self, t: np.ndarray, ind: np.ndarray, base: int) -> list:
        """The not monitored flags over k samples (:func:`domain_rows`); their events
        by sample, then axis."""
        delay = self.params.domain_delay
        out = []
        for a, mon in enumerate(self._monitored):
            if not mon:
                continue
            col = ind[:, a]
            d = self._domain[a]
            if d.monitored and d.since is None and col.all():
                continue                     # the common case: nothing changes
            self._domain[a], flips, n_not = domain_rows(d, col, t, delay)
            self._not_monitored[a] += n_not
            out += [DomainEvent(a + 1, float(t[i]), MONITORED if m else NOT_MONITORED,
                                self.model_id, base + i) for i, m in flips]
        out.sort(key=lambda e: e.sample)     # stable: axes ascending within a sample
        return out

    def _update_one(self, t: np.ndarray, cand: list[np.ndarray]) -> DetectorOutput:
        """Fast path of :meth:`_update_rows` for one sample (validated shapes), in
        Python scalars: the same values, states and events
        (``tests/test_fast_paths.py``), without its per-call array work (the streaming
        agent's single-sample messages; ``benchmarks/fast_path_benchmark.py``)."""
        ti = float(t[0])
        if not math.isfinite(ti):
            raise DetectorError("sample times must be finite")
        if ti < self._last_t:
            raise DetectorError(
                f"sample times must be non-decreasing (last {self._last_t}, got "
                f"{t[0]}..{t[-1]})"
            )
        Ms, inds = [], []
        for metric, fast, c in zip(self._metrics, self._update1, cand):
            if metric is None:              # unmonitored: no M, no domain
                m, ok = math.nan, False
            elif fast is not None:
                m, ok = fast(c)
            else:
                m = float(metric.update(c)[0])
                ok = bool(metric.last_in_domain[0])
            Ms.append(m)
            inds.append(ok)
        ratios = [m / e for m, e in zip(Ms, self._eta_list)]   # M / η, elementwise
        self._baseline.observe1(ti, [r if ok else math.nan for r, ok in zip(ratios, inds)])
        events: list = []
        states = self._states
        params = self.params
        base = self._n_samples
        domain = self._domain
        for a, ok in enumerate(inds):
            d = domain[a]
            if ok and d.monitored and d.since is None or not self._monitored[a]:
                continue                     # the common case: nothing changes
            nd = next_domain(d, ok, ti, params.domain_delay)
            if nd.monitored != d.monitored:
                events.append(DomainEvent(a + 1, ti, MONITORED if nd.monitored
                                          else NOT_MONITORED, self.model_id, base))
            if not nd.monitored:
                self._not_monitored[a] += 1
            domain[a] = nd
        changed = False
        for a in range(self.n_axes):
            s = states[a]
            r = ratios[a] if inds[a] else math.nan    # OOD samples are ignored
            if s.condition is Condition.NORMAL and not r >= 1.0:
                continue
            ns = next_state(s, r, ti, params)
            if ns is s:
                continue
            for kind in transition_kinds(s, ns):
                events.append(self._event(a, ti, kind, ns, Ms[a], ratios[a], base))
            changed |= ns.in_alarm != s.in_alarm
            states[a] = ns
        if changed:
            events.append(localise(ti, ratios, states, self.model_id, base,
                                   self._baseline.peak(ti)))
        self._last_t = ti
        self._n_samples += 1
        for a, ok in enumerate(inds):
            if not ok:
                self._ood[a] += 1
        self._last_M = np.array(Ms)
        self._last_ratio = np.array(ratios)
        return DetectorOutput(t, self._last_M[None, :].copy(),
                              self._last_ratio[None, :].copy(), np.array([inds]), events)

    def _event(self, a: int, t: float, kind: str, s: AxisAlarmState, M: float,
               ratio: float, sample: int) -> AlarmEvent:
        return AlarmEvent(a + 1, t, kind, s.condition.value, float(M),
                          float(self._eta[a]), float(ratio), int(s.severity),
                          self.model_id, s.acked, s.latched, s.peak_ratio, sample)

    def _axis(self, axis: Any) -> int:
        if isinstance(axis, bool) or not isinstance(axis, int | np.integer) \
                or not 1 <= axis <= self.n_axes:
            raise DetectorError(f"axis must be an integer in 1..{self.n_axes}, got "
                                f"{axis!r}")
        return int(axis) - 1

    def _operator(self, axis: Any, t: float, kind: str,
                  fn: Callable[[AxisAlarmState], AxisAlarmState]) -> list[AlarmEvent]:
        a = self._axis(axis)
        t = finite_number("t", t)
        s = self._states[a]
        ns = fn(s)
        if ns is s:
            return []
        self._states[a] = ns
        return [self._event(a, t, kind, ns, self._last_M[a], self._last_ratio[a],
                            self._n_samples - 1)]

    def ack(self, axis: int, t: float) -> list[AlarmEvent]:
        """Acknowledge axis (1-based) at time t; returns the "acked" event, if any."""
        return self._operator(axis, t, "acked", ack_state)

    def reset(self, axis: int, t: float) -> list[AlarmEvent]:
        """Reset a latched, acknowledged, returned alarm; returns the "reset" event, if any."""
        return self._operator(axis, t, "reset", reset_state)

    def reset_buffers(self) -> None:
        """Reset every metric (back to warm-up), e.g. after a data gap; alarms are kept.

        During the new warm-up ρ is NaN, which leaves alarm states unchanged: a gap
        neither raises nor clears an alarm.
        """
        for m in self._metrics:
            if m is not None:
                m.reset()

    def new_epoch(self) -> None:
        """The input's time starts over (a restarted stream, ``docs/wire.md``): metrics
        back to warm-up as after a gap, and no delay measured across the two clocks —
        an on-delay running (PENDING) goes back to NORMAL, an off-delay running
        (CLEARING) back to ACTIVE. Alarm conditions, acks and latches are kept."""
        self.reset_buffers()
        back = {Condition.PENDING: Condition.NORMAL, Condition.CLEARING: Condition.ACTIVE}
        self._states = [replace(s, condition=back[s.condition], since=None)
                        if s.condition in back else s for s in self._states]
        self._last_t = -math.inf

    def set_states(self, states: Sequence[AxisAlarmState]) -> None:
        """Put saved alarm states back (agent restart, model reload).

        The model decides what is watched: an unmonitored axis stays UNMONITORED
        whatever was saved, and a saved UNMONITORED state on an axis this detector
        monitors starts NORMAL.
        """
        if len(states) != self.n_axes:
            raise DetectorError(f"{len(states)} states for {self.n_axes} axes")
        new = []
        for mon, s in zip(self._monitored, states):
            if not isinstance(s, AxisAlarmState):
                raise DetectorError(f"not an AxisAlarmState: {s!r}")
            if not mon:
                s = UNMONITORED_STATE
            elif s.condition is Condition.UNMONITORED:
                s = AxisAlarmState()
            new.append(s)
        self._states = new


def _sample_of(event: Any) -> int:
    return event.sample


def _scalar_update(metric: Any) -> Callable | None:
    """``metric.update1`` (one sample → ``(M, in_domain)``) when its class has one and
    the ``update`` it uses is the one defined beside it; else None (generic path)."""
    cls = type(metric)
    if getattr(cls, "update1", None) is None:
        return None
    owner = next(c for c in cls.__mro__ if "update1" in c.__dict__)
    return metric.update1 if cls.update is owner.__dict__.get("update") else None


def alarm_intervals(events: Sequence[Any], n_rows: int,
                    row_of_t: Callable[[float], int] | np.ndarray | None = None,
                    ratio: np.ndarray | None = None) -> list[dict[str, Any]]:
    """Alarm intervals for the offline JSON of ``pwmp detect``.

    Parameters
    ----------
    events : sequence of AlarmEvent / Localisation, in time order
    n_rows : int
        Rows of the recording; an alarm still active at the end ends at ``n_rows − 1``.
    row_of_t : callable, ndarray of row times, or None
        Maps an event time to its 0-based row (an array is searched with
        ``searchsorted``); ``None`` uses the events' ``sample`` index (rows fed to a fresh
        detector).
    ratio : ndarray (n_rows, n_axes), optional
        ρ per row; when given, ``peak_ratio`` is its maximum over the interval, otherwise
        the episode peak carried by the events.

    Returns
    -------
    list of dict
        ``{"axis", "start", "end", "peak_ratio", "localised_axis", "several"}`` with
        inclusive 0-based rows: ``start`` is the row that went active, ``end`` the last
        row before the "cleared" row. ``localised_axis`` is the faulty axis of the
        localisation emitted when this alarm went active. Sorted by start, then axis.
    """
    if isinstance(row_of_t, np.ndarray):
        times = row_of_t

        def row(ev: Any) -> int:
            return int(np.searchsorted(times, ev.t, side="left"))
    elif row_of_t is None:
        def row(ev: Any) -> int:
            return int(ev.sample)
    else:
        def row(ev: Any) -> int:
            return int(row_of_t(ev.t))

    last = n_rows - 1
    open_: dict[int, dict[str, Any]] = {}
    awaiting: list[dict[str, Any]] = []  # opened at this instant, localisation pending
    out: list[dict[str, Any]] = []

    def close(iv: dict[str, Any], end: int, peak: float | None) -> None:
        iv["end"] = max(iv["start"], min(end, last))
        if ratio is not None:
            seg = np.asarray(ratio, dtype=float)[iv["start"]:iv["end"] + 1,
                                                 iv["axis"] - 1]
            seg = seg[np.isfinite(seg)]
            iv["peak_ratio"] = float(seg.max()) if seg.size else None
        else:
            iv["peak_ratio"] = plain_float(peak)
        out.append(iv)

    for ev in events:
        if isinstance(ev, DomainEvent):      # not an alarm: not_monitored_report's
            continue
        if isinstance(ev, Localisation):
            for iv in awaiting:
                iv["localised_axis"] = ev.faulty_axis
                iv["several"] = ev.several
            awaiting = []
            continue
        if ev.kind == "active":
            iv = {"axis": ev.axis, "start": min(row(ev), last), "end": None,
                  "peak_ratio": None, "localised_axis": None, "several": False,
                  "_peak": ev.peak_ratio}
            open_[ev.axis] = iv
            awaiting.append(iv)
        elif ev.axis in open_:
            iv = open_[ev.axis]
            if ev.peak_ratio is not None:
                iv["_peak"] = max(iv["_peak"] or -math.inf, ev.peak_ratio)
            if ev.kind == "cleared":
                del open_[ev.axis]
                close(iv, row(ev) - 1, iv["_peak"])
    for iv in open_.values():
        close(iv, last, iv["_peak"])
    for iv in out:
        del iv["_peak"]
    out.sort(key=lambda iv: (iv["start"], iv["axis"]))
    return out
