"""Cross-fitted calibration data: every healthy trajectory's residual out of fold.

η of eq. (2) must come from residuals of healthy data the polynomials were not fitted
on (in-sample residuals are smaller than those the detector will see). One held-out
share of the trajectories leaves few windows of M, so η follows the few moves they hold.
Cross-fitting uses every trajectory: the trajectories are dealt into K folds
(interleaved: trajectory i goes to fold i mod K, so a recording whose conditions drift
calibrates on all of them), a model is fitted on K − 1 folds and gives the residuals
(candidate errors of eq. 5) of the fold left out; the model that is kept is fitted on
all trajectories. The out-of-fold candidate errors, in the kept model's torque units,
then go to :func:`pwmp.models.core.calibration.calibrate_model` (``candidates=``).

Rows outside a fold model's training domain have no candidate (NaN): the calibration
leaves them out of M and counts them. Cost: K extra fits on (K − 1)/K of the data.
"""

from __future__ import annotations

import time
from dataclasses import replace
from collections.abc import Callable

import numpy as np

from pwmp.models.core.records import CalibrationConfig

__all__ = ["fold_of", "n_folds", "out_of_fold"]


def n_folds(cfg, n_trajectories: int) -> int:
    """K of a fit configuration's calibration (``folds``), at most one fold per
    trajectory; 0 (no cross-fitting: the single holdout of ``FitConfig``) when the
    configuration asks for fewer than 2 folds or the data hold fewer than 2 trajectories."""
    k = int(CalibrationConfig.from_dict(cfg.calibration).folds)
    k = min(k, int(n_trajectories))
    return k if k >= 2 else 0


def fold_of(ids: np.ndarray, k: int) -> np.ndarray:
    """Fold of each trajectory id (in file order): ``i mod k``."""
    return np.arange(np.asarray(ids).size) % int(k)


def out_of_fold(model, rec, X: np.ndarray, tau: np.ndarray, traj: np.ndarray, cfg,
                k: int, fit: Callable) -> list[np.ndarray]:
    """Out-of-fold candidate errors of every row, one ``(n, w)`` array per axis of
    ``model``.

    Parameters
    ----------
    model : PwmpModel
        The model fitted on all of ``rec``; its axes' ``y_scale`` give the units.
    rec : Recording
        The healthy recording ``model`` was fitted on.
    X, tau, traj : ndarray
        ``model``'s feature rows of ``rec`` (``training_matrix``), torques and trajectory
        ids; the result is row-aligned with them.
    cfg : FitConfig
        The fit configuration; each fold model is fitted with it, on ``model``'s
        derivative stencil (its half width).
    k : int
        Number of folds (:func:`n_folds`).
    fit : callable
        ``fit(recording, cfg) -> PwmpModel`` without calibration
        (:func:`pwmp.models.fit.fitting.fit_model`).

    Returns
    -------
    list of ndarray
        Per axis, ``|τ_a/y_scale_a − P_κ(x)|`` of the fold model that did not see the
        row's trajectory, rescaled to ``model``'s ``y_scale``; NaN where that model has
        no candidate (out of its domain) and in the padding columns of folds with fewer
        polynomials (``w`` is the largest n_m of the folds, at least 1).
    """
    ids = rec.trajectory_ids()
    fold = fold_of(ids, k)
    parts = []
    t0 = time.perf_counter()
    # the fold models are evaluated on ``model``'s features X: they must be fitted on the
    # same stencil, not on one the derivative rule would choose from their own rows
    cfg = replace(cfg, half_width=model.features.half_width)
    for f in range(k):
        held = ids[fold == f]
        fm = fit(rec.select_trajectories(ids[fold != f]), cfg)
        rows = np.isin(traj, held)
        cand = fm.candidate_errors(X[rows], tau[rows])
        scale = [b.y_scale / a.y_scale for a, b in zip(model.axes, fm.axes)]
        parts.append((rows, [c * s for c, s in zip(cand, scale)],
                      [b.n_models for b in fm.axes]))
    width = [max(1, max(p[1][i].shape[1] for p in parts)) for i in range(len(model.axes))]
    out = [np.full((X.shape[0], w), np.nan) for w in width]
    for rows, cands, _ in parts:
        for o, c in zip(out, cands):
            o[np.ix_(rows, np.arange(c.shape[1]))] = c
    model.metadata["calibration_data"] = {
        "n_trajectories": int(ids.size), "n_samples": int(X.shape[0]), "folds": int(k),
        "fold_n_m": [p[2] for p in parts],
        "fold_fit_seconds": time.perf_counter() - t0,
        "note": f"out-of-fold residuals of every trajectory ({k} folds by trajectory)"}
    return out
