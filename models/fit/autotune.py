"""Choose th and degree by measured detectability (the open question of section 6).

The paper notes that several (th, degree) pairs can be eligible and that a lower th gives
more sub-models n_m, which has "antagonistic effects on the detection rate". Here each
candidate pair is *measured*: fit on the training trajectories (Algorithm 1), calibrate
the metric and η of eq. (2) on held-out healthy trajectories at the requested
false-alarm level, inject the torque faults of eqs. (30)-(32) into other held-out healthy
trajectories, and count how many are detected by the detector. The choice is a decision
under the false-alarm constraint (:func:`pwmp.models.fit.autochoice.choose`): the most
detecting candidate among those within ``max_fa_per_hour``, or a refusal that says what to
change. :func:`autotune` returns the chosen model with the table in ``metadata["auto"]``.

Under a continuous payload range (a URDF, :mod:`pwmp.models.fit.payload_range`) th and
degree do not shape the fit (the rigid-body library is linear in its regressor columns
and th only reports the rows explained), so a (th, degree) grid would fit one model
several times and "choose" among copies; the candidates are then the payload directions
(``AutoConfig.directions``: the mass alone, or with a second direction of the last
link), th and degree the base configuration's.

The first half of the module is the detectability scoring shared with
``benchmarks/detection_benchmark.py``: per-trajectory candidate errors and predictions
(:func:`trajectories`), per-metric calibration (:func:`calibrate_metrics`), alarm onsets
on healthy data (:func:`false_alarms`) and one fault episode through the detector
(:func:`run_episode`). Every model exposing ``candidate_errors(X, tau)``, ``features``
and ``axes[k].y_scale`` is scored the same way (a :class:`~pwmp.models.core.model.PwmpModel`, the
simulator's :class:`~pwmp.models.sim.oracle.OracleModel`, a wrapped regressor).
"""

from __future__ import annotations

import math
import sys
import time
from collections.abc import Iterator, Sequence
from dataclasses import asdict, dataclass, field, replace

import numpy as np

from pwmp.models.core.calibration import (
    AxisCalibration,
    CalibrationConfig,
    calibrate_axis,
    eta_of,
    metric_of,
)
from pwmp.models.core.errors import PwmpError
from pwmp.models.fit.autochoice import MAX_FA_PER_HOUR, choose, label, rule_text
from pwmp.models.sim.faults import fault_scales, inject_fault, velocity
from pwmp.models.core.recording import Recording, median_dt
from pwmp.models.core.warmup import estimate_keywords, new_estimate

#: least shift (normalised torque units) used to read the predictions P off candidate
#: errors: for D > |y| + |y − P|, |y + D − P| = y + D − P, so P = y + D − cand(y + D).
_SHIFT = 1.0e3

#: the paper's fault sizes, section 5.3 / Figs. 7-9
PAPER_FAULTS: tuple[tuple[str, float], ...] = (("relative", 0.10), ("friction", 0.10),
                                               ("bias", 0.12))


# ------------------------------------------------------------- detectability scoring
@dataclass
class Trajectory:
    """One trajectory's model inputs and healthy candidate errors.

    ``rows`` are the recording rows with complete features, ``t = rows·dt`` the
    detector's timeline (as :func:`pwmp.models.core.pipeline.detect_recording`), ``cand`` the
    healthy candidate errors per axis and ``pred`` the predictions P with
    ``cand = |τ/y_scale − P|`` (``None`` when the model's errors are not of that form:
    the faulty errors are then recomputed by ``candidate_errors``). ``warm``: the
    warm-up estimate at the trajectory's start (:mod:`pwmp.models.core.warmup`; None
    without one), carried over the recording's earlier trajectories as the agent would.
    """

    traj_id: int
    rows: np.ndarray
    t: np.ndarray
    X: np.ndarray
    tau: np.ndarray
    cand: list
    pred: list | None
    warm: object = None


def seen_errors(model, tr: Trajectory, tau: np.ndarray) -> list:
    """The detector's errors of trajectory ``tr`` with torques ``tau``: the warm-up
    tracked from the trajectory's start estimate (a copy) when the model has one."""
    return model.detection_errors(tr.X, tau, **estimate_keywords(
        None if tr.warm is None else tr.warm.copy()))


def _y_scale(model) -> np.ndarray:
    return np.array([model.axis(k).y_scale for k in range(1, model.n_axes + 1)])


