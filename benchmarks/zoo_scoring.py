"""Scoring pieces of the zoo benchmark (not part of the pwmp package).

Every model is seen trajectory by trajectory through :func:`per_trajectory`, which
gives the :class:`pwmp.models.fit.autotune.Trajectory` of a fitted model, a peer, or the
oracle of that trajectory (exact dynamics, min over the hidden contexts present in it).
Then the same code scores every model: calibration (``calibrate_axis``), alarm onsets
on healthy data, fault episodes (``autotune.run_episode``) and the chattering count.
"""

from __future__ import annotations

import math
import multiprocessing as mp
import resource
import time
from dataclasses import dataclass, replace

import numpy as np
from pwmp.models.core.alarms import TIME_TOLERANCE, AlarmParams
from pwmp.models.core.calibration import (
    AxisCalibration,
    CalibrationConfig,
    calibrate_axis_or_error,
    metric_of,
)
from pwmp.models.core.detector import Detector
from pwmp.models.core.recording import median_dt
from pwmp.models.core.warmup import estimate_keywords, new_estimate
from pwmp.models.fit import autotune as at
from pwmp.models.sim.oracle import ExactFeatures, OracleModel


@dataclass
class Scored:
    """A model under test: its name, the object, and how to get one trajectory's view."""

    name: str
    model: object
    oracle_of: object = None  # (rec, k) -> OracleModel of trajectory k, for the oracle

    def view(self, rec, k, with_pred=True):
        m = self.oracle_of(rec, k) if self.oracle_of else self.model
        sub = rec.select_trajectories([k])
        return m, next(at.trajectories(m, sub, with_pred=with_pred), None)


def oracle_factory(bot, truths, features, y_scale, exact=False):
    """(rec, k) -> the oracle of trajectory k of ``rec`` (``truths[rec.source]`` its
    truth: a faulty copy or a selection of trajectories keeps the source). ``exact``:
    on the simulator's exact (q, q̇, q̈) of the trajectory (``ExactFeatures``) instead
    of the stencil's derivatives of the quantised positions; its dynamics reuse the
    simulator's clean torque on the rows of each context (:class:`KnownTorque`)."""
    def make(rec, k):
        truth = truths[rec.source]
        feats, dyn = features, bot
        if exact:
            sel = truth.trajectory == k
            feats = ExactFeatures(features, truth.q[sel], truth.qd[sel], truth.qdd[sel])
            dyn = KnownTorque(bot, truth, sel)
        return OracleModel(feats, y_scale, robot=dyn, payloads=bot.contexts(truth, k))
    return make


class KnownTorque:
    """``bot`` on the exact motion of one trajectory (rows ``sel`` of ``truth``):
    ``inverse_dynamics`` of a context takes the simulator's clean torque on the rows
    that ran in that context (the same rnea and friction of the same row: bit-identical,
    ``tests/test_zoo_speed.py``) and computes only the other rows. Motion that is not a
    contiguous run of the trajectory's exact rows is computed in full."""

    def __init__(self, bot, truth, sel):
        self.bot, self.n_axes = bot, bot.n_axes
        self.q, self.tau = truth.q[sel], truth.tau_clean[sel]
        self.pay, self.tool = truth.payload_kg[sel], truth.tool[sel]

    def _offset(self, q) -> int | None:
        n = q.shape[0]
        if n == 0 or n > self.q.shape[0]:
            return None
        for off in np.flatnonzero((self.q[:self.q.shape[0] - n + 1] == q[0]).all(axis=1)):
            if np.array_equal(self.q[off:off + n], q):
                return int(off)
        return None

    def inverse_dynamics(self, q, qd, qdd, context):
        off = self._offset(q)
        if off is None:
            return self.bot.inverse_dynamics(q, qd, qdd, context)
        sl = slice(off, off + q.shape[0])
        if isinstance(context, tuple):
            own = (self.pay[sl] == context[0]) & (self.tool[sl] == context[1])
        else:
            own = self.pay[sl] == float(context)
        out = np.empty_like(self.tau[sl])
        out[own] = self.tau[sl][own]
        rest = ~own
        if rest.any():
            out[rest] = self.bot.inverse_dynamics(q[rest], qd[rest], qdd[rest], context)
        return out


def scaled(cals: list[AxisCalibration], factors) -> list[AxisCalibration]:
    """The calibrations with η_a multiplied by ``factors[a]`` (metric unchanged)."""
    return [replace(c, eta=replace(c.eta, eta=c.eta.eta * float(f)))
            if c.calibrated and np.isfinite(f) else c for c, f in zip(cals, factors)]


