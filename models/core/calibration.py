"""Calibrate the windowed metric M (eq. 1) and its threshold η (eq. 2) per axis.

η = μ_M + (μ_r / FA)^{1/r} over every valid instant of M on healthy data, windows never
crossing a trajectory (or the quantile rules of :mod:`~pwmp.models.core.threshold`,
``CalibrationConfig.method``). Rows no polynomial covers are left out of M and counted
(``EtaCalibration.n_out_of_domain``). The healthy data are given as rows (the model's
own residuals) or as candidate errors computed elsewhere (the out-of-fold residuals of
:mod:`pwmp.models.fit.crossfit`). The result is each axis' :class:`AxisCalibration`, which is all
the detector needs: the metric (name, window, parameters) and η. An axis without
polynomial (n_m = 0) has no residual e of eq. (5), so no M and no η: its record is
``unmonitored`` (a reason) and the detector leaves it unmonitored (:func:`axis_metric`
is None, :func:`axis_eta` NaN).
"""

from __future__ import annotations

import math
from dataclasses import replace
from functools import partial

import numpy as np
from pwmp.models.core.errors import PwmpError
from pwmp.models.core.metrics import calibrate_metric_params, make_metric
from pwmp.models.core.model import PwmpModel
from pwmp.models.core.noise import NoiseScale
from pwmp.models.core.polyset import min_candidate
from pwmp.models.core.recording import trajectory_slices
from pwmp.models.core.records import (
    ETA_METHODS,
    NO_POLYNOMIAL,
    AxisCalibration,
    CalibrationConfig,
    MetricSpec,
)
from pwmp.models.core.threshold import (
    EtaCalibration,
    eta_eq2,
    eta_quantile,
    eta_rate,
    eta_trajectory_max,
    false_alarm_rate,
    windowed_metric_over_segments,
)
from pwmp.models.core.warmup import estimate_keywords, new_estimate

__all__ = [
    "NOISE_MIN_WINDOWS",
    "NO_POLYNOMIAL",
    "AxisCalibration",
    "CalibrationConfig",
    "axis_eta",
    "axis_metric",
    "calibrate_axis",
    "calibrate_axis_or_error",
    "calibrate_model",
    "eta_of",
    "eta_rule",
    "fit_noise_scales",
    "longest_window",
    "metric_of",
    "monitored",
    "noise_split",
    "recalibrate_eta",
]


def _segments(cand: np.ndarray, traj: np.ndarray) -> list[np.ndarray]:
    return [cand[s] for s in trajectory_slices(traj)]


def calibrate_axis(cand: np.ndarray, traj: np.ndarray,
                   cfg: CalibrationConfig) -> AxisCalibration:
    """Calibration of one axis from its healthy candidate errors (n, n_m);
    ``unmonitored`` when n_m = 0."""
    if np.shape(cand)[1] == 0:
        return AxisCalibration(unmonitored=NO_POLYNOMIAL, config=cfg)
    if cfg.window_s:
        # a caller's slip, not bad input: never turned into a calibration error record
        raise ValueError("the metric window is still a time: calibrate with "
                         "CalibrationConfig.resolved(dt)")
    e = min_candidate(cand)
    params = calibrate_metric_params(cfg.metric, e)
    factory = partial(make_metric, cfg.metric, cfg.window, **params)
    M = windowed_metric_over_segments(factory, _segments(cand, traj))
    eta = replace(eta_rule(M, traj, cfg), n_out_of_domain=int(np.isnan(e).sum()))
    return AxisCalibration(metric=MetricSpec.of(factory()), eta=eta, config=cfg,
                           train_false_alarm_rate=false_alarm_rate(M, eta.eta))


def eta_rule(M: np.ndarray, traj: np.ndarray, cfg: CalibrationConfig) -> EtaCalibration:
    """η of the healthy M (rows of ``traj``) by the rule ``cfg.method``."""
    if cfg.method == "quantile":
        return eta_quantile(M, cfg.quantile, cfg.margin)
    if cfg.method == "trajmax":
        return eta_trajectory_max(_segments(M, traj), cfg.quantile, cfg.margin)
    if cfg.method == "eq2":
        return eta_eq2(M, cfg.fa, cfg.r)
    if cfg.method == "rate":
        if not cfg.sample_period:   # a caller's slip, as a window still in seconds
            raise ValueError("the rate rule needs the sample period: calibrate with "
                             "CalibrationConfig.resolved(dt)")
        return eta_rate(_segments(M, traj), cfg.sample_period, cfg.rate_per_hour,
                        cfg.window)
    raise PwmpError(f"unknown η method {cfg.method!r} (choose from {ETA_METHODS})")


def calibrate_axis_or_error(cand: np.ndarray, traj: np.ndarray,
                            cfg: CalibrationConfig) -> AxisCalibration:
    """:func:`calibrate_axis`, or a record with the ``error`` when the axis cannot be
    calibrated (nothing in the domain, too short)."""
    try:
        return calibrate_axis(cand, traj, cfg)
    except PwmpError as exc:
        return AxisCalibration(error=str(exc), config=cfg)