def _couples_axes(model) -> bool:
    """Does one axis' torque enter another axis' residual? Under a payload range
    (:mod:`pwmp.models.core.payload`), whose mass every axis estimates."""
    return getattr(model, "payload", None) is not None


def trajectories(model, rec: Recording, *, with_pred: bool = True) -> Iterator[Trajectory]:
    """Per-trajectory inputs of ``model`` on ``rec``, one trajectory at a time."""
    if rec.n_axes != model.n_axes:
        raise PwmpError(f"recording has {rec.n_axes} axes, model expects {model.n_axes}")
    X_all, valid = model.features.transform(rec)
    tau_all = model.features.torque(rec)
    dt = model.features.dt
    scale = _y_scale(model)
    state = new_estimate(model)
    for seg in rec.segments():
        ok = np.flatnonzero(valid[seg]) + seg.start
        if ok.size == 0:
            continue
        X, tau = X_all[ok], tau_all[ok]
        start = None if state is None else state.copy()
        cand = model.detection_errors(X, tau, **estimate_keywords(state))
        pred = None
        if with_pred and not _couples_axes(model):  # coupled errors are not |y − P|
            y = tau / scale
            # a shift beyond every |y − P| keeps y + D − P positive: P = y + D − cand
            big = [np.nanmax(c, initial=0.0) if c.size else 0.0 for c in cand]
            D = 2.0 * (np.array(big) + np.abs(y).max(axis=0, initial=0.0)) + _SHIFT
            shifted = model.detection_errors(X, tau + D * scale)
            pred = [(y[:, k:k + 1] + D[k]) - s for k, s in enumerate(shifted)]
            for k, (c, p) in enumerate(zip(cand, pred)):
                back = np.abs(y[:, k:k + 1] - p)
                tol = 1e-9 + 64 * np.finfo(float).eps * D[k]
                if not np.array_equal(np.isnan(back), np.isnan(c)) or not np.allclose(
                        back, c, rtol=0, atol=tol, equal_nan=True):
                    pred = None
                    break
        yield Trajectory(int(rec.trajectory[seg.start]), ok, ok * dt, X, tau, cand, pred,
                         start)


def calibrate_metrics(model, rec: Recording, metrics: Sequence[str],
                      cfg: CalibrationConfig) -> dict[str, list[AxisCalibration]]:
    """Per metric, each axis' calibration (``calibrate_axis``) on healthy ``rec``."""
    cfg = cfg.resolved(model.features.dt)
    X, valid = model.features.transform(rec)
    cands = model.detection_errors(X[valid], model.features.torque(rec)[valid],
                                   **estimate_keywords(new_estimate(model)))   # in order
    traj = rec.trajectory[valid]
    return {name: [calibrate_axis(c, traj, replace(cfg, metric=name)) for c in cands]
            for name in metrics}


def etas(cals: list[AxisCalibration]) -> np.ndarray:
    """η per axis; NaN on an unmonitored axis (no polynomial)."""
    return np.array([eta_of(c) for c in cals])


def healthy_metric(cals: list[AxisCalibration],
                   tr: Trajectory) -> tuple[np.ndarray, np.ndarray]:
    """M and its in-domain mask per axis on a healthy trajectory: (n, n_axes) each
    (NaN and False on an unmonitored axis, as in the detector)."""
    n = tr.rows.size
    M = np.full((n, len(cals)), np.nan)
    ind = np.zeros((n, len(cals)), dtype=bool)
    for k, (cal, c) in enumerate(zip(cals, tr.cand)):
        m = metric_of(cal)
        if m is None:
            continue
        M[:, k] = m.update(c)
        ind[:, k] = m.last_in_domain
    return M, ind


class ReplayMetric:
    """A metric that replays precomputed M (batch ≡ stream, so this is exact).

    The detector only calls ``update(cand)`` and reads ``last_in_domain``; feeding it
    the M a real metric computed on the same samples gives the same events.
    """

    def __init__(self, M: np.ndarray, in_domain: np.ndarray):
        self._M, self._ind, self._pos = M, in_domain, 0
        self._last = np.zeros(0, dtype=bool)

    def update(self, cand) -> np.ndarray:
        k = np.asarray(cand).shape[0]
        out = self._M[self._pos:self._pos + k]
        self._last = self._ind[self._pos:self._pos + k]
        self._pos += k
        return out

    @property
    def last_in_domain(self) -> np.ndarray:
        return self._last

    def reset(self) -> None:  # pragma: no cover - the replay has no state to forget
        pass


