"""Alarm-firing threshold η of eq. (2), calibrated on healthy windowed metrics M.

Alamir & Clavel (eq. 2): with a false-alarm level FA and a moment order r,

    η = μ_M + (μ_r / FA)^(1/r),   μ_r := E[|M − μ_M|^r],

μ_M being the mean of ``M[e(.)]_{t−T}^t`` over every instance t of the healthy training
data. By Markov's inequality applied to ``|M − μ_M|^r``, ``P(M − μ_M ≥ a) ≤ μ_r / a^r``,
so the fraction of those same instances with ``M ≥ η`` is at most FA (a distribution-free
Chebyshev-type bound; on data unlike the training data it is no guarantee, hence
:func:`false_alarm_rate` to report the measured rate beside the requested one).

A rule in the units an operator counts, alarms per hour, is :func:`eta_rate`: the peaks
over threshold of M's exceedance clusters, their excess a generalised Pareto tail.

Windows never cross a trajectory: :func:`windowed_metric_over_segments` resets the metric
between segments. Only numpy is imported: the streaming agent imports this module.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from pwmp.models.core.errors import PwmpError

__all__ = [
    "EtaCalibration",
    "ThresholdError",
    "eta_eq2",
    "eta_quantile",
    "eta_rate",
    "exceedance_peaks",
    "eta_trajectory_max",
    "false_alarm_rate",
    "windowed_metric_over_segments",
]


class ThresholdError(PwmpError, ValueError):
    """Bad input for the calibration of η."""


@dataclass(frozen=True)
class EtaCalibration:
    """Result of a calibration of η (plain Python types, msgpack-ready via :meth:`to_dict`).

    Attributes
    ----------
    method : str
        ``"eq2"`` (eq. 2), ``"quantile"``, ``"trajmax"`` or ``"rate"``.
    fa : float
        Requested false-alarm level (``1 − q`` for the quantile method).
    r : int or None
        Moment order of eq. (2); ``None`` for the quantile method.
    mu : float
        μ_M, mean of the valid instances of M.
    mu_r : float or None
        μ_r = mean |M − μ_M|^r; ``None`` for the quantile method.
    eta : float
        The threshold η.
    n_windows : int
        Number of valid (finite) instances of M used.
    margin : float
        Factor applied to the quantile (``quantile``, ``trajmax``); 1 for eq. (2).
    n_out_of_domain : int
        Calibration rows left out of M because no polynomial covered them (counted,
        never in μ_M); 0 in files older than the field.
    n_trajectories : int or None
        Trajectories whose M entered η (``trajmax``: the number of maxima).
    tail : dict or None
        ``rate``: the fitted tail (``u``, ``xi``, ``sigma``, ``clusters`` above u,
        ``hours`` of valid M); ``fa`` then holds the requested alarms per hour.
    """

    method: str
    fa: float
    r: int | None
    mu: float
    mu_r: float | None
    eta: float
    n_windows: int
    margin: float = 1.0
    n_out_of_domain: int = 0
    n_trajectories: int | None = None
    tail: dict | None = None

    def to_dict(self) -> dict[str, Any]:
        """The file's map; the fields added after schema 1 only when they differ from
        what an older file means by their absence (margin 1, no row out of domain)."""
        d = asdict(self)
        for k, absent in (("margin", 1.0), ("n_out_of_domain", 0),
                          ("n_trajectories", None), ("tail", None)):
            if d[k] == absent:
                del d[k]
        return d

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> EtaCalibration:
        try:
            return cls(
                method=str(d["method"]),
                fa=float(d["fa"]),
                r=None if d["r"] is None else int(d["r"]),
                mu=float(d["mu"]),
                mu_r=None if d["mu_r"] is None else float(d["mu_r"]),
                eta=float(d["eta"]),
                n_windows=int(d["n_windows"]),
                margin=float(d.get("margin", 1.0)),
                n_out_of_domain=int(d.get("n_out_of_domain", 0)),
                n_trajectories=(None if d.get("n_trajectories") is None
                                else int(d["n_trajectories"])),
                tail=(None if d.get("tail") is None
                      else {str(k): float(v) for k, v in dict(d["tail"]).items()}),
            )
        except (KeyError, TypeError, ValueError) as exc:
            raise ThresholdError(f"not an η calibration record: {exc!r}") from None


def _valid(M: Any) -> np.ndarray:
    arr = np.asarray(M, dtype=float).ravel()
    arr = arr[np.isfinite(arr)]
    if arr.size == 0:
        raise ThresholdError(
            "no valid instance of M (all NaN: trajectories shorter than the window, "
            "or entirely out of domain)"
        )
    return arr


def eta_eq2(M_healthy: np.ndarray, fa: float, r: int) -> EtaCalibration:
    """Threshold η of eq. (2): ``η = μ_M + (μ_r / FA)^(1/r)``.

    Parameters
    ----------
    M_healthy : ndarray, shape (n,)
        Windowed metric over healthy data (NaN entries — warm-up, out of domain — are
        ignored), e.g. from :func:`windowed_metric_over_segments`.
    fa : float
        False-alarm level FA ∈ (0, 1], e.g. 0.05.
    r : int
        Moment order r ≥ 1 (the paper uses 2 and 3, Table 6).

    Returns
    -------
    EtaCalibration
    """
    fa = _number("fa", fa, lambda v: 0.0 < v <= 1.0, "in (0, 1]")
    if isinstance(r, bool) or not isinstance(r, int | np.integer) or r < 1:
        raise ThresholdError(f"r must be an integer >= 1, got {r!r}")
    m = _valid(M_healthy)
    mu = float(m.mean())
    mu_r = float(np.mean(np.abs(m - mu) ** int(r)))
    eta = mu + (mu_r / fa) ** (1.0 / int(r))
    return EtaCalibration("eq2", fa, int(r), mu, mu_r, float(eta), int(m.size))


def _number(name: str, value: Any, ok: Callable[[float], bool], what: str) -> float:
    """``value`` as a float for which ``ok`` holds, else :class:`ThresholdError`."""
    try:
        value = float(value)
    except (TypeError, ValueError):
        raise ThresholdError(f"{name} must be a number, got {value!r}") from None
    if not ok(value):
        raise ThresholdError(f"{name} must be {what}, got {value}")
    return value


def _check_q(q: Any) -> float:
    return _number("q", q, lambda v: 0.0 < v <= 1.0, "in (0, 1]")


def _check_margin(margin: Any) -> float:
    return _number("margin", margin, lambda v: 0.0 < v < float("inf"),
                   "a positive number")


def eta_quantile(M_healthy: np.ndarray, q: float, margin: float = 1.0) -> EtaCalibration:
    """Empirical alternative to eq. (2): η = margin · (q-quantile of the healthy M).

    Parameters
    ----------
    M_healthy : ndarray, shape (n,)
        Healthy windowed metric; NaN ignored.
    q : float
        Quantile in (0, 1], e.g. 0.999; recorded as ``fa = 1 − q``.
    margin : float
        Factor > 0 on the quantile (1: the quantile itself).
    """
    q, margin = _check_q(q), _check_margin(margin)
    m = _valid(M_healthy)
    return EtaCalibration("quantile", 1.0 - q, None, float(m.mean()), None,
                          margin * float(np.quantile(m, q)), int(m.size), margin)


def eta_trajectory_max(M_segments: Iterable[np.ndarray], q: float,
                       margin: float = 1.0) -> EtaCalibration:
    """η = margin · (q-quantile of the per-trajectory maxima of the healthy M).

    An alarm of eq. (1) fires on a whole healthy trajectory as soon as one instant of M
    reaches η, so the rate that matters to an operator is the share of healthy
    trajectories with an alarm: this rule sets η above the largest M of all but a share
    ``1 − q`` of the calibration trajectories, ``margin`` covering trajectories not seen
    (q = 1: the largest healthy M). Segments without a valid instant are skipped.

    Parameters
    ----------
    M_segments : iterable of ndarray
        Healthy M of each trajectory (NaN ignored), e.g. split from
        :func:`windowed_metric_over_segments`.
    q : float
        Quantile in (0, 1] over the trajectories' maxima; recorded as ``fa = 1 − q``.
    margin : float
        Factor > 0 on that quantile.
    """
    q, margin = _check_q(q), _check_margin(margin)
    valid = [m[np.isfinite(m)] for m in (np.asarray(s, dtype=float).ravel()
                                         for s in M_segments)]
    valid = [m for m in valid if m.size]
    m = _valid(np.concatenate(valid) if valid else np.zeros(0))
    peaks = np.array([v.max() for v in valid])
    return EtaCalibration("trajmax", 1.0 - q, None, float(m.mean()), None,
                          margin * float(np.quantile(peaks, q)), int(m.size), margin,
                          n_trajectories=int(peaks.size))


#: exceedance clusters above the tail's threshold u that :func:`eta_rate` fits on: u is
#: the highest of :data:`RATE_LEVELS` (quantiles of M) with at least this many
RATE_CLUSTERS = 20
#: fewest clusters a tail is fitted on (at the level with the most); fewer: refused
RATE_MIN_CLUSTERS = 5
#: shortest healthy run (hours of valid M) the rule extrapolates from; shorter: refused
#: (a minute's clusters say nothing of a rate per ten hours)
RATE_MIN_HOURS = 0.5
#: the quantiles of the valid M tried for u, highest first
RATE_LEVELS = (0.999, 0.998, 0.995, 0.99, 0.98, 0.95, 0.9)
#: bounds on the tail's shape ξ (a short run cannot tell a heavier or a bounded tail)
RATE_XI = (-0.5, 0.5)


def exceedance_peaks(M_segments: Iterable[np.ndarray], u: float, gap: int) -> np.ndarray:
    """Peaks of the exceedance clusters of M over ``u``: runs of instants with M ≥ u
    inside one segment, two runs fewer than ``gap`` instants apart one cluster
    (declustering by runs, the metric's window: the instants of one window are not
    independent). NaN instants are below ``u``."""
    peaks = []
    for seg in M_segments:
        m = np.asarray(seg, dtype=float).ravel()
        with np.errstate(invalid="ignore"):
            idx = np.flatnonzero(m >= u)
        if idx.size == 0:
            continue
        starts = np.concatenate([[0], np.flatnonzero(np.diff(idx) >= gap) + 1])
        peaks.append(np.maximum.reduceat(m[idx], starts))
    return np.concatenate(peaks) if peaks else np.zeros(0)


def _gpd_pwm(excess: np.ndarray) -> tuple[float, float]:
    """(ξ, σ) of a generalised Pareto excess by probability-weighted moments (Hosking &
    Wallis 1987), ξ clipped to :data:`RATE_XI` (σ then refitted to the mean excess)."""
    y = np.sort(excess)
    n = y.size
    a0 = float(y.mean())
    a1 = float(np.mean((1.0 - (np.arange(1, n + 1) - 0.35) / n) * y))
    d = a0 - 2.0 * a1
    xi = -(a0 / d - 2.0) if d > 0 else RATE_XI[1]
    xi = float(np.clip(xi, *RATE_XI))
    return xi, max(a0 * (1.0 - xi), 1e-300)   # E[excess] = σ / (1 − ξ)


def eta_rate(M_segments: Iterable[np.ndarray], dt: float, rate: float,
             gap: int) -> EtaCalibration:
    """η whose expected number of healthy alarm onsets per hour is ``rate``.

    An alarm starts where M crosses η upwards, so the rate that matters is that of M's
    exceedance clusters (:func:`exceedance_peaks`, clusters ``gap`` instants apart).
    Over a high threshold u their peaks' excess follows a generalised Pareto law
    (Pickands 1975) of shape ξ and scale σ (:func:`_gpd_pwm`); with λ_u clusters per
    hour above u,

        η = u + σ/ξ · ((λ_u / rate)^ξ − 1)        (u + σ·ln(λ_u / rate) at ξ = 0),

    the level the tail crosses ``rate`` times per hour. u is the highest quantile of
    :data:`RATE_LEVELS` with :data:`RATE_CLUSTERS` clusters above it, else the one with
    the most (runs merge as the level falls, so the count need not grow). A run of
    fewer than :data:`RATE_MIN_HOURS` hours of valid M, or with fewer than
    :data:`RATE_MIN_CLUSTERS` clusters at every level, is refused
    (:class:`ThresholdError`). A ``rate`` at or above λ_u is read off the data: the
    largest cluster peak with ``rate`` × hours clusters at or above it, at the highest
    level that has that many (at most λ of the lowest level: the rate is capped there).
    The detector's off-delay merges crossings closer than it, so its onsets per hour
    are at most the clusters'.

    Parameters
    ----------
    M_segments : iterable of ndarray
        Healthy M of each trajectory of one run (NaN ignored).
    dt : float
        Sample period (s): the hours of valid M.
    rate : float
        Healthy alarm onsets per hour asked (per axis), > 0.
    gap : int
        Instants between two clusters (the metric window T).
    """
    rate = _number("rate", rate, lambda v: 0.0 < v < float("inf"), "a positive number")
    dt = _number("dt", dt, lambda v: 0.0 < v < float("inf"), "a positive number")
    if isinstance(gap, bool) or not isinstance(gap, int | np.integer) or gap < 1:
        raise ThresholdError(f"gap must be an integer >= 1, got {gap!r}")
    segs = [np.asarray(s, dtype=float).ravel() for s in M_segments]
    m = _valid(np.concatenate(segs) if segs else np.zeros(0))
    hours = m.size * dt / 3600.0
    if hours < RATE_MIN_HOURS:
        raise ThresholdError(
            f"rate rule: {hours:.3g} h of valid M, at least {RATE_MIN_HOURS:g} h "
            "needed: record a longer healthy run or use eq2")
    levels = [(float(u), exceedance_peaks(segs, float(u), int(gap)))
              for u in np.quantile(m, RATE_LEVELS)]
    best = next((lv for lv in levels if lv[1].size >= RATE_CLUSTERS),
                max(levels, key=lambda lv: lv[1].size))   # ties: the higher level
    u, peaks = best
    if peaks.size < RATE_MIN_CLUSTERS:
        raise ThresholdError(
            f"rate rule: at most {peaks.size} exceedance cluster(s) of M above its "
            f"quantiles {RATE_LEVELS[0]:g}-{RATE_LEVELS[-1]:g} in {hours:.3g} h, at "
            f"least {RATE_MIN_CLUSTERS} needed: record a longer healthy run or use eq2")
    lam_u = peaks.size / hours
    xi, sigma = _gpd_pwm(peaks - u)
    if rate >= lam_u:   # within the data: the empirical level, not the tail
        keep = max(1, int(np.floor(rate * hours)))
        enough = [p for _, p in levels if p.size >= keep]
        pool = enough[0] if enough else levels[-1][1]
        eta = float(np.sort(pool)[::-1][min(keep, pool.size) - 1])
    elif abs(xi) < 1e-9:
        eta = u + sigma * float(np.log(lam_u / rate))
    else:
        eta = u + sigma / xi * float((lam_u / rate) ** xi - 1.0)
    return EtaCalibration("rate", rate, None, float(m.mean()), None, float(eta),
                          int(m.size), tail={"u": u, "xi": xi, "sigma": sigma,
                                             "clusters": float(peaks.size),
                                             "hours": float(hours)})


def false_alarm_rate(M: np.ndarray, eta: float) -> float:
    """Fraction of valid (finite) instants with ``M ≥ η`` — the detector's trip rule.

    Returns NaN when M has no valid instant.
    """
    arr = np.asarray(M, dtype=float).ravel()
    arr = arr[np.isfinite(arr)]
    if arr.size == 0:
        return float("nan")
    return float(np.count_nonzero(arr >= float(eta)) / arr.size)


def windowed_metric_over_segments(metric_factory: Callable[[], Any],
                                  cand_segments: Iterable[np.ndarray]) -> np.ndarray:
    """Metric M over several trajectories, resetting between them (eq. 1 windows).

    Parameters
    ----------
    metric_factory : callable
        Zero-argument callable returning a metric of :mod:`pwmp.models.core.metrics` (for instance
        ``functools.partial(make_metric, "mean", 1000)``).
    cand_segments : iterable of ndarray, each (k_i, n_m)
        Candidate errors of each healthy trajectory, in time order.

    Returns
    -------
    M : ndarray, shape (Σ k_i,)
        Concatenated M, with NaN wherever M is not a valid instance: during each
        segment's warm-up and on out-of-domain samples (whose repeated value must not be
        counted twice in μ_M). Feed it to :func:`eta_eq2`.
    """
    metric = metric_factory()
    out = []
    for seg in cand_segments:
        metric.reset()
        M = metric.update(seg)
        out.append(np.where(metric.last_in_domain, M, np.nan))
    if not out:
        return np.zeros(0)
    return np.concatenate(out)