def fit_noise_scales(model: PwmpModel, X: np.ndarray, tau: np.ndarray,
                     candidates: list[np.ndarray] | None = None,
                     floor: float = CalibrationConfig.noise_floor) -> None:
    """Learn each axis' noise scale σ_a(x) (:mod:`pwmp.models.core.noise`) from healthy
    rows: the model's own candidate errors, or ``candidates`` (one (n, ·) per axis);
    σ never below ``floor`` × the axis' global scale."""
    Xn = model.normalise(X)
    cands = model.candidate_errors(X, tau) if candidates is None else candidates
    for a, cand in zip(model.axes, cands):
        try:
            a.noise = NoiseScale(floor=floor).fit(NoiseScale.state(Xn, a.axis, model.n_axes),
                                       min_candidate(cand))
        except PwmpError:
            a.noise = None


#: complete metric windows (of ``window`` rows, per trajectory) that each half of the
#: calibration data must hold for σ(x) to be learned on one half and η on the other:
#: the bar below which ``pwmp.models.fit.adequacy`` calls η unreliable. Below it,
#: halving leaves η on one short trajectory: on the zoo's development robots (8 fit
#: trajectories of 6-12 s, 2 held out) that raised 80-560 false alarms per hour against
#: 0-72 with η on e of both (``benchmarks/fa_attribution_benchmark.py``,
#: docs/detection.md "Where the false alarms come from").
NOISE_MIN_WINDOWS = 20