def false_alarms(model, rec: Recording,
                 cals_by_metric: dict[str, list[AxisCalibration]],
                 params=None) -> dict[str, dict]:
    """Alarm onsets on healthy ``rec`` per metric: ``{name: {onsets, hours, per_hour,
    instants_rate}}``, buffers reset at each trajectory (as ``detect_recording``)."""
    from pwmp.models.core.detector import Detector

    dets = {name: Detector(model.n_axes, [metric_of(c) for c in cals],
                           etas(cals), params) for name, cals in cals_by_metric.items()}
    onsets = dict.fromkeys(cals_by_metric, 0)
    per_axis = {name: np.zeros(model.n_axes, dtype=int) for name in cals_by_metric}
    high = dict.fromkeys(cals_by_metric, 0)
    valid_n = dict.fromkeys(cals_by_metric, 0)
    n_rows = 0
    for tr in trajectories(model, rec, with_pred=False):
        n_rows += tr.rows.size
        for name, det in dets.items():
            det.reset_buffers()
            out = det.update(tr.t, tr.cand)
            for ev in out.events:
                if getattr(ev, "kind", None) == "active":
                    onsets[name] += 1
                    per_axis[name][ev.axis - 1] += 1
            r = np.where(out.in_domain, out.ratio, np.nan)
            with np.errstate(invalid="ignore"):
                high[name] += int(np.count_nonzero(r >= 1.0))
            valid_n[name] += int(np.count_nonzero(np.isfinite(r)))
    hours = n_rows * model.features.dt / 3600.0
    return {name: {"onsets": onsets[name], "onsets_per_axis": per_axis[name].tolist(),
                   "hours": hours,
                   "per_hour": onsets[name] / hours if hours > 0 else math.nan,
                   "instants_rate": high[name] / valid_n[name] if valid_n[name]
                   else math.nan}
            for name in cals_by_metric}


def fault_directions(rec: Recording, kinds: Sequence[str]) -> dict[tuple[str, int], np.ndarray]:
    """τ added by a unit fault (λ = 1) of each kind on each axis, every row of ``rec``.

    From :func:`pwmp.models.sim.faults.inject_fault` over the whole recording, so the scales
    s_tau, s_qd of eqs. (31)-(32) are those of all of ``rec``; a fault of size λ adds
    λ times this (the three faults are linear in λ).
    """
    span = rec.n_samples * median_dt(rec)
    out = {}
    for kind in kinds:
        for axis in range(1, rec.n_axes + 1):
            f = inject_fault(rec, kind, axis, 1.0, 0.0, span)
            out[(kind, axis)] = f.tau[:, axis - 1] - rec.tau[:, axis - 1]
    return out


@dataclass(frozen=True)
class ExcitationRule:
    """When a fault on an axis can show at all (episodes not excited are not counted).

    relative (30): mean |τ_a| over the fault window ≥ ``rel_factor`` × median |τ_a| of
    the reference (healthy) data; friction (31): |q̇_a| > ``v_frac`` × s_qd (99th
    percentile of |q̇_a|) on at least ``min_moving`` of the window; bias (32): always.
    """

    rel_factor: float = 0.5
    v_frac: float = 0.05
    min_moving: float = 0.2

    def describe(self) -> str:
        return (f"relative: mean|tau_a| over the fault window >= {self.rel_factor:g} x "
                f"median|tau_a| of the healthy calibration data; friction: "
                f"|qd_a| > {self.v_frac:g} x p99|qd_a| on >= {self.min_moving:.0%} of "
                f"the window; bias: always")


class Excitation:
    """Evaluates an :class:`ExcitationRule` against reference healthy data."""

    def __init__(self, reference: Recording, rule: ExcitationRule | None = None):
        self.rule = rule or ExcitationRule()
        self.med_tau = np.median(np.abs(reference.tau), axis=0)
        self.s_qd = np.array([fault_scales(reference, a)[1]
                              for a in range(1, reference.n_axes + 1)])

    def __call__(self, kind: str, axis: int, tau_win: np.ndarray,
                 qd_win: np.ndarray) -> bool:
        a = axis - 1
        if kind == "relative":
            return bool(np.mean(np.abs(tau_win)) >= self.rule.rel_factor * self.med_tau[a])
        if kind == "friction":
            moving = np.abs(qd_win) > self.rule.v_frac * self.s_qd[a]
            return bool(moving.mean() >= self.rule.min_moving)
        return True


