"""Features x = (q, q̇, q̈) of eq. (7): derivative stencils shared by batch and stream.

The derivatives are fixed-lag FIR stencils over the last ``2h + 1`` samples: the
features of sample ``k`` are known once sample ``k + h`` has arrived. The batch path
(:meth:`FeatureSpec.transform`) and the streaming path (:class:`StreamingFeatures`)
both call :func:`apply_stencil`, so they perform the same floating-point operations in
the same order and give bit-identical features. Derivatives never cross a trajectory
boundary: the first and last ``h`` samples of each trajectory have no features.

With ``tau_filter`` the torque goes through the same window's zero-phase
Savitzky–Golay smoother ("parallel filtering" of robot identification: τ and x see the
same low-pass), :meth:`FeatureSpec.torque` in batch and the same stencil in the stream,
so the lag stays ``h``. The window is set in seconds by :func:`half_width_for`
(``FitConfig.derivative_window_s``), so it spans the same time at every sample rate.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from functools import cached_property

import numpy as np
from pwmp.models.core.errors import PwmpError, check_is_fitted

DERIVATIVE_METHODS = ("central", "savgol")

#: span 2h·dt of the derivative stencil (s) of ``FitConfig.derivative_window_s`` (used
#: with ``half_width=0``): the best worst case on the zoo's development robots
#: (docs/modelling.md §3)
DERIVATIVE_WINDOW_S = 0.064


def _savgol_pinv(half_width: int, polyorder: int) -> np.ndarray:
    """Rows p = 0..polyorder: the coefficient of s^p of the local least-squares
    polynomial over s = −h..h, as a filter on the samples (oldest first)."""
    if half_width < 1:
        raise PwmpError("derivative half_width must be >= 1")
    if not 2 <= polyorder <= 2 * half_width:
        raise PwmpError(
            f"polyorder must be in [2, {2 * half_width}] for half_width {half_width}"
        )
    s = np.arange(-half_width, half_width + 1, dtype=float)
    vander = s[:, None] ** np.arange(polyorder + 1)[None, :]
    return np.linalg.pinv(vander)


def savgol_stencils(half_width: int, polyorder: int) -> tuple[np.ndarray, np.ndarray]:
    """Centred Savitzky–Golay first- and second-derivative taps for unit spacing.

    Returns ``(c1, c2)`` of length ``2h + 1``, oldest sample first, such that
    ``q̇_k ≈ Σ c1[j] q[k − h + j] / dt`` and ``q̈_k ≈ Σ c2[j] q[k − h + j] / dt²``.
    ``half_width=1, polyorder=2`` is the plain central difference.
    """
    pinv = _savgol_pinv(half_width, polyorder)
    return pinv[1].copy(), 2.0 * pinv[2].copy()


def savgol_taps(half_width: int, polyorder: int, derivative: int) -> np.ndarray:
    """Centred Savitzky–Golay taps of the ``derivative``-th derivative at the centre
    (unit spacing, oldest sample first): k! times the local polynomial's s^k row."""
    if not 0 <= derivative <= polyorder:
        raise PwmpError(f"derivative must be in [0, {polyorder}], got {derivative}")
    return math.factorial(derivative) * _savgol_pinv(half_width, polyorder)[derivative]


def savgol_smoother(half_width: int, polyorder: int) -> np.ndarray:
    """Centred Savitzky–Golay smoothing taps (order 0: the local polynomial's value at
    the centre), length ``2h + 1``, summing to 1; the identity when polyorder ≥ 2h."""
    return savgol_taps(half_width, polyorder, 0)


