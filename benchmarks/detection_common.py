"""Pieces of the detection benchmark that are not part of the pwmp package.

:class:`RegressorPeer` is the explicit per-axis regressor a user might pick instead of
the implicit piece-wise model: ``τ̂_a = f_a(x)`` (scikit-learn
HistGradientBoostingRegressor on the same features x = (q, q̇, q̈)), wrapped to expose
``candidate_errors`` with one candidate ``|τ_a − τ̂_a| / y_scale_a`` so that the same
metric, η and detector score it.
"""

from __future__ import annotations

import math

import numpy as np

from pwmp.models.sim.oracle import OracleAxis


class RegressorPeer:
    """Per-axis explicit regressor τ̂_a(x) with the PwmpModel interface (one candidate).

    Parameters
    ----------
    features : FeatureSpec
        Shared with the fitted model (same stencil, same rows).
    y_scale : sequence of float
        The fitted model's per-axis torque scale (same units for M and η).
    """

    def __init__(self, features, y_scale, model_id: str = "hgb"):
        self.features = features
        self.axes = [OracleAxis(axis=k + 1, y_scale=float(s), n_models=1)
                     for k, s in enumerate(y_scale)]
        self.model_id = model_id
        self.metadata: dict = {"kind": "HistGradientBoostingRegressor per axis"}
        self.regressors_: list = []
        self._memo = (None, None)

    @property
    def n_axes(self) -> int:
        return self.features.n_axes

    def axis(self, number: int):
        return self.axes[number - 1]

    def fit(self, rec, *, max_rows: int = 60000, max_iter: int = 300, seed: int = 0):
        from sklearn.ensemble import HistGradientBoostingRegressor
        from threadpoolctl import threadpool_limits

        X, valid = self.features.transform(rec)
        X, tau = X[valid], rec.tau[valid]
        rng = np.random.default_rng(seed)
        idx = (rng.choice(X.shape[0], max_rows, replace=False)
               if X.shape[0] > max_rows else np.arange(X.shape[0]))
        self.regressors_ = []
        for a in self.axes:
            reg = HistGradientBoostingRegressor(max_iter=max_iter, learning_rate=0.1,
                                                max_leaf_nodes=31, early_stopping=True,
                                                validation_fraction=0.1,
                                                random_state=seed)
            # one OpenMP thread: on a shared, loaded machine the spin-waiting threads
            # make small predictions orders of magnitude slower
            with threadpool_limits(limits=1):
                reg.fit(X[idx], tau[idx, a.axis - 1] / a.y_scale)
            self.regressors_.append(reg)
        self.metadata.update(n_train=int(idx.size), max_iter=max_iter,
                             n_iter=[int(r.n_iter_) for r in self.regressors_])
        return self

    def candidate_errors(self, X, tau):
        X = np.asarray(X, dtype=float)
        tau = np.asarray(tau, dtype=float)
        from threadpoolctl import threadpool_limits

        ok = np.isfinite(X).all(axis=1)
        memo_X, pred = self._memo
        if memo_X is None or memo_X.shape != X.shape or not np.array_equal(memo_X, X):
            Xs = np.where(ok[:, None], X, 0.0)
            with threadpool_limits(limits=1):
                pred = [reg.predict(Xs) for reg in self.regressors_]
            self._memo = (X.copy(), pred)
        out = []
        for a, p in zip(self.axes, pred):
            err = np.abs(tau[:, a.axis - 1] / a.y_scale - p)[:, None]
            err[~ok] = np.nan
            out.append(err)
        return out

    def detection_errors(self, X, tau):
        """The peer has no noise scale: the detector sees its plain errors."""
        return self.candidate_errors(X, tau)


def median(values) -> float:
    v = [x for x in values if x is not None and np.isfinite(x)]
    return float(np.median(v)) if v else math.nan


def pct(x: float) -> str:
    return "-" if not np.isfinite(x) else f"{100 * x:.0f}"


def sec(x: float) -> str:
    return "-" if not np.isfinite(x) else f"{x:.2f}"
