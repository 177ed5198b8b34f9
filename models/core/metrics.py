"""Windowed statistics M of eq. (1), streamed one sample or one batch at a time.

Alamir & Clavel fire an alarm when a measure ``M[e(.)]_{t-T}^t`` of the residual profile
over the last T samples exceeds a threshold η (eq. 1); the residual is the implicit one of
eq. (5), ``e(t) = min_k |τ(t) − P_k(x(t))|``. Every metric here consumes the candidate
absolute errors ``cand`` of shape ``(k_samples, n_m)`` (one column per polynomial, NaN where
polynomial k's validity domain does not cover x) and returns M after each sample.

Conventions shared by every metric (documented once, in ``docs/detection.md``):

warm-up
    M is NaN until ``window`` in-domain samples have been seen since construction or the
    last :meth:`WindowMetric.reset`. After that every in-domain sample yields a finite M.
out of domain
    A sample whose candidates are all NaN carries no information on the residual. It is
    skipped: the metric state is unchanged, the returned M repeats the last value (NaN
    during warm-up) and the sample is flagged ``False`` in :attr:`WindowMetric.last_in_domain`
    and counted in :attr:`WindowMetric.n_out_of_domain`. Out-of-domain samples do not enter
    the window: the window is the last T *in-domain* samples.
batch ≡ stream
    ``update`` on a batch gives bit-identical output to the same samples fed one at a time
    (any split). The windowed sums use a blocked scheme (below) whose floating-point
    operations do not depend on how the stream is cut, and never subtract, so they neither
    drift nor turn an ``inf`` into NaN.

Only numpy is imported: the streaming agent imports this module.
"""

from __future__ import annotations

from typing import Any, ClassVar

import numpy as np

from pwmp.models.core.errors import PwmpError, finite_float

__all__ = [
    "METRICS",
    "CountMetric",
    "CusumMetric",
    "MeanMetric",
    "MetricError",
    "SwitchingMetric",
    "WindowMetric",
    "calibrate_metric_params",
    "make_metric",
    "metric_from_dict",
    "min_residual",
    "windowed_metric",
]


class MetricError(PwmpError, ValueError):
    """Bad parameters or input for a windowed metric."""


_IN1 = np.ones(1, dtype=bool)     # last_in_domain of one sample (read-only, shared)
_OUT1 = np.zeros(1, dtype=bool)
_IN1.setflags(write=False)
_OUT1.setflags(write=False)