#: η factors scanned for the oracle at the fitted model's false-alarm rate
ETA_FACTORS = tuple(float(2.0 ** (i / 4)) for i in range(-16, 17))


def matched_factors(onsets: np.ndarray, target, factors=ETA_FACTORS) -> np.ndarray:
    """Per axis, the smallest η factor whose healthy onsets (``onsets[f, a]``, one row
    per factor of ``factors``) do not exceed ``target[a]`` (the fitted model's onsets
    on the same data); the largest factor when none does."""
    onsets = np.asarray(onsets)
    out = np.full(onsets.shape[1], float(factors[-1]))
    for a in range(onsets.shape[1]):
        ok = np.flatnonzero(onsets[:, a] <= target[a])
        if ok.size:
            out[a] = factors[ok[0]]
    return out


def calibrate(scored: Scored, rec, cfg: CalibrationConfig | None = None) -> list[dict]:
    """Per-axis calibration of a peer or the oracle on healthy ``rec`` (every trajectory)."""
    cfg = (cfg or CalibrationConfig()).resolved(median_dt(rec))
    parts, trajs = [], []
    for k in rec.trajectory_ids():
        _, tr = scored.view(rec, k, with_pred=False)
        if tr is None:
            continue
        parts.append(tr.cand)
        trajs.append(np.full(tr.rows.size, k))
    # an oracle has as many candidates as contexts in the trajectory: pad with +inf
    # (never the min) to stack trajectories with one and two contexts
    cands = []
    for a in range(len(parts[0])):
        width = max(p[a].shape[1] for p in parts)
        cands.append(np.vstack([np.pad(p[a], ((0, 0), (0, width - p[a].shape[1])),
                                       constant_values=np.inf) for p in parts]))
    traj = np.concatenate(trajs)
    return usable([calibrate_axis_or_error(c, traj, cfg) for c in cands])


def usable(cals: list[AxisCalibration]) -> list[AxisCalibration]:
    """Calibrations with an axis that could not be calibrated marked unmonitored."""
    return [c if c.calibrated or c.unmonitored is not None
            else AxisCalibration(unmonitored=c.error or "not calibrated") for c in cals]


class _Feed:
    """A metric that hands the detector precomputed M (``load`` per trajectory), so
    one M feeds detectors at several η; batch ≡ stream, so the events are exact."""

    def __init__(self):
        self.M = self.ind = np.zeros(0)
        self.pos = 0
        self.last_in_domain = np.zeros(0, dtype=bool)

    def load(self, M, ind):
        self.M, self.ind, self.pos = M, ind, 0

    def update(self, cand):
        n = len(cand)
        sl = slice(self.pos, self.pos + n)
        self.pos += n
        self.last_in_domain = self.ind[sl]
        return self.M[sl]

    def reset(self):
        pass


def onset_rows(ratio: np.ndarray, clear_ratio: float,
               active: bool) -> tuple[np.ndarray, bool]:
    """Rows where one axis' alarm turns on under zero on/off delays
    (``alarms.next_state``: NORMAL -> ACTIVE at ρ ≥ 1, ACTIVE -> NORMAL at
    ρ < clear_ratio, NaN and the deadband hold), from state ``active``: (rows, active at
    the end). Vectorised: the state after each row that moves it is the sign of that
    move."""
    with np.errstate(invalid="ignore"):
        move = np.where(ratio >= 1.0, 1, np.where(ratio < clear_ratio, -1, 0))
    idx = np.flatnonzero(move)
    if not idx.size:
        return idx, active
    on = move[idx] > 0
    before = np.concatenate([[active], on[:-1]])
    return idx[on & ~before], bool(on[-1])


def hysteresis_onsets(ratio: np.ndarray, clear_ratio: float,
                      active: bool) -> tuple[int, bool]:
    """The number of :func:`onset_rows` and the state at the end (tested equal to the
    ``Detector``'s onsets)."""
    rows, active = onset_rows(ratio, clear_ratio, active)
    return int(rows.size), active


#: state of :func:`off_delay_onsets` between calls: (0 NORMAL | 1 ACTIVE | 2 CLEARING
#: | 3 PENDING, the CLEARING's or the PENDING's start time)
NORMAL_STATE = (0, math.nan)


def _run_start_times(flag: np.ndarray, tt: np.ndarray, carried: float | None):
    """Per row, the time the run of ``flag`` rows it is in began (``carried`` for a run
    that goes on from the last call), and the index of that run's first row."""
    n = flag.size
    starts = flag & ~np.concatenate([[False], flag[:-1]])
    run0 = np.maximum.accumulate(np.where(starts, np.arange(n), 0))
    since = tt[run0]
    if carried is not None and flag[0]:
        since = np.where(run0 == 0, carried, since)
    return since, run0


