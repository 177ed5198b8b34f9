"""Calibrate the windowed metric M (eq. 1) and its threshold η (eq. 2) per axis.

η = μ_M + (μ_r / FA)^{1/r} over every valid instant of M on healthy data, windows never
crossing a trajectory. The result is each axis' :class:`AxisCalibration`, which is all
the detector needs: the metric (name, window, parameters) and η. An axis without
polynomial (n_m = 0) has no residual e of eq. (5), so no M and no η: its record is
``unmonitored`` (a reason) and the detector leaves it unmonitored (:func:`axis_metric`
is None, :func:`axis_eta` NaN).
"""

from __future__ import annotations

import math
from functools import partial

import numpy as np

from pwmp.models.core.errors import PwmpError
from pwmp.models.core.metrics import calibrate_metric_params, make_metric
from pwmp.models.core.model import PwmpModel
from pwmp.models.core.noise import NoiseScale
from pwmp.models.core.recording import trajectory_slices
from pwmp.models.core.polyset import min_candidate
from pwmp.models.core.records import (
    NO_POLYNOMIAL,
    AxisCalibration,
    CalibrationConfig,
    MetricSpec,
)
from pwmp.models.core.threshold import (
    eta_eq2,
    eta_quantile,
    false_alarm_rate,
    windowed_metric_over_segments,
)

__all__ = ["NO_POLYNOMIAL", "AxisCalibration", "CalibrationConfig", "axis_eta",
           "axis_metric", "calibrate_axis", "calibrate_axis_or_error",
           "calibrate_model", "eta_of", "fit_noise_scales", "metric_of", "monitored"]


def _segments(cand: np.ndarray, traj: np.ndarray) -> list[np.ndarray]:
    return [cand[s] for s in trajectory_slices(traj)]


def calibrate_axis(cand: np.ndarray, traj: np.ndarray,
                   cfg: CalibrationConfig) -> AxisCalibration:
    """Calibration of one axis from its healthy candidate errors (n, n_m);
    ``unmonitored`` when n_m = 0."""
    if np.shape(cand)[1] == 0:
        return AxisCalibration(unmonitored=NO_POLYNOMIAL, config=cfg)
    params = calibrate_metric_params(cfg.metric, min_candidate(cand))
    factory = partial(make_metric, cfg.metric, cfg.window, **params)
    M = windowed_metric_over_segments(factory, _segments(cand, traj))
    if cfg.method == "quantile":
        eta = eta_quantile(M, cfg.quantile)
    else:
        eta = eta_eq2(M, cfg.fa, cfg.r)
    return AxisCalibration(metric=MetricSpec.of(factory()), eta=eta, config=cfg,
                           train_false_alarm_rate=false_alarm_rate(M, eta.eta))


def calibrate_axis_or_error(cand: np.ndarray, traj: np.ndarray,
                            cfg: CalibrationConfig) -> AxisCalibration:
    """:func:`calibrate_axis`, or a record with the ``error`` when the axis cannot be
    calibrated (nothing in the domain, too short)."""
    try:
        return calibrate_axis(cand, traj, cfg)
    except PwmpError as exc:
        return AxisCalibration(error=str(exc), config=cfg)


def fit_noise_scales(model: PwmpModel, X: np.ndarray, tau: np.ndarray) -> None:
    """Learn each axis' noise scale σ_a(x) (:mod:`pwmp.models.core.noise`) from healthy rows."""
    Xn = model.normalise(X)
    for a, cand in zip(model.axes, model.candidate_errors(X, tau)):
        try:
            a.noise = NoiseScale().fit(NoiseScale.state(Xn, a.axis, model.n_axes),
                                       min_candidate(cand))
        except PwmpError:
            a.noise = None


def calibrate_model(model: PwmpModel, X: np.ndarray, tau: np.ndarray, traj: np.ndarray,
                    cfg: CalibrationConfig | None = None) -> PwmpModel:
    """Fill every axis' calibration from healthy features/torques (rows of ``traj``).

    With ``cfg.noise_scale`` the first half of the trajectories learns the noise scale
    σ_a(x) and the other half calibrates η on e/σ (one trajectory: both on it).
    """
    cfg = cfg or CalibrationConfig.from_dict(model.metadata.get("fit_config", {}).get(
        "calibration", {}))
    learns_noise = isinstance(model, PwmpModel)  # an oracle or a peer has no σ(x)
    if cfg.noise_scale and learns_noise:
        ids = np.unique(traj)
        first = np.isin(traj, ids[:max(1, ids.size // 2)])
        rest = ~first if ids.size > 1 else first
        fit_noise_scales(model, X[first], tau[first])
        X, tau, traj = X[rest], tau[rest], traj[rest]
    elif learns_noise:
        for a in model.axes:
            a.noise = None
    for a, cand in zip(model.axes, model.detection_errors(X, tau)):
        a.calibration = calibrate_axis_or_error(cand, traj, cfg)
    return model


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
