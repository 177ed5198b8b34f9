"""Typed, immutable records of one fitted axis: how it was fitted and how it is watched.

:class:`FitInfo` is what Algorithm 1 reports (Fig. 5 history included; outside the
model id). :class:`AxisCalibration` is all the detector needs of an axis: the windowed
metric M of eq. (1) (:class:`MetricSpec`) and η of eq. (2)
(:class:`~pwmp.models.core.threshold.EtaCalibration`), with the
:class:`CalibrationConfig` it came from — or why the axis has none (``unmonitored``:
no polynomial; ``error``: calibration failed). Each record has one ``to_dict`` /
``from_dict`` pair: the plain maps of the model file (schema 1, key order included, so
a model id does not depend on the record types).
"""

from __future__ import annotations

import math
import numbers
from dataclasses import asdict, dataclass, field, fields, replace
from typing import Any

from pwmp.models.core.errors import PwmpError
from pwmp.models.core.metrics import WindowMetric, metric_from_dict
from pwmp.models.core.threshold import EtaCalibration


class RecordError(PwmpError, ValueError):
    """A model record of the file does not have the expected keys or types."""


def _known(cls, d: Any, what: str, drop: tuple = ()) -> dict:
    """``d`` (a map) without the keys ``drop``; every other key must be a field of
    ``cls`` (else :class:`RecordError`)."""
    if not isinstance(d, dict):
        raise RecordError(f"{what} record is {type(d).__name__}, not a map")
    d = {k: v for k, v in d.items() if k not in drop}
    unknown = sorted(set(d) - {f.name for f in fields(cls)})
    if unknown:
        raise RecordError(f"{what} record has unknown keys {unknown}")
    return d


#: the rules for η: eq. (2), a quantile of M, a quantile of the per-trajectory maxima,
#: a rate of alarm onsets per hour (the tail of M's exceedances)
ETA_METHODS = ("eq2", "quantile", "trajmax", "rate")


@dataclass(frozen=True)
class CalibrationConfig:
    """Metric of eq. (1), the rule for η and the healthy data it is computed on.

    ``method``: ``"eq2"`` (eq. 2 with ``fa``, ``r``), ``"quantile"`` (``margin`` times
    the ``quantile`` of M), ``"trajmax"`` (``margin`` times the ``quantile`` of the
    per-trajectory maxima of M) or ``"rate"`` (``rate_per_hour`` healthy alarm onsets
    per hour on the axis, from the tail of M's exceedances: a run of an hour or more,
    the commissioning's rule; the sample period ``sample_period`` is set by
    :meth:`resolved`); see :mod:`pwmp.models.core.threshold`. ``folds``: K of
    the cross-fitting (:mod:`pwmp.models.fit.crossfit`: η from the out-of-fold M of
    every trajectory); below 2, one held-out share of the trajectories
    (``FitConfig.calibration_holdout``). ``noise_scale``: divide e by the healthy scale
    σ_a(x) (:class:`~pwmp.models.core.noise.NoiseScale`), never below ``noise_floor`` ×
    its global scale. ``window``: T of eq. (1) in samples; ``window_s`` > 0 gives it in
    seconds instead, converted at the recording's sample period (:meth:`resolved`).
    The one source of these defaults.
    """

    metric: str = "mean"
    window: int = 250
    window_s: float = 0.0
    fa: float = 0.01
    r: int = 2
    method: str = "eq2"
    quantile: float = 0.999
    noise_scale: bool = True
    margin: float = 1.0
    folds: int = 0
    noise_floor: float = 0.25
    #: per axis: about 0.1 per hour on a 6- or 7-axis arm, issue 12's one false alarm
    #: per 10 h of the robot
    rate_per_hour: float = 0.015
    sample_period: float = 0.0

    def resolved(self, dt: float) -> CalibrationConfig:
        """This config with the window in samples for the sample period ``dt``: itself
        without ``window_s``, else ``window`` = round(``window_s`` / dt) (at least 1)
        and ``window_s`` 0."""
        if self.method == "rate":   # the rule counts hours: it needs the period
            if isinstance(dt, bool) or not (isinstance(dt, numbers.Real)
                                            and math.isfinite(dt) and dt > 0):
                raise PwmpError(f"sample period must be positive, got {dt!r}")
            if self.sample_period != dt:
                return replace(self, sample_period=float(dt)).resolved(dt)
        try:
            window_s = float(self.window_s)
        except (TypeError, ValueError):
            window_s = math.nan   # not a number: refused below, with the value given
        if window_s == 0:
            return self
        if not (math.isfinite(window_s) and window_s > 0):
            raise PwmpError(f"metric window must be a positive time, got "
                            f"window_s={self.window_s!r}")
        if not (math.isfinite(dt) and dt > 0):
            raise PwmpError(f"sample period must be positive, got {dt}")
        return replace(self, window=max(1, round(window_s / dt)), window_s=0.0)

    def describe_rule(self) -> str:
        """The rule for η in a few words, e.g. "eq2 FA 0.01, r 2" or "rate 0.015/h"."""
        if self.method == "eq2":
            return f"eq2 FA {self.fa:g}, r {self.r}"
        if self.method == "rate":
            return f"rate {self.rate_per_hour:g}/h"
        return f"{self.method} q {self.quantile:g} x {self.margin:g}"

    def to_dict(self) -> dict:
        """The file's map. ``margin`` only when it is not 1 (a file older than the key
        means 1); ``window_s`` only while it is not converted to samples (what the
        detector uses, :meth:`resolved`; a file older than the key holds samples); ``folds``
        never: which data η came from is the model's ``metadata["calibration_data"]``
        (``folds`` there when cross-fitted)."""
        d = asdict(self)
        del d["folds"]
        if d["window_s"] == 0.0:
            del d["window_s"]
        if d["margin"] == 1.0:
            del d["margin"]
        if d["noise_floor"] == 0.25:   # what a file older than the key used
            del d["noise_floor"]
        if d["method"] != "rate":      # only the rate rule reads them
            del d["rate_per_hour"], d["sample_period"]
        return d

    @classmethod
    def from_dict(cls, d: dict) -> CalibrationConfig:
        """Missing keys take the defaults above (files older than the key)."""
        return cls(**_known(cls, d, "calibration config"))