def off_delay_onsets(ratio: np.ndarray, t: np.ndarray, clear_ratio: float,
                     off_delay: float, state=NORMAL_STATE,
                     on_delay: float = 0.0) -> tuple[int, tuple]:
    """Onsets of one axis under an off-delay and an on-delay (``alarms.next_state``:
    NORMAL -> ACTIVE at ρ ≥ 1, through PENDING when ``on_delay`` > 0: ACTIVE once ρ has
    stayed ≥ 1 for ``on_delay`` s, NORMAL at any ρ < 1; ACTIVE -> CLEARING at ρ <
    clear_ratio; CLEARING -> ACTIVE at ρ ≥ clear_ratio, -> NORMAL once ρ has stayed below
    it for ``off_delay`` s; NaN holds everything, the clocks included), from ``state``:
    (onsets, state at the end). Vectorised over the runs of low and of high ρ, one
    search per onset (tested equal to the ``Detector``'s onsets)."""
    with np.errstate(invalid="ignore"):
        valid = ~np.isnan(ratio)
        idx = np.flatnonzero(valid)
        high, low = ratio[idx] >= 1.0, ratio[idx] < clear_ratio
    if not idx.size:
        return 0, state
    tt = np.asarray(t, dtype=float)[idx]
    mode, carried = state
    since, run0 = _run_start_times(low, tt, carried if mode == 2 else None)
    ok = low & (tt - since >= off_delay - TIME_TOLERANCE)
    if on_delay > 0.0:    # PENDING: a high run long enough activates (once NORMAL)
        h_since, _ = _run_start_times(high, tt, carried if mode == 3 else None)
        fire = high & (tt - h_since >= on_delay - TIME_TOLERANCE)
    else:
        fire = high
    highs, oks = np.flatnonzero(fire), np.flatnonzero(ok)
    pos, onsets, last_on = 0, 0, -1
    active = mode in (1, 2)
    while True:
        if not active:
            k = np.searchsorted(highs, pos)
            if k == highs.size:
                break
            last_on = int(highs[k])
            onsets, active, pos = onsets + 1, True, last_on + 1
        else:
            k = np.searchsorted(oks, pos)
            if k == oks.size:
                break
            active, pos = False, int(oks[k]) + 1
    if not active:
        if on_delay > 0.0 and high[-1]:   # a high run not yet long enough: PENDING
            return onsets, (3, float(h_since[-1]))
        return onsets, NORMAL_STATE
    if low[-1] and run0[-1] > last_on:  # still below the clear ratio: CLEARING
        return onsets, (2, float(since[-1]))
    return onsets, (1, math.nan)


def _vectorised(params: AlarmParams) -> bool:
    """Can the onsets be counted without a Detector? (not latching)"""
    return not params.latching


def _hysteresis_only(params: AlarmParams) -> bool:
    return params.off_delay <= 0.0 and params.on_delay <= 0.0


def _states(n_factors: int, n_axes: int, params: AlarmParams) -> np.ndarray:
    """Initial per (factor, axis) alarm states of the vectorised counts."""
    if _hysteresis_only(params):
        return np.zeros((n_factors, n_axes), dtype=bool)
    st = np.empty((n_factors, n_axes), dtype=object)
    st.fill(NORMAL_STATE)
    return st


def _onsets(ratio, t, params: AlarmParams, state):
    """(onsets, state) of one axis: :func:`hysteresis_onsets` without off- and
    on-delay, else :func:`off_delay_onsets` (``state`` of the kind :func:`_states`
    made)."""
    if _hysteresis_only(params):
        return hysteresis_onsets(ratio, params.clear_ratio, state)
    return off_delay_onsets(ratio, t, params.clear_ratio, params.off_delay, state,
                            on_delay=params.on_delay)


class _OnsetCounter:
    """Vectorised onsets per (η factor, axis) over trajectories laid on one timeline
    (each after the last plus 1 s, as the ``Detector`` path lays them), the alarm
    states carried from one trajectory to the next (:func:`_onsets`)."""

    def __init__(self, cals, factors, params: AlarmParams):
        """``factors``: scalars, or per-axis vectors (one factor per axis)."""
        self.eta, self.params = at.etas(cals), params
        self.fs = [np.broadcast_to(np.asarray(f, dtype=float), self.eta.shape)
                   for f in (1.0, *factors)]
        self.onsets = np.zeros((len(self.fs), len(cals)), dtype=int)
        self.active = _states(len(self.fs), len(cals), params)
        self.clock = 0.0

    def timeline(self, t_local: np.ndarray) -> np.ndarray:
        """``t_local`` (a trajectory's own times) on the shared timeline."""
        t = t_local + self.clock
        self.clock = float(t[-1]) + 1.0
        return t

    def add(self, M: np.ndarray, ind: np.ndarray, t: np.ndarray) -> None:
        """One trajectory's M (out-of-domain rows ``~ind`` hold) at times ``t``."""
        r_sm = np.where(ind, M, np.nan)
        for a in np.flatnonzero(np.isfinite(self.eta)):
            for i, f in enumerate(self.fs):
                n_on, self.active[i, a] = _onsets(r_sm[:, a] / (self.eta[a] * f[a]), t,
                                                  self.params, self.active[i, a])
                self.onsets[i, a] += n_on