def min_half_width(polyorder: int) -> int:
    """The shortest half width whose stencil determines a polynomial of ``polyorder``:
    at least 1 and ⌈polyorder / 2⌉."""
    return max(1, -(-int(polyorder) // 2))


def half_width_for(window_s: float, dt: float, polyorder: int) -> int:
    """Half width h (samples) of a stencil spanning ``window_s`` seconds (2h·dt ≈
    window_s), at least :func:`min_half_width` so the fit is determined."""
    if not (window_s > 0 and np.isfinite(window_s)):
        raise PwmpError(f"derivative window must be a positive number of seconds, "
                        f"got {window_s}")
    if not (dt > 0 and np.isfinite(dt)):
        raise PwmpError(f"sample period must be positive, got {dt}")
    return max(min_half_width(polyorder), round(window_s / (2.0 * dt)))


def apply_stencil(buf: np.ndarray, taps: np.ndarray) -> np.ndarray:
    """Valid-mode FIR of ``taps`` along axis 0 of ``buf`` (rows oldest first).

    Output row ``i`` is ``Σ_j taps[j] · buf[i + j]``, accumulated tap by tap in a fixed
    order so that a ring of ``len(taps)`` rows and a whole trajectory agree bit for bit.
    """
    width = taps.shape[0]
    n = buf.shape[0] - width + 1
    if n <= 0:
        return np.empty((0,) + buf.shape[1:])
    acc = taps[0] * buf[0:n]
    for j in range(1, width):
        acc = acc + taps[j] * buf[j:j + n]
    return acc


@dataclass(frozen=True)
class FeatureSpec:
    """How x = (q, q̇, q̈) is built from a recording (eq. 7).

    Parameters
    ----------
    n_axes : number of joints N; x has 3N columns ``[q1..qN, q̇1..q̇N, q̈1..q̈N]``.
    dt : sample period (s).
    method : ``"central"`` (h = 1) or ``"savgol"`` (Savitzky–Golay, ``half_width``,
        ``polyorder``).
    use_measured_qd : take q̇ from measured ``qd`` when the recording has it, and q̈ as
        the first-derivative stencil of ``qd``; else both from ``q``.
    tau_filter : smooth τ with the same window's Savitzky–Golay smoother
        (:func:`savgol_smoother`, zero phase, lag ``h`` like the derivatives) so that
        the residual compares a low-passed τ with the dynamics of low-passed x. False in
        model files written before the field (raw τ).
    """

    n_axes: int
    dt: float
    method: str = "savgol"
    half_width: int = 3
    polyorder: int = 3
    use_measured_qd: bool = True
    tau_filter: bool = False

    @classmethod
    def from_window(cls, n_axes: int, dt: float, window_s: float = DERIVATIVE_WINDOW_S,
                    half_width: int = 0, polyorder: int = 3, **kw) -> FeatureSpec:
        """The spec whose stencil spans ``window_s`` seconds at ``dt``
        (:func:`half_width_for`); ``half_width`` > 0 overrides it in samples."""
        if half_width < 0:
            raise PwmpError(f"derivative half_width must be >= 1 (0: from the window), "
                            f"got {half_width}")
        h = int(half_width) or half_width_for(window_s, dt, polyorder)
        return cls(n_axes=n_axes, dt=dt, half_width=h, polyorder=polyorder, **kw)

    def __post_init__(self):
        if self.method not in DERIVATIVE_METHODS:
            raise PwmpError(f"unknown derivative method {self.method!r}")
        if self.method == "central":  # the plain central difference: h = 1, order 2
            object.__setattr__(self, "half_width", 1)
            object.__setattr__(self, "polyorder", 2)
        if not (self.dt > 0 and np.isfinite(self.dt)):
            raise PwmpError(f"sample period must be positive, got {self.dt}")
        savgol_stencils(self.half_width, self.polyorder)  # validates

    @property
    def lag(self) -> int:
        """Samples between a sample's arrival and the availability of its features."""
        return self.half_width

    @property
    def width(self) -> int:
        return 2 * self.half_width + 1

    @property
    def window_s(self) -> float:
        """Time spanned by the stencil, 2h·dt (s)."""
        return 2 * self.half_width * self.dt

    @property
    def n_features(self) -> int:
        return 3 * self.n_axes

    def taps(self) -> tuple[np.ndarray, np.ndarray]:
        """First- and second-derivative taps already divided by dt and dt²."""
        return self._taps

    @cached_property
    def _taps(self) -> tuple[np.ndarray, np.ndarray]:
        c1, c2 = savgol_stencils(self.half_width, self.polyorder)
        c1, c2 = c1 / self.dt, c2 / (self.dt * self.dt)
        c1.setflags(write=False)
        c2.setflags(write=False)
        return c1, c2

    @cached_property
    def _smoother(self) -> np.ndarray:
        c0 = savgol_smoother(self.half_width, self.polyorder)
        c0.setflags(write=False)
        return c0

    def torque_of_block(self, tau: np.ndarray) -> np.ndarray:
        """τ of the centre rows of one contiguous block (as :meth:`features_of_block`):
        rows h .. m−h−1, smoothed by :func:`savgol_smoother` when ``tau_filter``."""
        if self.tau_filter:
            return apply_stencil(tau, self._smoother)
        h = self.half_width
        return tau[h:tau.shape[0] - h]

    def torque(self, rec) -> np.ndarray:
        """τ (n, N) that goes with :meth:`transform`'s rows: ``rec.tau`` itself without
        ``tau_filter``; else smoothed inside each trajectory, NaN where features are
        incomplete."""
        if not self.tau_filter:
            return rec.tau
        out = np.full(rec.tau.shape, np.nan)
        h = self.half_width
        for seg in rec.segments():
            if seg.stop - seg.start >= self.width:
                out[seg.start + h:seg.stop - h] = self.torque_of_block(rec.tau[seg])
        return out

    def describe(self) -> str:
        """One line: method, window in samples and seconds, lag, polyorder, τ filter."""
        return (f"{self.method}, half width {self.half_width} samples = window "
                f"{self.window_s * 1e3:.1f} ms (lag {self.lag * self.dt * 1e3:.1f} ms), "
                f"polyorder {self.polyorder}, τ "
                + ("smoothed by the same window" if self.tau_filter else "raw"))

    def names(self) -> list[str]:
        n = self.n_axes
        return ([f"q{i}" for i in range(1, n + 1)] + [f"qd{i}" for i in range(1, n + 1)]
                + [f"qdd{i}" for i in range(1, n + 1)])

    def features_of_block(self, q: np.ndarray, qd: np.ndarray | None) -> np.ndarray:
        """Features of the centre rows of one contiguous block (no boundary inside).

        ``q`` (m, N), ``qd`` (m, N) or None; returns (m − 2h, 3N) for rows h .. m−h−1.
        """
        h = self.half_width
        centre = q[h:q.shape[0] - h]
        if qd is not None and self.use_measured_qd:
            vel = qd[h:qd.shape[0] - h]
            acc = apply_stencil(qd, self.taps()[0])
            return np.concatenate([centre, vel, acc], axis=1)
        # q̇ and q̈ from q in one pass: the taps of both side by side, over [q, q];
        # elementwise, each column gets the operations of its own stencil
        taps2 = self._taps_pair
        n = q.shape[1]
        if taps2.shape[1] != 2 * n:
            taps2 = np.concatenate([np.repeat(self.taps()[0][:, None], n, axis=1),
                                    np.repeat(self.taps()[1][:, None], n, axis=1)],
                                   axis=1)
        derivs = apply_stencil(np.concatenate([q, q], axis=1), taps2)
        return np.concatenate([centre, derivs], axis=1)

    @cached_property
    def _taps_pair(self) -> np.ndarray:
        """(2h + 1, 2N): the first-derivative taps in N columns, then the second's."""
        d1, d2 = self.taps()
        n = self.n_axes
        out = np.concatenate([np.repeat(d1[:, None], n, axis=1),
                              np.repeat(d2[:, None], n, axis=1)], axis=1)
        out.setflags(write=False)
        return out

    def transform(self, rec) -> tuple[np.ndarray, np.ndarray]:
        """Batch features of a :class:`~pwmp.models.core.recording.Recording`.

        Returns ``X`` (n, 3N) with NaN rows where the stencil is incomplete, and
        ``valid`` (n,) bool. Trajectory boundaries are never crossed.
        """
        if rec.n_axes != self.n_axes:
            raise PwmpError(
                f"recording has {rec.n_axes} axes, features expect {self.n_axes}")
        X = np.full((rec.n_samples, self.n_features), np.nan)
        valid = np.zeros(rec.n_samples, dtype=bool)
        h = self.half_width
        qd_all = rec.qd if (self.use_measured_qd and rec.qd is not None) else None
        for seg in rec.segments():
            m = seg.stop - seg.start
            if m < self.width:
                continue
            qd = None if qd_all is None else qd_all[seg]
            X[seg.start + h:seg.stop - h] = self.features_of_block(rec.q[seg], qd)
            valid[seg.start + h:seg.stop - h] = True
        return X, valid

    def to_dict(self) -> dict:
        """Plain fields; ``tau_filter`` only when on, so a model without it is written
        (and identified) exactly as before the field existed."""
        d = asdict(self)
        if not self.tau_filter:
            del d["tau_filter"]
        return d

    @classmethod
    def from_dict(cls, d: dict) -> FeatureSpec:
        """From :meth:`to_dict`; a dict written before ``tau_filter`` gets raw τ."""
        return cls(**{"tau_filter": False, **d})


class StreamingFeatures:
    """Sample-by-sample (or batch) features with a ring of the last ``2h + 1`` samples.

    ``update`` takes new rows of (t, q, τ[, qd]) and returns the rows whose features are
    now complete: their time stamps, features and torques (smoothed as
    :meth:`FeatureSpec.torque` with ``tau_filter``), delayed by ``spec.lag`` samples.
    Memory is O(2h + 1) rows. ``reset`` forgets the ring (after a gap).
    """

    def __init__(self, spec: FeatureSpec, *, has_qd: bool = False):
        self.spec = spec
        self.has_qd = bool(has_qd and spec.use_measured_qd)
        n = spec.n_axes
        self._keep = spec.width - 1
        # one ring of rows [t | q | q | τ (| qd)]: q twice so that q̇ and q̈ come out of
        # one stencil pass over a slice of it (see FeatureSpec.features_of_block)
        self._cols = 1 + 3 * n + (n if self.has_qd else 0)
        self._buf = np.empty((0, self._cols))

    def reset(self) -> None:
        self._buf = np.empty((0, self._cols))

    @property
    def buffered(self) -> int:
        return int(self._buf.shape[0])

    def update(self, t, q, tau, qd=None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Append rows; return ``(t_c, x_c, tau_c)`` for the rows now complete."""
        t = np.asarray(t, dtype=float).reshape(-1)
        q = np.asarray(q, dtype=float)
        tau = np.asarray(tau, dtype=float)
        if self.has_qd and qd is None:
            raise PwmpError("this stream was opened with measured qd; qd missing")
        n, k, old = self.spec.n_axes, t.shape[0], self._buf
        for name, a in (("q", q), ("tau", tau)):
            if a.shape[-1:] != (n,) or (a.shape[:-1] or (1,)) != (k,) or a.ndim > 2:
                raise PwmpError(f"{name} of shape {a.shape} for {k} time stamps and "
                                f"{n} axes")
        m = old.shape[0] + k
        buf = np.empty((m, self._cols))
        buf[:old.shape[0]] = old
        new = buf[old.shape[0]:]
        new[:, 0] = t
        new[:, 1:1 + n] = q            # (k, N), or one (N,) row
        new[:, 1 + n:1 + 2 * n] = q
        new[:, 1 + 2 * n:1 + 3 * n] = tau
        if self.has_qd:
            new[:, 1 + 3 * n:] = np.asarray(qd, dtype=float)
        spec = self.spec
        if m >= spec.width:
            h = spec.half_width
            sl = slice(h, m - h)
            if self.has_qd:
                x = spec.features_of_block(buf[:, 1:1 + n], buf[:, 1 + 3 * n:])
            else:               # features_of_block on q, its [q, q] already in place
                x = np.concatenate(
                    [buf[sl, 1:1 + n],
                     apply_stencil(buf[:, 1:1 + 2 * n], spec._taps_pair)], axis=1)
            out = (buf[sl, 0], x, spec.torque_of_block(buf[:, 1 + 2 * n:1 + 3 * n]))
        else:
            out = (np.empty(0), np.empty((0, 3 * n)), np.empty((0, n)))
        self._buf = buf[-self._keep:].copy()
        return out


class Normalizer:
    """Scale each feature by the 99th percentile of its absolute value (section 4)."""

    def __init__(self, percentile: float = 99.0):
        self.percentile = percentile

    def fit(self, X: np.ndarray) -> Normalizer:
        X = np.asarray(X, dtype=float)
        scale = np.nanpercentile(np.abs(X), self.percentile, axis=0)
        scale[~(scale > 0) | ~np.isfinite(scale)] = 1.0
        self.scale_ = scale
        return self

    def transform(self, X: np.ndarray) -> np.ndarray:
        check_is_fitted(self, "scale_")
        return np.asarray(X, dtype=float) / self.scale_

    def to_dict(self) -> dict:
        check_is_fitted(self, "scale_")
        return {"percentile": self.percentile, "scale": self.scale_.tolist()}

    @classmethod
    def from_dict(cls, d: dict) -> Normalizer:
        obj = cls(d["percentile"])
        obj.scale_ = np.asarray(d["scale"], dtype=float)
        return obj