def min_residual(cand: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Implicit residual of eq. (5) from candidate errors, with the in-domain mask.

    Parameters
    ----------
    cand : ndarray, shape (k, n_m)
        Candidate absolute errors ``|τ − P_κ(x)|``; NaN where polynomial κ does not cover x.
        ``n_m = 0`` (an axis without polynomials) makes every sample out of domain.

    Returns
    -------
    e : ndarray, shape (k,)
        ``min_κ cand[:, κ]`` ignoring NaN; NaN for an out-of-domain row.
    in_domain : ndarray of bool, shape (k,)
        ``True`` where at least one candidate is not NaN.
    """
    cand = _check_cand(cand)
    e = _fmin_rows(cand)
    return e, ~np.isnan(e)


def _check_cand(cand: Any) -> np.ndarray:
    arr = np.asarray(cand, dtype=float)
    if arr.ndim != 2:
        raise MetricError(
            f"candidate errors must have shape (k_samples, n_m), got shape {arr.shape}"
        )
    return arr


def _fmin_rows(cand: np.ndarray) -> np.ndarray:
    # fmin skips NaN: NaN only where the row is all NaN (or has no column at all)
    if cand.shape[0] == 0 or cand.shape[1] == 0:
        return np.full(cand.shape[0], np.nan)
    return np.fmin.reduce(cand, axis=1)


def _check_window(window: Any) -> int:
    if isinstance(window, bool) or not isinstance(window, int | np.integer):
        raise MetricError(f"window must be an integer number of samples, got {window!r}")
    if window < 1:
        raise MetricError(f"window must be >= 1 sample, got {window}")
    return int(window)


def _check_float(name: str, value: Any, *, minimum: float | None = None,
                 allow_none: bool = False) -> float | None:
    if value is None and allow_none:
        return None
    v = finite_float(name, value, MetricError)
    if minimum is not None and v < minimum:
        raise MetricError(f"{name} must be >= {minimum}, got {v}")
    return v


class _BlockedWindowSum:
    """Sum of the last T values, exact-to-batching and drift-free, O(T) memory.

    The stream is cut into blocks of T values aligned on the first value since reset.
    The window ending at position p of the current block is the head ``[0..p]`` of the
    current block plus the tail ``[p+1..T-1]`` of the previous one, so its sum is
    ``pre[p] + suf[p+1]``: ``pre`` is the sequential prefix sum of the current block
    (``np.cumsum`` accumulates left to right, the same additions as ``pre += v`` one value
    at a time) and ``suf`` the suffix sums of the previous block, computed once when that
    block completes. Each is a sum of at most T values, so there is no drift, and the
    floating-point operations performed do not depend on how the stream is batched.
    """

    __slots__ = ("T", "n", "pos", "pre", "ring", "suf")

    def __init__(self, T: int):
        self.T = T
        self.ring = np.zeros(T)
        self.suf = np.zeros(T + 1)  # suf[T] == 0 stays: window == current block
        self.reset()

    def reset(self) -> None:
        self.ring[:] = 0.0
        self.suf[:] = 0.0
        self.pos = 0
        self.pre = 0.0
        self.n = 0

    def push1(self, x: float) -> float:
        """Fast path of :meth:`_push_rows` for one value: the window sum after it (NaN in
        warm-up), by the same two IEEE additions (``tests/test_fast_paths.py``), at a
        twentieth of its cost (``benchmarks/fast_path_benchmark.py``)."""
        T = self.T
        pos = self.pos
        pre = self.pre + x
        out = pre + float(self.suf[pos + 1])
        self.ring[pos] = x
        pos += 1
        self.pre = pre
        if pos == T:
            self.suf[:T] = np.cumsum(self.ring[::-1])[::-1]
            pos = 0
            self.pre = 0.0
        self.pos = pos
        if self.n < T - 1:
            out = np.nan
        self.n += 1
        return out

    def push(self, v: np.ndarray) -> np.ndarray:
        """Append values ``v`` (m,) and return the window sums after each (NaN in warm-up)."""
        if v.shape[0] == 1:  # streaming fast path
            return np.array([self.push1(float(v[0]))])
        return self._push_rows(v)

    def _push_rows(self, v: np.ndarray) -> np.ndarray:
        """:meth:`push` of m values: the definition."""
        m = v.shape[0]
        T = self.T
        out = np.empty(m)
        i = 0
        while i < m:
            chunk = v[i:i + T - self.pos]
            c = chunk.shape[0]
            pres = np.cumsum(np.concatenate(([self.pre], chunk)))[1:]
            p = np.arange(self.pos, self.pos + c)
            out[i:i + c] = pres + self.suf[p + 1]
            self.ring[self.pos:self.pos + c] = chunk
            self.pos += c
            self.pre = float(pres[-1])
            if self.pos == T:
                self.suf[:T] = np.cumsum(self.ring[::-1])[::-1]
                self.pos = 0
                self.pre = 0.0
            i += c
        # warm-up: the j-th value pushed now is value number n + j + 1 since reset
        n_warm = min(m, max(0, T - 1 - self.n))
        out[:n_warm] = np.nan
        self.n += m
        return out


class WindowMetric:
    """Base of the streaming windowed metrics M of eq. (1).

    Subclasses implement ``_push(cand, e) -> M`` for rows that are all in domain;
    the base class handles validation, out-of-domain skipping and warm-up bookkeeping.

    Parameters
    ----------
    window : int
        T of eq. (1) in samples (also the warm-up length).

    Attributes
    ----------
    last_in_domain : ndarray of bool, shape (k,)
        In-domain mask of the last :meth:`update` call.
    n_out_of_domain : int
        Out-of-domain samples skipped since the last :meth:`reset`.
    n_samples : int
        Samples received since the last :meth:`reset`.
    """

    name: ClassVar[str] = ""

    def __init__(self, window: int):
        self.window = _check_window(window)

    # -- parameters ---------------------------------------------------------------
    def get_params(self) -> dict[str, Any]:
        """Parameters other than ``window``, as plain Python types."""
        return {}

    def to_dict(self) -> dict[str, Any]:
        """Plain-type description ``{"name", "window", "params"}`` (msgpack-ready)."""
        return {"name": self.name, "window": self.window, "params": self.get_params()}

    @classmethod
    def from_params(cls, d: dict[str, Any]) -> WindowMetric:
        """Build from :meth:`to_dict` output (the ``name`` key, if any, must match)."""
        name = d.get("name", cls.name)
        if name != cls.name:
            raise MetricError(f"{cls.__name__} cannot load a {name!r} metric")
        return cls(d["window"], **dict(d.get("params", {})))

    def __repr__(self) -> str:
        params = "".join(f", {k}={v!r}" for k, v in self.get_params().items())
        return f"{type(self).__name__}(window={self.window}{params})"

    # -- streaming ----------------------------------------------------------------
    def reset(self) -> None:
        """Forget every sample: back to warm-up (e.g. after a data gap)."""
        self._last = np.nan
        self._n_ood = 0
        self._n = 0
        self._last_in_domain = np.zeros(0, dtype=bool)
        self._reset_state()

    def _reset_state(self) -> None:  # pragma: no cover - abstract
        raise NotImplementedError

    def _push(self, cand: np.ndarray, e: np.ndarray) -> np.ndarray:  # pragma: no cover
        """M after each of these in-domain rows; ``e`` is their residual of eq. (5)."""
        raise NotImplementedError

    def _push1(self, cand: np.ndarray, e: float) -> float:
        """M after one in-domain row ``cand`` (1, n_m) of residual ``e`` (subclasses
        with a scalar recursion override it; the result is :meth:`_push`'s)."""
        return float(self._push(cand, np.array([e]))[0])

    def update(self, cand: np.ndarray) -> np.ndarray:
        """Consume ``k`` samples of candidate errors and return M after each.

        Parameters
        ----------
        cand : ndarray, shape (k, n_m)
            Candidate absolute errors ``|τ − P_κ(x)|`` (NaN outside a validity domain).

        Returns
        -------
        M : ndarray, shape (k,)
            The metric after each sample; NaN during warm-up; the previous value repeated
            on an out-of-domain sample (see :attr:`last_in_domain`).
        """
        cand = _check_cand(cand)
        if cand.shape[0] == 1:
            M, _ = self.update1(cand)
            return np.array([M])
        return self._update_rows(cand)

    def _update_rows(self, cand: np.ndarray) -> np.ndarray:
        """:meth:`update` of k samples (checked): the definition."""
        k = cand.shape[0]
        e = _fmin_rows(cand)  # eq. (5)
        in_domain = ~np.isnan(e)
        n_in = int(np.count_nonzero(in_domain))
        if n_in == k and k:  # the common case: nothing to skip
            out = self._push(cand, e)
            self._last = float(out[-1])
        elif n_in:
            idx = np.flatnonzero(in_domain)
            vals = self._push(cand[idx], e[idx])
            # forward-fill: each sample takes M of the last in-domain sample at or before it
            src = np.cumsum(in_domain) - 1  # index into vals, -1 before the first
            out = np.where(src >= 0, vals[np.maximum(src, 0)], self._last)
            self._last = float(vals[-1])
        else:
            out = np.full(k, self._last)
        self._n += k
        self._n_ood += k - n_in
        self._last_in_domain = in_domain
        return out

    def update1(self, cand: np.ndarray) -> tuple[float, bool]:
        """Fast path of :meth:`_update_rows` for one sample, ``cand`` of shape (1, n_m)
        (not checked): ``(M, in_domain)`` as Python scalars, the same values and state
        (``tests/test_fast_paths.py``). The streaming agent's per-sample path."""
        row = cand[0]
        e = float(np.fmin.reduce(row)) if row.shape[0] else np.nan  # eq. (5)
        self._n += 1
        if e != e:                        # out of domain: skipped, M repeated
            self._n_ood += 1
            self._last_in_domain = _OUT1
            return self._last, False
        M = self._push1(cand, e)
        self._last = M
        self._last_in_domain = _IN1
        return M, True

    @property
    def last_in_domain(self) -> np.ndarray:
        return self._last_in_domain.copy()

    @property
    def n_out_of_domain(self) -> int:
        return self._n_ood

    @property
    def n_samples(self) -> int:
        return self._n

    @property
    def warmed_up(self) -> bool:
        """``True`` once M is defined (``window`` in-domain samples since reset)."""
        return self._n - self._n_ood >= self.window


class MeanMetric(WindowMetric):
    """Moving mean of the implicit residual: eq. (1) with M = mean over T samples.

    ``M_t = (1/T) Σ_{s=t−T+1}^{t} e_s`` with ``e_s = min_κ cand_s(κ)`` (eq. 5); the window
    used in section 5.4 of the paper (T = 10000 there).
    """

    name = "mean"

    def __init__(self, window: int):
        super().__init__(window)
        self._sum = _BlockedWindowSum(self.window)
        self.reset()

    def _reset_state(self) -> None:
        self._sum.reset()

    def _push(self, cand: np.ndarray, e: np.ndarray) -> np.ndarray:
        return self._sum.push(e) / self.window

    def _push1(self, cand: np.ndarray, e: float) -> float:
        return self._sum.push1(e) / self.window


class CountMetric(WindowMetric):
    """Fraction of the last T samples whose residual exceeds a level: section 1 of the paper.

    ``M_t = (1/T) #{s ∈ (t−T, t] : e_s > e_thr}``, e of eq. (5). The sum of 0/1 values is
    exact in floating point, so M is exact.

    Parameters
    ----------
    window : int
        T in samples.
    e_thr : float
        Per-axis level on e; calibrated as a quantile of healthy e (see
        :func:`calibrate_metric_params`, default p95).
    """

    name = "count"

    def __init__(self, window: int, e_thr: float):
        super().__init__(window)
        self.e_thr = _check_float("e_thr", e_thr, minimum=0.0)
        self._sum = _BlockedWindowSum(self.window)
        self.reset()

    def get_params(self) -> dict[str, Any]:
        return {"e_thr": self.e_thr}

    def _reset_state(self) -> None:
        self._sum.reset()

    def _push(self, cand: np.ndarray, e: np.ndarray) -> np.ndarray:
        return self._sum.push((e > self.e_thr).astype(float)) / self.window

    def _push1(self, cand: np.ndarray, e: float) -> float:
        return self._sum.push1(1.0 if e > self.e_thr else 0.0) / self.window


class CusumMetric(WindowMetric):
    """One-sided CUSUM of the residual (Page's test) as the measure M of eq. (1).

    ``g_t = min(cap, max(0, g_{t−1} + e_t − μ0 − drift))``, ``g_0 = 0``, e of eq. (5).

    Parameters
    ----------
    window : int
        Warm-up length in samples (the CUSUM has no window; T only sets when M is
        defined, like the other metrics).
    mu0 : float
        Healthy mean of e (calibration: ``mean(e_healthy)``).
    drift : float
        Allowance k subtracted each sample (calibration: ``0.5·std(e_healthy)``).
    cap : float or None
        Optional forgetting cap on g (bounds how long an old excursion is remembered).
    """

    name = "cusum"

    def __init__(self, window: int, mu0: float, drift: float,
                 cap: float | None = None):
        super().__init__(window)
        self.mu0 = _check_float("mu0", mu0)
        self.drift = _check_float("drift", drift, minimum=0.0)
        self.cap = _check_float("cap", cap, minimum=0.0, allow_none=True)
        self.reset()

    def get_params(self) -> dict[str, Any]:
        return {"mu0": self.mu0, "drift": self.drift, "cap": self.cap}

    def _reset_state(self) -> None:
        self._g = 0.0
        self._n_in = 0

    def _push(self, cand: np.ndarray, e: np.ndarray) -> np.ndarray:
        # sequential recursion in Python floats: same operations whatever the batching
        d = (e - (self.mu0 + self.drift)).tolist()
        out = np.empty(len(d))
        g, cap = self._g, self.cap
        for i, di in enumerate(d):
            g = g + di
            g = max(g, 0.0)
            if cap is not None and g > cap:
                g = cap
            out[i] = g
        self._g = g
        n_warm = min(len(d), max(0, self.window - 1 - self._n_in))
        out[:n_warm] = np.nan
        self._n_in += len(d)
        return out


class SwitchingMetric(WindowMetric):
    """Switching-cost dynamic programme over the candidate polynomials.

    ``C_t(κ) = cand_t(κ) + min(γ C_{t−1}(κ), γ min_j C_{t−1}(j) + λ)``, ``C_0 = 0``,
    ``M_t = (1 − γ) min_κ C_t(κ)``: a discounted cost of explaining the recent samples by
    a sequence of polynomials of eq. (5), each change of polynomial costing λ. With λ = 0
    M is the exponentially weighted mean of e; λ > 0 penalises explaining successive
    samples by jumping between polynomials. A NaN candidate is an infinite cost for that
    step. For a constant e on one polynomial M → e, so M has the units of e.

    Parameters
    ----------
    window : int
        Forgetting time constant τ_f in samples (γ = exp(−1/window), i.e.
        γ = exp(−dt/τ_f)); also the warm-up length.
    penalty : float
        Switching penalty λ in units of e (calibration heuristic: the healthy p95 of e,
        a switch costs as much as one large healthy error).
    gamma : float or None
        Overrides the forgetting factor γ ∈ (0, 1).
    """

    name = "switching"

    def __init__(self, window: int, penalty: float = 0.0,
                 gamma: float | None = None):
        super().__init__(window)
        self.penalty = _check_float("penalty", penalty, minimum=0.0)
        self.gamma = _check_float("gamma", gamma, allow_none=True)
        if self.gamma is not None and not 0.0 < self.gamma < 1.0:
            raise MetricError(f"gamma must be in (0, 1), got {self.gamma}")
        self.gamma_ = (self.gamma if self.gamma is not None
                       else float(np.exp(-1.0 / self.window)))
        self.reset()

    def get_params(self) -> dict[str, Any]:
        return {"penalty": self.penalty, "gamma": self.gamma}

    def _reset_state(self) -> None:
        self._C: np.ndarray | None = None
        self._n_in = 0

    def _push(self, cand: np.ndarray, e: np.ndarray) -> np.ndarray:
        n_m = cand.shape[1]
        if self._C is None:
            self._C = np.zeros(n_m)
        elif self._C.shape[0] != n_m:
            raise MetricError(
                f"switching metric saw {self._C.shape[0]} candidates, now {n_m}"
            )
        cost = np.where(np.isnan(cand), np.inf, cand)
        g, lam, C = self.gamma_, self.penalty, self._C
        out = np.empty(cand.shape[0])
        stay = np.empty(n_m)
        for i in range(cand.shape[0]):
            np.multiply(C, g, out=stay)
            jump = g * float(C.min()) + lam
            np.minimum(stay, jump, out=stay)
            np.add(cost[i], stay, out=C)
            out[i] = float(C.min())
        out *= 1.0 - g
        n_warm = min(cand.shape[0], max(0, self.window - 1 - self._n_in))
        out[:n_warm] = np.nan
        self._n_in += cand.shape[0]
        return out


#: metric name -> class, for :func:`make_metric` and the model file.
METRICS: dict[str, type[WindowMetric]] = {
    cls.name: cls for cls in (MeanMetric, CountMetric, CusumMetric, SwitchingMetric)
}


def make_metric(name: str, window: int, **params: Any) -> WindowMetric:
    """Build a metric of eq. (1) by name: ``"mean"``, ``"count"``, ``"cusum"``, ``"switching"``."""
    try:
        cls = METRICS[name]
    except KeyError:
        raise MetricError(
            f"unknown metric {name!r}; choose one of {sorted(METRICS)}"
        ) from None
    try:
        return cls(window, **params)
    except TypeError as exc:  # wrong parameter names
        raise MetricError(f"metric {name!r}: {exc}") from None


def metric_from_dict(d: dict[str, Any]) -> WindowMetric:
    """Inverse of :meth:`WindowMetric.to_dict`."""
    if not isinstance(d, dict) or "name" not in d or "window" not in d:
        raise MetricError(f"not a metric description: {d!r}")
    return make_metric(d["name"], d["window"], **dict(d.get("params") or {}))


def windowed_metric(cand: np.ndarray, name: str, window: int,
                    **params: Any) -> tuple[np.ndarray, np.ndarray]:
    """Batch M of eq. (1) over one whole trajectory (calibration).

    Identical, bit for bit, to streaming the same samples through
    ``make_metric(name, window, **params)``, because it is exactly that.

    Returns
    -------
    M : ndarray, shape (k,)
    in_domain : ndarray of bool, shape (k,)
    """
    metric = make_metric(name, window, **params)
    M = metric.update(cand)
    return M, metric.last_in_domain


def calibrate_metric_params(name: str, e_healthy: np.ndarray, *, q: float = 0.95,
                            drift_factor: float = 0.5) -> dict[str, Any]:
    """Per-axis metric parameters learned from healthy residuals e of eq. (5).

    ``count``: ``e_thr`` = q-quantile of e. ``cusum``: ``mu0`` = mean of e, ``drift`` =
    ``drift_factor``·std of e. ``switching``: ``penalty`` = q-quantile of e. ``mean``: none.
    NaN (out-of-domain) residuals are ignored.
    """
    if name not in METRICS:
        raise MetricError(f"unknown metric {name!r}; choose one of {sorted(METRICS)}")
    e = np.asarray(e_healthy, dtype=float).ravel()
    e = e[~np.isnan(e)]
    if name == "mean":
        return {}
    if e.size == 0:
        raise MetricError("no in-domain healthy residual to calibrate from")
    if not 0.0 < q < 1.0:
        raise MetricError(f"q must be in (0, 1), got {q}")
    if name == "count":
        return {"e_thr": float(np.quantile(e, q))}
    if name == "cusum":
        return {"mu0": float(e.mean()), "drift": float(drift_factor * e.std())}
    return {"penalty": float(np.quantile(e, q))}