@dataclass
class EpisodeResult:
    detected: bool
    delay: float                 # s from fault start to the faulty axis' alarm onset
    first_axis: int | None       # axis of the first alarm onset in the window
    localised: int | None        # localisation emitted with that first onset
    cross: bool                  # another axis went active in the window


def run_episode(model, cals: list[AxisCalibration], M_h: np.ndarray, ind_h: np.ndarray,
                tr: Trajectory, axis: int, tau_fault_axis: np.ndarray, start: int,
                stop: int, allowance: int, params=None, chunk: int = 25) -> EpisodeResult:
    """One fault episode on ``axis`` through the detector.

    ``tau_fault_axis`` is τ_a of the trajectory's rows with the fault added on
    positions ``[start, stop)``; the other axes keep their healthy M (their input is
    unchanged), except under a payload range (:mod:`pwmp.models.core.payload`), whose
    mass every axis estimates: there every axis' M is recomputed under the fault. The
    detector runs on every row before the fault, then in chunks over
    ``[start, stop + allowance)``, stopping at the faulty axis' first alarm onset.
    Unmonitored axes (no polynomial) stay unmonitored; a fault on one is refused.
    """
    from pwmp.models.core.detector import Detector, Localisation

    k = axis - 1
    if cals[k].unmonitored is not None:
        raise PwmpError(f"axis {axis} is not monitored (no polynomial): no episode")
    coupled = _couples_axes(model)
    if tr.pred is not None and not coupled:
        y = tau_fault_axis / model.axis(axis).y_scale
        cand_f = np.abs(y[:, None] - tr.pred[k])
    else:
        tau = tr.tau.copy()
        tau[:, k] = tau_fault_axis
        cands = seen_errors(model, tr, tau)
        cand_f = cands[k]
    if coupled:
        # one mass from all axes: a fault on one moves the others' residuals, so
        # every axis' M is recomputed
        M, ind = healthy_metric(cals, replace(tr, cand=cands))
    else:
        M, ind = M_h.copy(), ind_h.copy()
        m = metric_of(cals[k])
        M[:, k] = m.update(cand_f)
        ind[:, k] = m.last_in_domain
    n_axes = M.shape[1]
    replay = [None if c.unmonitored is not None else ReplayMetric(M[:, j], ind[:, j])
              for j, c in enumerate(cals)]
    det = Detector(n_axes, replay, etas(cals), params)
    empty = np.empty((tr.rows.size, 0))
    det.update(tr.t[:start], [empty[:start]] * n_axes)
    t0 = tr.t[start]
    end = min(tr.rows.size, stop + allowance)
    first_axis = localised = None
    waiting = False
    cross = False
    for i in range(start, end, chunk):
        j = min(end, i + chunk)
        out = det.update(tr.t[i:j], [empty[i:j]] * n_axes)
        for ev in out.events:
            if isinstance(ev, Localisation):
                if waiting:
                    localised, waiting = ev.faulty_axis, False
                continue
            if ev.kind != "active":
                continue
            if first_axis is None:
                first_axis, waiting = ev.axis, True
            if ev.axis != axis:
                cross = True
            else:
                if waiting:  # its localisation follows in this same batch
                    idx = out.events.index(ev)
                    for e2 in out.events[idx + 1:]:
                        if isinstance(e2, Localisation):
                            localised, waiting = e2.faulty_axis, False
                            break
                return EpisodeResult(True, float(ev.t - t0), first_axis, localised, cross)
    return EpisodeResult(False, math.nan, first_axis, localised, cross)


