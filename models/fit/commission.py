"""Commissioning: η re-set on a healthy run of the robot where it works, no refit.

A fit calibrates η (eq. 2) on the few trajectories it holds out of the polynomial fit:
a minute of data, where the robot will run for shifts. A commissioning run (an hour
or a shift of healthy production, recorded where the robot works) shows M on the
motions, payloads and warm-up the robot really has. :func:`commission` re-sets each
axis' η on it by the rule of the model (or another), after reporting the alarms the
fit's η would have raised on it: the first thing to know before trusting the alarms.
The polynomials, σ(x), the domain and the warm-up stay as fitted
(:func:`pwmp.models.core.calibration.recalibrate_eta`).
"""

from __future__ import annotations

import math

import numpy as np

from pwmp.models.core.calibration import (CalibrationConfig, axis_eta, longest_window,
                                           recalibrate_eta)
from pwmp.models.core.errors import PwmpError
from pwmp.models.core.model import PwmpModel
from pwmp.models.core.pipeline import detect_recording, robot_axes
from pwmp.models.core.recording import Recording, sample_period_mismatch
from pwmp.models.fit.fitting import recording_digest, training_matrix
from pwmp.models.io.timeline import DT_TOLERANCE

__all__ = ["commission"]


def _alarms(model: PwmpModel, rec: Recording) -> list[int]:
    """Alarm intervals per axis of ``model`` over ``rec`` (the detector's own path)."""
    report, *_ = detect_recording(model, rec)
    out = [0] * model.n_axes
    for iv in report["alarms"]:
        out[iv["axis"] - 1] += 1
    return out


def commission(model: PwmpModel, rec: Recording,
               cfg: CalibrationConfig | None = None, *, noise: bool = False) -> dict:
    """Re-set η of every monitored axis of ``model`` (in place) on the healthy
    recording ``rec``, by ``cfg`` (None: each axis' own rule); ``noise``: σ(x) learned
    again too, on the first half of the run (:func:`recalibrate_eta`). Returns the record also
    stored as ``model.metadata["commissioning"]``: the recording (source, digest, rows,
    trajectories, seconds), η before and after per axis of the robot, the alarm
    intervals the detector raises on ``rec`` at each, the axes whose η was kept (with why), and the
    fewest complete metric windows the run holds for an axis (``min_windows``, per
    trajectory as :func:`~pwmp.models.core.calibration.noise_split` counts them)."""
    if rec.n_axes != model.n_axes:
        raise PwmpError(f"recording has {rec.n_axes} axes, model expects {model.n_axes}")
    why = sample_period_mismatch(rec, model.features.dt, DT_TOLERANCE)
    if why:
        raise PwmpError(f"recording {why} (resample=model.features.dt in Python)")
    X, tau, traj = training_matrix(rec, model.features)
    if X.shape[0] == 0:
        raise PwmpError(f"{rec.source}: no row with complete features (trajectories "
                        f"shorter than the derivative stencil of "
                        f"{model.features.width} samples)")
    before = _etas(model)
    alarms_before = _alarms(model, rec)
    kept = recalibrate_eta(model, X, tau, traj, cfg, noise=noise)
    record = {
        "source": rec.source, "digest": recording_digest(rec),
        "n_samples": int(X.shape[0]), "n_trajectories": int(np.unique(traj).size),
        "seconds": float(X.shape[0] * model.features.dt),
        "eta_before": before, "eta_after": _etas(model),
        "alarms_before": alarms_before, "alarms_after": _alarms(model, rec),
        "kept": {str(a): why for a, why in kept.items()},
        "min_windows": _windows(traj, model), "noise_scale": bool(noise),
    }
    model.metadata["commissioning"] = record
    return record


def _windows(traj: np.ndarray, model: PwmpModel) -> int:
    """Complete windows of the longest metric window of the model in the runs of
    ``traj`` (0 without a calibrated axis)."""
    w = longest_window(model)
    if not w:
        return 0
    _, counts = np.unique(traj, return_counts=True)
    return int((counts // w).sum())


def _etas(model: PwmpModel) -> list:
    """η per axis of the robot (1 … n_axes, as the alarm counts), None for an axis not
    monitored or left out of the model (a fit of ``--axes``): msgpack- and JSON-safe."""
    etas = [math.nan if a is None else axis_eta(a) for a in robot_axes(model)]
    return [float(v) if math.isfinite(v) else None for v in etas]