def healthy_onsets(scored: Scored, cals, rec, params=None, only=None,
                   factors=None) -> dict:
    """Alarm onsets on ``rec`` (buffers reset per trajectory): counts per axis, rows
    scored and the onset events (for a single trajectory ``only=[k]``: times on its own
    timeline). ``factors``: also the onsets per axis with η scaled by each factor
    (``onsets_at``, one row per factor, from the same M). Without latching and without
    events to report (``only`` None) the counts are vectorised (:func:`hysteresis_onsets`,
    or :func:`off_delay_onsets` under an off- or on-delay: the detector's transitions,
    tested equal); otherwise one :class:`Detector` per factor replays M."""
    params = params or AlarmParams()
    eta = at.etas(cals)
    fs = [1.0, *(factors or ())]
    fast = only is None and _vectorised(params)
    feeds = [] if fast else [[None if metric_of(c) is None else _Feed() for c in cals]
                             for _ in fs]
    dets = [Detector(len(cals), fd, eta * f, params) for fd, f in zip(feeds, fs)]
    counter = _OnsetCounter(cals, fs[1:], params)
    onsets = counter.onsets   # the Detector path counts into the same array
    rows = 0
    events = []
    for k in (rec.trajectory_ids() if only is None else only):
        _, tr = scored.view(rec, k, with_pred=False)
        if tr is None:
            continue
        rows += tr.rows.size
        M, ind = at.healthy_metric(cals, tr)  # fresh metrics: buffers reset
        # one timeline: each trajectory after the last (a sub-recording restarts at 0)
        t = counter.timeline(tr.t)
        if fast:
            counter.add(M, ind, t)
            continue
        dummy = [np.zeros((t.size, 1))] * len(cals)
        for i, (det, fd) in enumerate(zip(dets, feeds)):
            for a, f in enumerate(fd):
                if f is not None:
                    f.load(M[:, a], ind[:, a])
            for ev in det.update(t, dummy).events:
                if getattr(ev, "kind", None) == "active":
                    onsets[i, ev.axis - 1] += 1
                    if i == 0:
                        events.append(ev)
    return {"onsets": onsets[0], "rows": rows, "events": events,
            "onsets_at": onsets[1:]}


def shared_views(models, rec):
    """Per trajectory of ``rec``: ``{name: Trajectory}`` (no predictions) of every model
    in ``models``, as :meth:`Scored.view` gives them, but from one feature build of
    ``rec`` per distinct stencil and without a copy of each trajectory (the stencil
    never crosses a trajectory, so the rows, X and the model calls are the same:
    ``tests/test_zoo_speed.py`` checks the counts equal)."""
    built: list = []

    def feats(spec):
        for s, out in built:
            if s == spec:
                return out
        out = spec.transform(rec)
        built.append((spec, out))
        return out

    dt = None
    warm = {}   # a model's warm-up estimate, carried over the trajectories in order
    for seg in rec.segments():
        k = int(rec.trajectory[seg.start])
        views = {}
        for s in models:
            m = s.oracle_of(rec, k) if s.oracle_of else s.model
            spec = m.features.base if isinstance(m.features, ExactFeatures) else m.features
            X_all, valid = feats(spec)
            ok = np.flatnonzero(valid[seg])
            if ok.size == 0:
                continue
            X = (m.features.X[ok] if isinstance(m.features, ExactFeatures)
                 else X_all[ok + seg.start])
            tau = rec.tau[ok + seg.start]
            dt = m.features.dt
            if s.name not in warm:
                warm[s.name] = new_estimate(m)
            views[s.name] = at.Trajectory(k, ok, ok * dt, X, tau, m.detection_errors(
                X, tau, **estimate_keywords(warm[s.name])), None)
        yield k, views


