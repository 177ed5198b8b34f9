"""Calibrate the windowed metric M (eq. 1) and its threshold η (eq. 2) per axis.

η = μ_M + (μ_r / FA)^{1/r} over every valid instant of M on healthy data, windows never
crossing a trajectory. The result is stored in each axis' ``calibration`` dict, which
is all the detector needs: ``{"metric": {name, window, params}, "eta": {...}}``.
An axis without polynomial (n_m = 0) has no residual e of eq. (5), so no M and no η: its
record is ``{"unmonitored": reason, "config": {...}}`` and the detector leaves it
unmonitored (:func:`axis_metric` is None, :func:`axis_eta` NaN).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from functools import partial

import numpy as np

from pwmp.models.core.errors import PwmpError
from pwmp.models.core.metrics import calibrate_metric_params, make_metric, metric_from_dict
from pwmp.models.core.model import PwmpModel
from pwmp.models.core.noise import NoiseScale
from pwmp.models.core.polyset import min_candidate
from pwmp.models.core.threshold import (
    EtaCalibration,
    eta_eq2,
    eta_quantile,
    false_alarm_rate,
    windowed_metric_over_segments,
)


@dataclass(frozen=True)
class CalibrationConfig:
    """Metric of eq. (1) and the rule for η: eq. (2) with (fa, r), or a quantile."""

    metric: str = "mean"
    window: int = 250
    fa: float = 0.01
    r: int = 2
    method: str = "eq2"
    quantile: float = 0.999
    noise_scale: bool = True

    def to_dict(self) -> dict:
        return asdict(self)


def _segments(cand: np.ndarray, traj: np.ndarray) -> list[np.ndarray]:
    cut = np.flatnonzero(np.diff(traj) != 0) + 1
    return np.split(cand, cut)


#: key of the calibration record of an axis without polynomial, and its reason
UNMONITORED = "unmonitored"
NO_POLYNOMIAL = "no polynomial (n_m = 0): no residual e (eq. 5), so no M and no η"


def calibrate_axis(cand: np.ndarray, traj: np.ndarray, cfg: CalibrationConfig) -> dict:
    """Calibration dict of one axis from its healthy candidate errors (n, n_m);
    ``{"unmonitored": reason, "config"}`` when n_m = 0."""
    if np.shape(cand)[1] == 0:
        return {UNMONITORED: NO_POLYNOMIAL, "config": cfg.to_dict()}
    params = calibrate_metric_params(cfg.metric, min_candidate(cand))
    factory = partial(make_metric, cfg.metric, cfg.window, **params)
    M = windowed_metric_over_segments(factory, _segments(cand, traj))
    if cfg.method == "quantile":
        eta = eta_quantile(M, cfg.quantile)
    else:
        eta = eta_eq2(M, cfg.fa, cfg.r)
    return {"metric": factory().to_dict(), "eta": eta.to_dict(),
            "config": cfg.to_dict(),
            "train_false_alarm_rate": false_alarm_rate(M, eta.eta)}


def calibrate_axis_or_error(cand: np.ndarray, traj: np.ndarray,
                            cfg: CalibrationConfig) -> dict:
    """:func:`calibrate_axis`, or ``{"error": reason, "config": ...}`` when the axis
    cannot be calibrated (nothing in the domain, too short)."""
    try:
        return calibrate_axis(cand, traj, cfg)
    except PwmpError as exc:
        return {"error": str(exc), "config": cfg.to_dict()}


def fit_noise_scales(model: PwmpModel, X: np.ndarray, tau: np.ndarray) -> None:
    """Learn each axis' noise scale σ_a(x) (:mod:`pwmp.models.core.noise`) from healthy rows."""
    Xn = model.normalise(X)
    for a, cand in zip(model.axes, model.candidate_errors(X, tau)):
        try:
            ns = NoiseScale().fit(NoiseScale.state(Xn, a.axis, model.n_axes),
                                  min_candidate(cand))
            a.noise = ns.to_dict()
        except PwmpError:
            a.noise = {}


def calibrate_model(model: PwmpModel, X: np.ndarray, tau: np.ndarray, traj: np.ndarray,
                    cfg: CalibrationConfig | None = None) -> PwmpModel:
    """Fill every axis' calibration from healthy features/torques (rows of ``traj``).

    With ``cfg.noise_scale`` the first half of the trajectories learns the noise scale
    σ_a(x) and the other half calibrates η on e/σ (one trajectory: both on it).
    """
    cfg = cfg or CalibrationConfig(**model.metadata.get("fit_config", {}).get(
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
            a.noise = {}
    for a, cand in zip(model.axes, model.detection_errors(X, tau)):
        a.calibration = calibrate_axis_or_error(cand, traj, cfg)
    return model


def metric_of(cal: dict):
    """A fresh streaming metric of a calibration record; None when unmonitored."""
    return None if UNMONITORED in cal else metric_from_dict(cal["metric"])


def eta_of(cal: dict) -> float:
    """η of a calibration record; NaN when unmonitored."""
    return math.nan if UNMONITORED in cal else EtaCalibration.from_dict(cal["eta"]).eta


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
