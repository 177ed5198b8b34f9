"""The fitted model of a robot: features, normalisation, one PolynomialSet per axis.

:class:`PwmpModel` is plain data plus the residual computation shared by every
consumer (``pwmp evaluate``, ``pwmp detect``, the streaming agent). It needs numpy only.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from models.errors import PwmpError
from models.features import FeatureSpec, Normalizer
from models.library import FeatureLibrary
from models.noise import NoiseScale
from models.polyset import PolynomialSet, min_candidate


@dataclass
class AxisModel:
    """One axis: its polynomial set, torque scale and calibration.

    ``y_scale`` is the 99th percentile of |τ| on training data: residuals are in units of
    this normalised torque. ``y_ref`` is median |τ/y_scale| on training data, the scale
    of eqs. (6) and (22). ``calibration`` holds the windowed metric and η (eq. 2).
    """

    axis: int
    polyset: PolynomialSet
    y_scale: float
    y_ref: float
    fit: dict = field(default_factory=dict)
    calibration: dict = field(default_factory=dict)
    noise: dict = field(default_factory=dict)

    @property
    def noise_scale(self) -> NoiseScale:
        """The state-dependent noise scale of the detection residual (cached)."""
        cached = self.__dict__.get("_noise_obj")
        if cached is None or cached[0] is not self.noise:
            cached = (self.noise, NoiseScale.from_dict(self.noise))
            self.__dict__["_noise_obj"] = cached
        return cached[1]

    @property
    def n_models(self) -> int:
        return self.polyset.n_models

    @property
    def n_coeffs(self) -> int:
        return self.polyset.n_coeffs


@dataclass
class PwmpModel:
    """A fitted piece-wise polynomial residual generator for every axis of a robot.

    ``x_lo``/``x_hi`` bound the normalised features seen in training (with a margin):
    outside them a sample is *out of the training domain*.
    """

    features: FeatureSpec
    normalizer: Normalizer
    library: FeatureLibrary
    axes: list[AxisModel]
    x_lo: np.ndarray
    x_hi: np.ndarray
    metadata: dict = field(default_factory=dict)
    model_id: str = ""

    @property
    def n_axes(self) -> int:
        return self.features.n_axes

    def axis(self, number: int) -> AxisModel:
        for a in self.axes:
            if a.axis == number:
                return a
        raise PwmpError(f"model has no axis {number} (axes: "
                        f"{[a.axis for a in self.axes]})")

    def normalise(self, X: np.ndarray) -> np.ndarray:
        return self.normalizer.transform(X)

    def in_training_domain(self, Xn: np.ndarray) -> np.ndarray:
        """(n,) bool: every normalised feature inside the range seen in training."""
        with np.errstate(invalid="ignore"):
            return ((Xn >= self.x_lo) & (Xn <= self.x_hi)).all(axis=1)

    def candidate_errors(self, X: np.ndarray, tau: np.ndarray) -> list[np.ndarray]:
        """Per axis, |τ_a/y_scale − P_k(x)| (n, n_m) in normalised torque units.

        NaN where a polynomial's validity domain does not cover x, and for every
        candidate of a row outside the training domain or with NaN features.
        """
        X = np.asarray(X, dtype=float)
        tau = np.asarray(tau, dtype=float)
        if X.ndim != 2 or X.shape[1] != self.features.n_features:
            raise PwmpError(f"features of shape {X.shape}, model expects "
                            f"(n, {self.features.n_features})")
        if tau.ndim != 2 or tau.shape[1] != self.n_axes or tau.shape[0] != X.shape[0]:
            raise PwmpError(f"torques of shape {tau.shape}, model expects "
                            f"({X.shape[0]}, {self.n_axes})")
        Xn = self.normalise(X)
        ok = np.isfinite(Xn).all(axis=1) & self.in_training_domain(Xn)
        Xs = np.where(ok[:, None], Xn, 0.0)
        G = self.library.base(Xs)  # shared by every axis
        out = []
        for a in self.axes:
            err = a.polyset.candidate_errors(Xs, tau[:, a.axis - 1] / a.y_scale, G)
            err[~ok] = np.nan
            out.append(err)
        return out

    def detection_errors(self, X: np.ndarray, tau: np.ndarray) -> list[np.ndarray]:
        """What the detector sees: candidate errors divided by each axis' healthy noise
        scale σ_a(x) (:mod:`models.noise`) when the model has one, else unchanged."""
        cands = self.candidate_errors(X, tau)
        if not any(a.noise for a in self.axes):
            return cands
        Xn = self.normalise(np.asarray(X, dtype=float))
        out = []
        for a, c in zip(self.axes, cands):
            if a.noise:
                sigma = a.noise_scale.scale(NoiseScale.state(Xn, a.axis, self.n_axes))
                c = c / sigma[:, None]
            out.append(c)
        return out

    def residuals(self, X: np.ndarray, tau: np.ndarray) -> np.ndarray:
        """e of eq. (5) for every modelled axis: (n, n_model_axes), NaN out of domain."""
        cands = self.candidate_errors(X, tau)
        return np.stack([min_candidate(c) for c in cands], axis=1)