# --------------------------------------------------------------------------- autotune
@dataclass
class AutoConfig:
    """Grid and protocol of :func:`autotune`.

    ``faults``: (kind, λ) injected, each on every axis of every test trajectory over the
    fraction ``span`` of the trajectory; default the paper's sizes and half of them.
    ``cal_fraction``/``test_fraction`` of the trajectories (the last ones) are held out
    for η and for the fault episodes; ``fa`` overrides the calibration's false-alarm
    level; ``max_fa_per_hour`` is the constraint on the measured false alarms
    (:mod:`pwmp.models.fit.autochoice`). ``directions``: the candidates under a
    continuous payload range (the module docstring), which replace the (th, degree)
    grid there.
    """

    th: tuple[float, ...] = (0.1, 0.2, 0.3)
    degree: tuple[int, ...] = (2, 3)
    directions: tuple[int, ...] = (1, 2)
    faults: tuple[tuple[str, float], ...] = PAPER_FAULTS + (
        ("relative", 0.05), ("friction", 0.05), ("bias", 0.06))
    cal_fraction: float = 0.2
    test_fraction: float = 0.2
    span: tuple[float, float] = (0.4, 0.8)
    fa: float | None = None
    metric: str | None = None
    window: int | None = None
    max_fa_per_hour: float = MAX_FA_PER_HOUR

    def to_dict(self) -> dict:
        return asdict(self)


@dataclass
class Candidate:
    th: float
    degree: int
    directions: int | None = None   # set under a continuous payload range
    n_coeffs: int = 0
    n_models: list = field(default_factory=list)
    detection_rate: float = math.nan
    n_episodes: int = 0
    median_delay: float = math.nan
    false_alarms_per_hour: float = math.nan
    false_alarm_instants: float = math.nan
    fit_seconds: float = math.nan
    excluded: str | None = None   # why the candidate could not be scored
    detected_per_axis: list = field(default_factory=list)
    episodes_per_axis: list = field(default_factory=list)
    false_alarm_onsets_per_axis: list = field(default_factory=list)

    def to_dict(self) -> dict:
        return asdict(self)


def split_ids(ids: np.ndarray, cal_fraction: float, test_fraction: float):
    """(train, calibration, test) trajectory ids: the last ones are held out."""
    n = ids.size
    if n < 3:
        raise PwmpError(f"--auto needs at least 3 trajectories (train, calibration, "
                        f"fault test); the recording has {n}")
    n_test = max(1, round(test_fraction * n))
    n_cal = max(1, round(cal_fraction * n))
    if n - n_test - n_cal < 1:
        n_test, n_cal = 1, 1
    return ids[:n - n_cal - n_test], ids[n - n_cal - n_test:n - n_test], ids[n - n_test:]


def score_model(model, cal_rec: Recording, test_rec: Recording, cal_cfg: CalibrationConfig,
                faults: Sequence[tuple[str, float]], span=(0.4, 0.8), params=None,
                excitation: ExcitationRule | None = None) -> dict:
    """Calibrate ``model`` on ``cal_rec``, then count detected faults on ``test_rec``.

    Returns ``{"detection_rate", "n_episodes", "median_delay", "false_alarms",
    "detected_per_axis", "episodes_per_axis"}``; episodes where the faulty axis is not
    excited (:class:`ExcitationRule`) are left out.
    """
    cals = calibrate_metrics(model, cal_rec, [cal_cfg.metric], cal_cfg)[cal_cfg.metric]
    fa = false_alarms(model, test_rec, {cal_cfg.metric: cals}, params)[cal_cfg.metric]
    kinds = sorted({k for k, _ in faults})
    dirs = fault_directions(test_rec, kinds)
    exc = Excitation(cal_rec, excitation)
    qd_all = velocity(test_rec)
    window = int(cal_cfg.resolved(model.features.dt).window)
    hits, delays, n = 0, [], 0
    hits_axis, n_axis = [0] * model.n_axes, [0] * model.n_axes
    for tr in trajectories(model, test_rec):
        M_h, ind_h = healthy_metric(cals, tr)
        L = tr.rows.size
        s, e = int(span[0] * L), int(span[1] * L)
        if e - s < 1:
            continue
        for axis in range(1, model.n_axes + 1):
            for kind, size in faults:
                d = dirs[(kind, axis)][tr.rows]
                if not exc(kind, axis, tr.tau[s:e, axis - 1], qd_all[tr.rows[s:e], axis - 1]):
                    continue
                tau_f = tr.tau[:, axis - 1].copy()
                tau_f[s:e] += size * d[s:e]
                r = run_episode(model, cals, M_h, ind_h, tr, axis, tau_f, s, e, window,
                                params)
                n += 1
                n_axis[axis - 1] += 1
                if r.detected:
                    hits += 1
                    hits_axis[axis - 1] += 1
                    delays.append(r.delay)
    for a, cal in zip(model.axes, cals):
        a.calibration = cal
    return {"detection_rate": hits / n if n else math.nan, "n_episodes": n,
            "median_delay": float(np.median(delays)) if delays else math.nan,
            "false_alarms": fa, "detected_per_axis": hits_axis,
            "episodes_per_axis": n_axis}