def noise_split(traj: np.ndarray, window: int):
    """(rows that learn σ(x), rows that calibrate η) of calibration rows with
    trajectory ids ``traj``: the first half of the trajectories and the rest (one
    trajectory: all rows for both), or None when either part holds fewer than
    :data:`NOISE_MIN_WINDOWS` complete windows of ``window`` rows (then no σ(x): η
    on e itself, from every row)."""
    ids, counts = np.unique(traj, return_counts=True)
    half = max(1, ids.size // 2)
    first = np.isin(traj, ids[:half])
    rest = ~first if ids.size > 1 else first
    windows = counts // max(int(window), 1)
    need = NOISE_MIN_WINDOWS
    if windows[:half].sum() < need or (windows[half:].sum() if ids.size > 1
                                       else windows.sum()) < need:
        return None
    return first, rest


def calibrate_model(model: PwmpModel, X: np.ndarray, tau: np.ndarray, traj: np.ndarray,
                    cfg: CalibrationConfig | None = None, *,
                    candidates: list[np.ndarray] | None = None,
                    noise_data: tuple[np.ndarray, np.ndarray] | None = None) -> PwmpModel:
    """Fill every axis' calibration from healthy features/torques (rows of ``traj``).

    ``candidates`` (one (n, ·) array per axis, in the model's units): the healthy
    candidate errors to calibrate on instead of the model's own on these rows — the
    out-of-fold residuals of :func:`pwmp.models.fit.crossfit.out_of_fold`. With
    ``cfg.noise_scale``, σ_a(x) is learned on ``noise_data`` = (X, τ) when given (the
    polynomial-fit rows, ``FitConfig.noise_rows`` "fit": the shape of the healthy
    scale over the state from every fit row, its level left to η) and η on every row
    here; without it the first half of the trajectories learns σ_a(x) and the other
    half calibrates η on e/σ (one trajectory: both on it), when each half holds enough
    windows (:func:`noise_split`); otherwise every row calibrates η on e itself.
    ``model.metadata["noise_scale"]`` says which. A model that tracks the warm-up
    (:mod:`pwmp.models.core.warmup`) is calibrated on the errors the detector sees, in
    the estimate's steady state on each trajectory (:meth:`PwmpModel.steady`; given
    ``candidates`` are taken as they are).
    """
    cfg = (cfg or CalibrationConfig.from_dict(model.metadata.get("fit_config", {}).get(
        "calibration", {}))).resolved(model.features.dt)
    learns_noise = isinstance(model, PwmpModel)  # an oracle or a peer has no σ(x)
    noise_candidates = None
    if getattr(model, "warmup", None) is not None and candidates is None:
        candidates = model.steady(model.candidate_errors, X, tau, traj)
        if noise_data is not None:   # the fit rows, as one run
            noise_candidates = model.steady(
                model.candidate_errors, *noise_data,
                np.zeros(noise_data[0].shape[0], dtype=np.int64))
    if cfg.noise_scale and learns_noise and noise_data is not None:
        model.metadata["noise_scale"] = ("learned on the polynomial-fit rows (η on every "
                                         "calibration row)")
        fit_noise_scales(model, noise_data[0], noise_data[1], noise_candidates,
                         cfg.noise_floor)
        return _calibrate_axes(model, X, tau, traj, cfg, candidates, learns_noise)
    split = noise_split(traj, cfg.window) if cfg.noise_scale and learns_noise else None
    if cfg.noise_scale and learns_noise:
        model.metadata["noise_scale"] = (
            "learned on the first half of the calibration trajectories" if split
            is not None else f"not learned: half of the calibration trajectories hold "
            f"fewer than {NOISE_MIN_WINDOWS} complete metric windows (η on e itself, "
            "every row)")
    if split is not None:
        first, rest = split
        fit_noise_scales(model, X[first], tau[first],
                         None if candidates is None else [c[first] for c in candidates],
                         cfg.noise_floor)
        X, tau, traj = X[rest], tau[rest], traj[rest]
        if candidates is not None:
            candidates = [c[rest] for c in candidates]
    elif learns_noise:
        for a in model.axes:
            a.noise = None
    return _calibrate_axes(model, X, tau, traj, cfg, candidates, learns_noise)


def _calibrate_axes(model, X, tau, traj, cfg, candidates, learns_noise):
    """η of every axis on these rows, as the detector sees them (σ(x) already set)."""
    if candidates is None:
        errors = model.detection_errors(X, tau)
    else:  # as the detector sees them (an oracle or a peer has no σ(x))
        errors = model.noise_scaled(X, candidates) if learns_noise else candidates
    for a, cand in zip(model.axes, errors):
        if candidates is not None and a.n_models == 0:
            cand = cand[:, :0]  # no polynomial in the model: unmonitored, whatever the folds
        a.calibration = calibrate_axis_or_error(cand, traj, cfg)
    return model


def longest_window(model: PwmpModel) -> int:
    """The longest metric window T (samples) of the model's calibrated axes; 0
    without one."""
    return max((a.calibration.metric.window for a in model.axes
                if a.calibration.calibrated), default=0)


def recalibrate_eta(model: PwmpModel, X: np.ndarray, tau: np.ndarray, traj: np.ndarray,
                    cfg: CalibrationConfig | None = None, *,
                    noise: bool = False) -> dict[int, str]:
    """Re-set, in place, M's parameters and η (eq. 2, or the rule of ``cfg``) of every
    monitored axis on further healthy rows of one continuous run (a commissioning shift
    of the robot where it works, trajectory ids ``traj`` in time order), as the
    detector sees them: e / σ_a(x), the warm-up estimate carried over every row in
    order (:func:`~pwmp.models.core.pipeline.detect_recording`). ``noise``: σ_a(x) is
    learned again, on the first half of the run's trajectories, and η on the rest
    (:func:`noise_split`; a run too short for both halves raises :class:`PwmpError`);
    otherwise σ(x) stays as fitted. The polynomials, the domain and the warm-up stay;
    ``cfg`` None: each axis' own rule. Returns the axes whose calibration was kept,
    with the reason (no valid M on these rows: all out of domain, or runs shorter than
    the window)."""
    kept = {}
    state = estimate_keywords(new_estimate(model))
    if noise:
        window = longest_window(model)
        split = noise_split(traj, window) if window else None
        if split is None:
            raise PwmpError(f"cannot learn σ(x) and η on halves of this run: each half "
                            f"must hold {NOISE_MIN_WINDOWS} complete metric windows")
        first, rest = split
        cands = model.candidate_errors(X, tau, **state)
        floor = (cfg or CalibrationConfig()).noise_floor
        fit_noise_scales(model, X[first], tau[first], [c[first] for c in cands], floor)
        errors = model.noise_scaled(X[rest], [c[rest] for c in cands])
        traj = traj[rest]
        model.metadata["noise_scale"] = ("learned on the first half of the "
                                         "commissioning run's trajectories")
    else:
        errors = model.detection_errors(X, tau, **state)
    for a, cand in zip(model.axes, errors):
        if not (monitored(a) and a.calibration.calibrated):
            continue
        own = cfg or a.calibration.config or CalibrationConfig()
        new = calibrate_axis_or_error(cand, traj, own.resolved(model.features.dt))
        if new.calibrated:
            a.calibration = new
        else:
            kept[a.axis] = new.error or "not calibrated"
    return kept


def metric_of(cal: AxisCalibration):
    """A fresh streaming metric of a calibration record; None without a metric
    (unmonitored, or not calibrated)."""
    return None if cal.metric is None else cal.metric.build()


def eta_of(cal: AxisCalibration) -> float:
    """η of a calibration record; NaN without one (unmonitored, or not calibrated)."""
    return cal.eta_value


def monitored(axis_model) -> bool:
    """Does the detector watch this axis? Only with a polynomial (n_m > 0) — whatever
    its calibration says (files written before the ``unmonitored`` record hold an
    error there, and a set emptied by hand keeps its stale η)."""
    return axis_model.n_models > 0


def axis_metric(axis_model):
    """A fresh streaming metric of this axis' calibration (for the detector); None for
    an unmonitored axis."""
    return metric_of(axis_model.calibration) if monitored(axis_model) else None


def axis_eta(axis_model) -> float:
    """η of this axis (eq. 2); NaN for an unmonitored axis."""
    return eta_of(axis_model.calibration) if monitored(axis_model) else math.nan
