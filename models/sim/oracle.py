"""Oracle residual generator: the simulator's exact inverse dynamics as sub-models.

On the built-in SCARA robot (:mod:`pwmp.models.sim.simulate`) the torque is
``τ = ID(q, q̇, q̈, m_p) + noise`` with a hidden payload ``m_p`` per trajectory drawn
from :data:`~pwmp.models.sim.simulate.PAYLOADS_KG`. The best any residual generator of
x = (q, q̇, q̈) can do is eq. (5) with the true dynamics as the sub-models, one per
payload: ``e = min_p |τ − ID(x, p)|``.

:class:`OracleModel` exposes that as the same ``candidate_errors(X, tau)`` as
:class:`~pwmp.models.core.model.PwmpModel` — per axis ``(n, n_payloads)`` absolute errors in units
of the normalised torque ``τ_a / y_scale_a`` — together with ``features``, ``axes``
(with their ``calibration`` records), ``n_axes``, ``metadata`` and ``model_id``. The
metrics, η of eq. (2), :func:`pwmp.models.core.calibration.calibrate_model`,
:func:`pwmp.models.core.pipeline.build_detector` and :func:`pwmp.models.core.pipeline.detect_recording`
therefore score it with the very code that scores a fitted model. Build it with
:meth:`OracleModel.from_model` to share a fitted model's feature stencil and
``y_scale`` (so η and M of both are in the same units), or :meth:`OracleModel.from_recording`.

The features are those of the model's stencil (differentiated encoder positions), so
the oracle's residual includes the derivative and quantisation error that any model of
x faces; given the exact (q, q̇, q̈) and the noise-free torque it is zero. Built with
``features=ExactFeatures(spec, q, q̇, q̈)`` (:class:`ExactFeatures`: the simulator's exact
motion on the rows the stencil keeps) it is the limit for the *robot*: only the torque
sensor's noise, ripple and quantisation remain.
numpy only.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from pwmp.models.core.errors import PwmpError
from pwmp.models.core.features import FeatureSpec
from pwmp.models.core.polyset import min_candidate
from pwmp.models.core.recording import Recording, median_dt
from pwmp.models.core.records import AxisCalibration, FitInfo
from pwmp.models.sim.simulate import PAYLOADS_KG, ScaraRobot

__all__ = ["ExactFeatures", "OracleAxis", "OracleModel"]


class ExactFeatures:
    """A feature stencil that returns the simulator's exact x = (q, q̇, q̈).

    ``transform(rec)`` keeps the rows (``valid`` mask) of ``base`` on ``rec`` — so an
    oracle on exact features is scored on the same rows as one on the stencil's — but
    gives the exact motion of those rows instead of the Savitzky–Golay derivatives of
    the quantised encoder positions. Every other attribute (``dt``, ``n_axes``,
    ``n_features``, ...) is ``base``'s.

    Parameters
    ----------
    base : FeatureSpec
        The fitted model's stencil.
    q, qd, qdd : ndarray, shape (n, n_axes)
        Exact motion of the ``n`` rows of the recordings it will transform (one
        trajectory of a simulated recording, or a faulty copy of it).
    """

    def __init__(self, base: FeatureSpec, q: np.ndarray, qd: np.ndarray, qdd: np.ndarray):
        self.base = base
        X = np.hstack([np.asarray(v, dtype=float) for v in (q, qd, qdd)])
        if X.ndim != 2 or X.shape[1] != base.n_features:
            raise PwmpError(f"exact motion of shape {X.shape}, features expect "
                            f"(n, {base.n_features})")
        self.X = X

    def __getattr__(self, name):
        if name == "base":  # not set yet (copy/pickle): no recursion
            raise AttributeError(name)
        return getattr(self.base, name)

    def transform(self, rec: Recording) -> tuple[np.ndarray, np.ndarray]:
        """(exact X, the base stencil's valid mask) of ``rec``'s rows."""
        if rec.n_samples != self.X.shape[0]:
            raise PwmpError(f"recording of {rec.n_samples} rows, exact motion of "
                            f"{self.X.shape[0]}")
        _, valid = self.base.transform(rec)
        return self.X, valid

    def torque(self, rec: Recording) -> np.ndarray:
        """The logged torque, never the stencil's τ filter: exact x against what the
        sensor gave (a filtered τ would need the dynamics of the filtered motion)."""
        return rec.tau


@dataclass
class OracleAxis:
    """One axis of the oracle: torque scale and calibration (as :class:`AxisModel`)."""

    axis: int
    y_scale: float
    n_models: int
    calibration: AxisCalibration = field(default_factory=AxisCalibration)
    fit: FitInfo = field(default_factory=FitInfo)

    @property
    def n_coeffs(self) -> int:
        return 0


class OracleModel:
    """Exact inverse dynamics of a simulated robot, one candidate per hidden context.

    Parameters
    ----------
    features : FeatureSpec or ExactFeatures
        How x = (q, q̇, q̈) is built from a recording: the fitted model's stencil, or
        the simulator's exact motion (:class:`ExactFeatures`).
    y_scale : sequence of 4 floats
        Per-axis torque scale; candidate errors are ``|τ_a − ID_a(x, p)| / y_scale_a``.
    robot : ScaraRobot or zoo robot, optional
        The simulated robot (the built-in SCARA when omitted): anything with ``n_axes``
        and ``inverse_dynamics(q, qd, qdd, context)``, e.g. a robot of
        :mod:`pwmp.models.sim.zoo`.
    payloads : sequence
        Candidate hidden contexts: payloads (kg) for a SCARA (the simulator's
        :data:`PAYLOADS_KG` by default), ``(payload_kg, tool, warmth)`` for a zoo arm
        (``robot.contexts(truth, trajectory_id)``).
    model_id : str
        Copied into the detector's events.
    """

    def __init__(self, features: FeatureSpec | ExactFeatures, y_scale: Sequence[float],
                 robot: ScaraRobot | None = None,
                 payloads: Sequence[float] = PAYLOADS_KG, model_id: str = "oracle"):
        self.robot = robot if robot is not None else ScaraRobot()
        if features.n_axes != self.robot.n_axes:
            raise PwmpError(f"the oracle models a {self.robot.n_axes}-axis robot; "
                            f"features have {features.n_axes} axes")
        scale = np.asarray(y_scale, dtype=float).reshape(-1)
        if scale.shape != (self.robot.n_axes,) or not np.all(np.isfinite(scale)
                                                              & (scale > 0)):
            raise PwmpError(f"y_scale must be {self.robot.n_axes} positive numbers, "
                            f"got {y_scale!r}")
        self.payloads = tuple(p if isinstance(p, tuple) else float(p) for p in payloads)
        if not self.payloads:
            raise PwmpError("the oracle needs at least one payload")
        self.features = features
        self.axes = [OracleAxis(axis=a + 1, y_scale=float(scale[a]),
                                n_models=len(self.payloads))
                     for a in range(self.robot.n_axes)]
        self.model_id = str(model_id)
        self.metadata: dict = {"kind": "oracle", "payloads_kg": [
                                   list(p) if isinstance(p, tuple) else p
                                   for p in self.payloads],
                               "y_scale": scale.tolist()}

    # -- constructors ------------------------------------------------------------------
    @classmethod
    def from_model(cls, model, robot: ScaraRobot | None = None,
                   payloads: Sequence[float] = PAYLOADS_KG) -> OracleModel:
        """Oracle with the feature stencil and per-axis ``y_scale`` of a fitted model."""
        scales = {a.axis: a.y_scale for a in model.axes}
        missing = [k for k in range(1, model.n_axes + 1) if k not in scales]
        if missing:
            raise PwmpError(f"model {model.model_id} has no axis {missing}: the oracle "
                            "needs every axis' y_scale")
        return cls(model.features, [scales[k] for k in range(1, model.n_axes + 1)],
                   robot=robot, payloads=payloads,
                   model_id=f"oracle:{model.model_id}" if model.model_id else "oracle")

    @classmethod
    def from_recording(cls, rec: Recording, robot: ScaraRobot | None = None,
                       payloads: Sequence[float] = PAYLOADS_KG,
                       features: FeatureSpec | None = None) -> OracleModel:
        """Oracle with ``y_scale`` = 99th percentile of |τ| of ``rec`` (as ``fit_model``)."""
        spec = features or FeatureSpec(n_axes=rec.n_axes, dt=median_dt(rec))
        s = np.percentile(np.abs(rec.tau), 99, axis=0)
        return cls(spec, np.where(s > 0, s, 1.0), robot=robot, payloads=payloads)

    # -- the PwmpModel interface -------------------------------------------------------
    @property
    def n_axes(self) -> int:
        return self.features.n_axes

    def axis(self, number: int) -> OracleAxis:
        for a in self.axes:
            if a.axis == number:
                return a
        raise PwmpError(f"oracle has no axis {number}")

    def predict_all(self, X: np.ndarray) -> np.ndarray:
        """Exact torques for every payload: (n, n_axes, n_payloads), in N·m / N."""
        X = self._check_X(X)
        n = self.n_axes
        q, qd, qdd = X[:, :n], X[:, n:2 * n], X[:, 2 * n:3 * n]
        return np.stack([self.robot.inverse_dynamics(q, qd, qdd, p)
                         for p in self.payloads], axis=2)

    def candidate_errors(self, X: np.ndarray, tau: np.ndarray) -> list[np.ndarray]:
        """Per axis, ``|τ_a − ID_a(x, p)| / y_scale_a``, shape (n, n_payloads).

        NaN for every candidate of a row with non-finite features (the oracle has no
        training domain: the true dynamics hold everywhere).
        """
        X = self._check_X(X)
        tau = np.asarray(tau, dtype=float)
        if tau.ndim != 2 or tau.shape != (X.shape[0], self.n_axes):
            raise PwmpError(f"torques of shape {tau.shape}, oracle expects "
                            f"({X.shape[0]}, {self.n_axes})")
        ok = np.isfinite(X).all(axis=1)
        pred = self.predict_all(np.where(ok[:, None], X, 0.0))
        out = []
        for a in self.axes:
            k = a.axis - 1
            err = np.abs(tau[:, k:k + 1] - pred[:, k, :]) / a.y_scale
            err[~ok] = np.nan
            out.append(err)
        return out

    def detection_errors(self, X: np.ndarray, tau: np.ndarray) -> list[np.ndarray]:
        """What the detector sees: the oracle has no noise scale, so its candidates."""
        return self.candidate_errors(X, tau)

    def residuals(self, X: np.ndarray, tau: np.ndarray) -> np.ndarray:
        """e of eq. (5) per axis: (n, n_axes)."""
        return np.stack([min_candidate(c) for c in self.candidate_errors(X, tau)],
                        axis=1)

    def _check_X(self, X) -> np.ndarray:
        X = np.asarray(X, dtype=float)
        if X.ndim != 2 or X.shape[1] != self.features.n_features:
            raise PwmpError(f"features of shape {X.shape}, oracle expects "
                            f"(n, {self.features.n_features})")
        return X

    def __repr__(self) -> str:
        return (f"OracleModel(payloads={list(self.payloads)}, "
                f"y_scale={[round(a.y_scale, 4) for a in self.axes]})")