def format_candidates(cands: Sequence[Candidate], chosen: Candidate | None = None) -> str:
    head = (f"{'th':>5} {'deg':>3} {'dirs':>4} {'#coefs':>7} {'n_m':>14} {'det %':>6} "
            f"{'eps':>4} {'delay s':>7} {'FA/h':>6} {'FA inst':>8} {'fit s':>6}")
    lines = [head, "-" * len(head)]
    for c in cands:
        mark = ("  <- chosen" if c is chosen else
                f"  excluded: {c.excluded}" if c.excluded else "")
        dirs = "-" if c.directions is None else str(c.directions)
        lines.append(f"{c.th:>5g} {c.degree:>3} {dirs:>4} {c.n_coeffs:>7} "
                     f"{','.join(map(str, c.n_models)):>14} "
                     f"{100 * c.detection_rate:>6.1f} {c.n_episodes:>4} "
                     f"{c.median_delay:>7.2f} {c.false_alarms_per_hour:>6.2f} "
                     f"{c.false_alarm_instants:>8.2e} {c.fit_seconds:>6.1f}{mark}")
    return "\n".join(lines)


def autotune(rec: Recording, base: object | None = None, auto: AutoConfig | None = None,
             *, stream=None, params=None, progress=None):
    """Fit every candidate of ``auto`` (each (th, degree), or under a continuous payload
    range each number of payload directions); keep the one :func:`choose` decides on.

    Parameters
    ----------
    rec : Recording
        Healthy recording; its last trajectories are held out (:func:`split_ids`).
    base : FitConfig, optional
        Every other fit option (its ``calibration`` dict gives metric, window, FA, r).
    auto : AutoConfig, optional
    stream : file, optional
        Where the candidate table goes (stderr by default).

    Returns
    -------
    model : PwmpModel
        The chosen candidate, fitted on the training trajectories and calibrated on the
        calibration ones; ``metadata["auto"]`` holds the grid, every candidate's figures
        and the choice.

    Raises
    ------
    AutoRefused
        No candidate detects any injected fault, none that does meets
        ``auto.max_fa_per_hour``, or none has a polynomial on every axis (the table is
        printed first).
    """
    from pwmp.models.fit.fitting import FitConfig, fit_model

    base = base if base is not None else FitConfig()
    auto = auto or AutoConfig()
    stream = stream if stream is not None else sys.stderr
    train_ids, cal_ids, test_ids = split_ids(rec.trajectory_ids(), auto.cal_fraction,
                                             auto.test_fraction)
    train = rec.select_trajectories(train_ids)
    cal_rec = rec.select_trajectories(cal_ids)
    test_rec = rec.select_trajectories(test_ids)
    cal_cfg = CalibrationConfig.from_dict(base.calibration)
    overrides = {k: v for k, v in (("fa", auto.fa), ("metric", auto.metric),
                                   ("window", auto.window)) if v is not None}
    if auto.window is not None:   # samples asked: a time in the base config yields
        overrides["window_s"] = 0.0
    cal_cfg = replace(cal_cfg, **overrides).resolved(median_dt(rec))
    print(f"pwmp fit --auto: {train_ids.size} training, {cal_ids.size} calibration, "
          f"{test_ids.size} fault-test trajectories; metric {cal_cfg.metric} "
          f"(T={cal_cfg.window}), {cal_cfg.describe_rule()}; faults "
          + ", ".join(f"{k} {s:g}" for k, s in auto.faults), file=stream, flush=True)
    results: list[tuple[Candidate, object]] = []
    for th, degree, dirs in _grid(base, auto, stream):
        # a candidate is its th: the coverage rule's refits (which raise th) would
        # score another candidate than the one the table names (the warning stays)
        cfg = replace(base, th=float(th) if dirs is None else base.th,
                      degree=int(degree), calibration_holdout=0.0,
                      calibration=cal_cfg.to_dict(), coverage_target=0.0,
                      **({} if dirs is None else {"payload_directions": int(dirs)}))
        name = label(Candidate(th=float(th), degree=int(degree), directions=dirs))
        t0 = time.perf_counter()
        model = fit_model(train, cfg, progress=progress)
        fit_s = time.perf_counter() - t0
        empty = [a.axis for a in model.axes if a.n_models == 0]
        why = (f"no polynomial on axes {empty}" if empty else None)
        if why is None:
            try:
                sc = score_model(model, cal_rec, test_rec, cal_cfg, auto.faults,
                                 auto.span, params)
            except PwmpError as exc:  # e.g. nothing in the calibration domain
                why = str(exc)
        if why is not None:  # not a candidate: it cannot watch every axis
            c = Candidate(th=float(th), degree=int(degree), directions=dirs,
                          n_coeffs=sum(a.n_coeffs for a in model.axes),
                          n_models=[a.n_models for a in model.axes],
                          fit_seconds=fit_s, excluded=why)
            print(f"  {name}: excluded ({why})", file=stream, flush=True)
            results.append((c, None))
            continue
        fa = sc["false_alarms"]
        c = Candidate(th=float(th), degree=int(degree), directions=dirs,
                      n_coeffs=sum(a.n_coeffs for a in model.axes),
                      n_models=[a.n_models for a in model.axes],
                      detection_rate=sc["detection_rate"], n_episodes=sc["n_episodes"],
                      median_delay=sc["median_delay"],
                      false_alarms_per_hour=fa["per_hour"],
                      false_alarm_instants=fa["instants_rate"], fit_seconds=fit_s,
                      detected_per_axis=sc["detected_per_axis"],
                      episodes_per_axis=sc["episodes_per_axis"],
                      false_alarm_onsets_per_axis=fa["onsets_per_axis"])
        print(f"  {name}: detection {100 * c.detection_rate:.1f} % "
              f"of {c.n_episodes}, {c.false_alarms_per_hour:.3g} false alarms/h, "
              f"{c.n_coeffs} coefficients, {fit_s:.1f} s",
              file=stream, flush=True)
        results.append((c, model))

    cands = [c for c, _ in results]
    try:
        chosen = choose(cands, auto.max_fa_per_hour,
                        cal_rec.n_samples * median_dt(cal_rec))
    except PwmpError:
        print(format_candidates(cands), file=stream, flush=True)
        raise
    model = next(m for c, m in results if c is chosen)
    print(format_candidates(cands, chosen), file=stream, flush=True)
    print(f"pwmp fit --auto: chose {label(chosen).replace(' degree', ', degree')} "
          f"(detection {100 * chosen.detection_rate:.1f} %, "
          f"{chosen.false_alarms_per_hour:.3g} false alarms/h <= "
          f"{auto.max_fa_per_hour:g}, {chosen.n_coeffs} coefficients)", file=stream,
          flush=True)
    model.metadata["auto"] = {
        "config": auto.to_dict(), "calibration": cal_cfg.to_dict(),
        "trajectories": {"train": train_ids.tolist(), "calibration": cal_ids.tolist(),
                         "fault_test": test_ids.tolist()},
        "candidates": [c.to_dict() for c in cands],
        "chosen": {"th": chosen.th if chosen.directions is None else base.th,
                   "degree": chosen.degree,
                   **({} if chosen.directions is None
                      else {"payload_directions": chosen.directions})},
        "rule": rule_text(auto.max_fa_per_hour),
    }
    model.metadata["calibration_data"] = {
        "n_trajectories": int(cal_ids.size), "n_samples": int(cal_rec.n_samples),
        "note": "trajectories held out of the fit (autotune calibration set)"}
    return model


def _grid(base, auto: AutoConfig, stream) -> list[tuple[float, int, int | None]]:
    """(th, degree, directions) of every candidate: the (th, degree) grid (directions
    None), or under a continuous payload range the base's th and degree with each of
    ``auto.directions`` (the module docstring; said on ``stream``)."""
    if base.payload_range:
        dirs = tuple(dict.fromkeys(int(k) for k in auto.directions))
        if not dirs or any(k not in (1, 2) for k in dirs):
            raise PwmpError(f"--auto-directions takes 1 and/or 2 (got "
                            f"{list(auto.directions)})")
        print(f"pwmp fit --auto: a continuous payload range: th and degree do not shape "
              f"its fit, the candidates are its payload directions "
              f"{', '.join(map(str, dirs))} (th {base.th_of(1):g})", file=stream,
              flush=True)
        return [(base.th_of(1), base.degree, k) for k in dirs]
    return [(th, degree, None) for th in auto.th for degree in auto.degree]