@dataclass(frozen=True)
class MetricSpec:
    """The windowed metric M of eq. (1) of an axis: name, window T, parameters."""

    name: str
    window: int
    params: dict = field(default_factory=dict)

    def build(self) -> WindowMetric:
        """A fresh streaming metric
        (:func:`~pwmp.models.core.metrics.metric_from_dict`)."""
        return metric_from_dict(self.to_dict())

    def to_dict(self) -> dict:
        return {"name": self.name, "window": self.window, "params": dict(self.params)}

    @classmethod
    def from_dict(cls, d: dict) -> MetricSpec:
        d = _known(cls, d, "metric")
        try:
            return cls(str(d["name"]), int(d["window"]), dict(d.get("params") or {}))
        except (KeyError, TypeError, ValueError) as exc:
            raise RecordError(f"not a metric record: {exc!r}") from None

    @classmethod
    def of(cls, metric: WindowMetric) -> MetricSpec:
        return cls.from_dict(metric.to_dict())


#: why an axis without polynomial has no calibration
NO_POLYNOMIAL = "no polynomial (n_m = 0): no residual e (eq. 5), so no M and no η"


@dataclass(frozen=True)
class AxisCalibration:
    """The calibration of one axis (eqs. 1-2), or the reason it has none.

    One of three shapes, as :mod:`pwmp.models.core.calibration` writes them: calibrated
    (``metric`` and ``eta``), ``unmonitored`` (a reason: the axis has no polynomial) or
    ``error`` (why calibration failed); the default instance is an axis not calibrated
    yet. ``config`` is the :class:`CalibrationConfig` it was made with.
    """

    metric: MetricSpec | None = None
    eta: EtaCalibration | None = None
    config: CalibrationConfig | None = None
    train_false_alarm_rate: float | None = None
    unmonitored: str | None = None
    error: str | None = None

    @property
    def calibrated(self) -> bool:
        """Has a metric and an η (what the detector needs)."""
        return self.metric is not None and self.eta is not None

    @property
    def eta_value(self) -> float:
        """η of eq. (2); NaN without one."""
        return self.eta.eta if self.eta is not None else math.nan

    def to_dict(self) -> dict:
        """The file's map: only the keys set, in the order pwmp has always written."""
        out: dict[str, Any] = {}
        if self.unmonitored is not None:
            out["unmonitored"] = self.unmonitored
        if self.error is not None:
            out["error"] = self.error
        if self.metric is not None:
            out["metric"] = self.metric.to_dict()
        if self.eta is not None:
            out["eta"] = self.eta.to_dict()
        if self.config is not None:
            out["config"] = self.config.to_dict()
        if self.train_false_alarm_rate is not None:
            out["train_false_alarm_rate"] = self.train_false_alarm_rate
        return out

    @classmethod
    def from_dict(cls, d: dict) -> AxisCalibration:
        d = _known(cls, d, "calibration")
        fa = d.get("train_false_alarm_rate")
        return cls(
            metric=(None if d.get("metric") is None
                    else MetricSpec.from_dict(d["metric"])),
            eta=None if d.get("eta") is None else EtaCalibration.from_dict(d["eta"]),
            config=(None if d.get("config") is None
                    else CalibrationConfig.from_dict(d["config"])),
            train_false_alarm_rate=None if fa is None else float(fa),
            unmonitored=None if d.get("unmonitored") is None else str(d["unmonitored"]),
            error=None if d.get("error") is None else str(d["error"]))