def healthy_onsets_all(models, cals, rec, scan=(), params=None, inside=None,
                       extra=None) -> dict:
    """:func:`healthy_onsets` of every model at once (``{name: result}``), from
    :func:`shared_views`; the models named in ``scan`` also at every factor of
    :data:`ETA_FACTORS`, those in ``extra`` ({name: [per-axis factor vector, ...]})
    at each of those vectors (``onsets_extra``, one row per vector). ``inside``:
    trajectory ids (those within the fit's trained range of contexts), whose onsets
    per axis and rows are also counted apart (``onsets_inside``, ``rows_inside``).
    Under latching each model runs through :func:`healthy_onsets` (one Detector per
    factor; no ``inside`` counts, no ``extra``)."""
    params = params or AlarmParams()
    extra = extra or {}
    if not _vectorised(params):
        if extra:
            raise ValueError("per-axis η factors need the vectorised onset count")
        return {s.name: healthy_onsets(s, cals[s.name], rec, params,
                                       factors=ETA_FACTORS if s.name in scan else None)
                for s in models}
    n_scan = {s.name: len(ETA_FACTORS) if s.name in scan else 0 for s in models}
    counters = {s.name: _OnsetCounter(
        cals[s.name], (*(ETA_FACTORS if s.name in scan else ()), *extra.get(s.name, ())),
        params) for s in models}
    rows = dict.fromkeys(counters, 0)
    rows_in = dict.fromkeys(counters, 0)
    on_in = {n: np.zeros_like(c.onsets[0]) for n, c in counters.items()}
    inside = set() if inside is None else {int(k) for k in inside}
    for k, views in shared_views(models, rec):
        for name, tr in views.items():
            rows[name] += tr.rows.size
            M, ind = at.healthy_metric(cals[name], tr)  # fresh metrics: buffers reset
            c = counters[name]
            before = c.onsets[0].copy()
            c.add(M, ind, c.timeline(tr.t))
            if k in inside:
                rows_in[name] += tr.rows.size
                on_in[name] += c.onsets[0] - before
    return {name: {"onsets": c.onsets[0], "onsets_at": c.onsets[1:1 + n_scan[name]],
                   "onsets_extra": c.onsets[1 + n_scan[name]:], "rows": rows[name],
                   "onsets_inside": on_in[name], "rows_inside": rows_in[name],
                   "events": []} for name, c in counters.items()}


def count_onsets(scored: Scored, cals, rec, k, axis, tau_f, tr_rows, t0, t1,
                 params=None) -> int:
    """Onsets of the faulty axis within ``[t0, t1]`` s of trajectory ``k`` (chattering):
    the detector runs over the whole trajectory with ``tau_f``, the τ of ``axis`` on its
    rows ``tr_rows`` (positions inside the trajectory, as ``Trajectory.rows``). Under
    zero on/off delays the onsets are :func:`onset_rows` of that axis (the detector's
    transitions, tested equal); otherwise a :class:`Detector` replays M."""
    params = params or AlarmParams()
    rows = np.flatnonzero(rec.trajectory == k)[tr_rows]
    tau = rec.tau.copy()
    tau[rows, axis - 1] = tau_f
    faulty = replace(rec, tau=tau)
    if params.on_delay > 0.0 or params.off_delay > 0.0 or params.latching:
        events = healthy_onsets(scored, cals, faulty, params, only=[k])["events"]
        return sum(1 for ev in events if ev.axis == axis and t0 <= ev.t <= t1)
    eta = at.etas(cals)[axis - 1]
    _, tr = scored.view(faulty, k, with_pred=False)
    if tr is None or not np.isfinite(eta):
        return 0
    M, ind = at.healthy_metric(cals, tr)
    on, _ = onset_rows(np.where(ind[:, axis - 1], M[:, axis - 1], np.nan) / eta,
                       params.clear_ratio, False)
    t = tr.t[on]
    return int(np.count_nonzero((t0 <= t) & (t <= t1)))


def _child(conn, fn, args):
    t0 = time.perf_counter()
    try:
        out = fn(*args)
        err = None
    except Exception as exc:  # reported to the parent, which prints it
        out, err = None, f"{type(exc).__name__}: {exc}"
    wall = time.perf_counter() - t0
    rss = max(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss,
              resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss)
    conn.send((out, err, wall, rss * 1024))
    conn.close()


def measured(fn, *args):
    """``fn(*args)`` in a forked child: (result, error, wall s, peak RSS bytes)."""
    ctx = mp.get_context("fork")
    a, b = ctx.Pipe(duplex=False)
    p = ctx.Process(target=_child, args=(b, fn, args))
    p.start()
    b.close()
    try:
        res = a.recv()
    except EOFError:
        res = (None, f"fit process died (exit {p.exitcode})", math.nan, math.nan)
    p.join()
    return res