#: FitInfo keys written only when set, so a file written before them reads back as it was
_FIT_KEYS_SINCE_ISSUE_12 = ("coverage_target", "th_steps", "n_models_fitted")


@dataclass(frozen=True)
class FitInfo:
    """What the fit of one axis reports (Algorithm 1; left out of the model id).

    ``history``: per accepted iteration ``(n_models, remaining %, n_coeffs)`` (Fig. 5).
    ``best_rejected_m95``: the smallest M_q of eq. (22) among rejected fits — when the
    axis got no polynomial, the th it would need. The th of an axis is stored once, in
    the fit configuration of the model's metadata
    (:func:`fitted_th`). ``coverage_target``: the share of training rows the fit had
    to explain (:mod:`pwmp.models.fit.coverage`); ``th_steps``: ``(th, share
    explained)`` of every th tried when the coverage rule raised th (empty when it did
    not). ``n_models_fitted``: n_m before the post-fit consolidation
    (:mod:`pwmp.models.fit.consolidate`). Unknown values are None (files older than
    a field load with its default).
    """

    n_iter: int | None = None
    fit_seconds: float | None = None
    remaining: int | None = None
    n_train: int | None = None
    tree_rebuilds: int | None = None
    n_segments: int | None = None
    best_rejected_m95: float | None = None
    history: tuple = ()
    coverage_target: float | None = None
    th_steps: tuple = ()
    n_models_fitted: int | None = None

    def to_dict(self) -> dict:
        d = asdict(self)
        d["history"] = [list(h) for h in self.history]
        d["th_steps"] = [list(s) for s in self.th_steps]
        for k in _FIT_KEYS_SINCE_ISSUE_12:  # unset: written as files before them were
            if d[k] in (None, []):
                del d[k]
        return d

    @property
    def explained_share(self) -> float | None:
        """1 − remaining / n_train: the share of the training rows some polynomial
        explains within th (eq. 22 row by row); None when unknown."""
        if self.remaining is None or not self.n_train:
            return None
        return max(0.0, 1.0 - float(self.remaining) / float(self.n_train))

    @classmethod
    def from_dict(cls, d: dict) -> FitInfo:
        """The file's map; its ``th`` (written by schema-1 files before it was stored
        once) is dropped: it repeats the fit configuration's."""
        d = _known(cls, d, "fit", drop=("th",))
        return cls(**{k: v for k, v in d.items() if k not in ("history", "th_steps")},
                   history=tuple(tuple(h) for h in d.get("history") or ()),
                   th_steps=tuple(tuple(s) for s in d.get("th_steps") or ()))


def axis_th(th, axis: int) -> float:
    """th of a 1-based axis: ``th`` (of eq. 22) may be one number or one per axis."""
    if isinstance(th, (list, tuple)):
        if not 1 <= axis <= len(th):
            raise PwmpError(f"th gives {len(th)} values, axis {axis} has none")
        return float(th[axis - 1])
    return float(th)


def fitted_th(model, axis: int) -> float | None:
    """The th an axis of ``model`` was fitted with, from the fit configuration in its
    metadata (the one place the model file stores th); None when it has none."""
    th = (model.metadata.get("fit_config") or {}).get("th")
    return None if th is None else axis_th(th, axis)
