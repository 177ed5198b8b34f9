"""One robot's online path: streaming features → candidate errors → detector.

The same three pieces as the offline ``pwmp detect`` (:func:`detect_recording`): the
feature stencil of :mod:`pwmp.models.core.features`, the model's candidate errors (eq. 5) and the
detector of :mod:`pwmp.models.core.detector`. numpy only.
"""

from __future__ import annotations

import math

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, Protocol, runtime_checkable

import numpy as np

from pwmp.models.core.detector import AlarmParams, Detector, alarm_intervals
from pwmp.models.core.calibration import axis_eta, axis_metric, monitored
from pwmp.models.core.domain import not_monitored_report
from pwmp.models.core.errors import PwmpError
from pwmp.models.core.features import StreamingFeatures
from pwmp.models.core.model import PwmpModel
from pwmp.models.core.recording import trajectory_slices
from pwmp.models.core.warmup import estimate_keywords, new_estimate


@dataclass
class PipelineOutput:
    """Rows completed by one update (delayed by the stencil lag)."""

    t: np.ndarray
    M: np.ndarray
    ratio: np.ndarray
    in_domain: np.ndarray
    eta: np.ndarray
    events: list


@runtime_checkable
class Pipeline(Protocol):
    """What the agent's worker (:mod:`pwmp.agent.worker`) calls on one robot's
    pipeline; :class:`RobotPipeline` is the real one, test fixtures stand in for it.

    ``update`` returns rows like :class:`PipelineOutput` (``t``, ``M``, ``ratio``,
    ``eta``, ``in_domain`` — None when the pipeline has no domain — and ``events``:
    objects with ``to_dict()`` whose ``"type"`` is ``"alarm"`` (with ``axis``) or
    ``"localisation"``); ``states`` holds one alarm state per axis (a dataclass such
    as :class:`pwmp.models.core.alarms.AxisAlarmState`, or an object with
    ``to_dict()``); ``unmonitored_axes`` the axes (from 1) never alarmed.
    """

    @property
    def n_axes(self) -> int: ...

    @property
    def model_id(self) -> str: ...

    @property
    def states(self) -> Sequence[Any]: ...

    @property
    def unmonitored_axes(self) -> Sequence[int]: ...

    def update(self, t, q, tau, qd=None) -> Any: ...

    def reset(self) -> None: ...


@runtime_checkable
class AlarmCommands(Protocol):
    """A :class:`Pipeline` whose alarms take operator commands (``agent/ack``,
    ``agent/reset``): :meth:`Detector.ack` and :meth:`Detector.reset` of axis (from
    1) at time ``t``, returning the events they caused."""

    def ack(self, axis: int, t: float) -> list: ...

    def reset_alarm(self, axis: int, t: float) -> list: ...


def robot_axes(model: PwmpModel) -> list:
    """Per axis of the robot (1 … n_axes), its :class:`AxisModel` or None: a fit of
    ``--axes`` leaves the other axes out of the model, and the detector keeps them
    unmonitored. A model whose axes are not distinct axes of the robot in order fails
    in one line."""
    numbers = [a.axis for a in model.axes]
    if numbers != sorted(set(numbers)) or not set(numbers) <= set(
            range(1, model.n_axes + 1)):
        raise PwmpError(f"model axes {numbers} are not distinct axes 1..{model.n_axes} "
                        "of the robot in order")
    by = {a.axis: a for a in model.axes}
    return [by.get(i) for i in range(1, model.n_axes + 1)]


def robot_candidates(axes: list, cands: list) -> list:
    """``model.detection_errors`` (one array per model axis) as the detector takes them:
    one per robot axis of ``axes`` (:func:`robot_axes`), (k, 0) for an axis the model
    leaves out; ``cands`` itself when the model holds every axis."""
    if len(cands) == len(axes):
        return cands
    k = cands[0].shape[0] if cands else 0
    it = iter(cands)
    return [np.empty((k, 0)) if a is None else next(it) for a in axes]


def build_detector(model: PwmpModel, params: AlarmParams | None = None) -> Detector:
    """Detector with the model's calibrated metric and η on every axis that has a
    polynomial; an axis without (n_m = 0) or left out of the model (``--axes``) is left
    unmonitored (no metric, η NaN)."""
    axes = robot_axes(model)
    if not any(monitored(a) for a in model.axes):
        raise PwmpError(f"model {model.model_id}: no axis has a polynomial (n_m = 0 on "
                        "every axis): nothing to watch; refit with a larger th")
    missing = [a for a in model.axes if monitored(a) and not a.calibration.calibrated]
    if missing:
        why = "; ".join(f"axis {a.axis}: {a.calibration.error or 'not calibrated'}"
                        for a in missing)
        raise PwmpError(f"model {model.model_id} has no η calibration ({why}); "
                        "refit with `pwmp fit`")
    return Detector(model.n_axes,
                    [None if a is None else axis_metric(a) for a in axes],
                    [math.nan if a is None else axis_eta(a) for a in axes],
                    params or AlarmParams(), model_id=model.model_id)


class RobotPipeline:
    """Streaming residuals and alarms of one robot, one sample or batch at a time.

    A model that tracks the drives' warm-up keeps its estimate here
    (:mod:`pwmp.models.core.warmup`): it starts at the model's load and survives
    :meth:`reset` and :meth:`new_epoch` (a gap does not cool the drives)."""

    def __init__(self, model: PwmpModel, alarm_params: AlarmParams | None = None):
        self.model = model
        self.detector = build_detector(model, alarm_params)
        self._axes = robot_axes(model)
        self.uses_qd = bool(model.metadata.get("training", {}).get("uses_qd", False))
        self.features = StreamingFeatures(model.features, has_qd=self.uses_qd)
        self.warmup = new_estimate(model)

    @property
    def n_axes(self) -> int:
        return self.model.n_axes

    @property
    def model_id(self) -> str:
        return self.model.model_id

    @property
    def states(self):
        return self.detector.states

    @property
    def unmonitored_axes(self) -> list[int]:
        """Axes (from 1) without polynomial: never alarmed, out of the ranking."""
        return self.detector.unmonitored_axes

    @property
    def not_monitored_axes(self) -> list[int]:
        """Axes (from 1) out of their training domain now: :mod:`pwmp.models.core.domain`."""
        return self.detector.not_monitored_axes

    @property
    def n_not_monitored(self) -> np.ndarray:
        """Samples per axis spent not monitored since the model was loaded."""
        return self.detector.n_not_monitored

    def reset(self) -> None:
        """Forget derivative and metric buffers (after a gap in the data)."""
        self.features.reset()
        self.detector.reset_buffers()

    def new_epoch(self) -> None:
        """The input's time starts over (a restarted stream): :meth:`reset` and
        :meth:`Detector.new_epoch`."""
        self.features.reset()
        self.detector.new_epoch()

    def ack(self, axis: int, t: float) -> list:
        """Operator acknowledgement of axis (1-based): :meth:`Detector.ack`."""
        return self.detector.ack(axis, t)

    def reset_alarm(self, axis: int, t: float) -> list:
        """Operator reset of a latched, acknowledged, returned alarm:
        :meth:`Detector.reset`."""
        return self.detector.reset(axis, t)

    def warmup_snapshot(self) -> dict | None:
        """The warm-up estimate as a plain map (None without one):
        :meth:`pwmp.models.core.warmup.WarmupTracker.snapshot`."""
        if self.warmup is None:
            return None
        return self.model.warmup.snapshot(self.warmup)

    def resume_warmup(self, snap: dict, age_s: float = 0.0) -> float:
        """Continue from a :meth:`warmup_snapshot` taken ``age_s`` s ago (another
        process, or the model before a reload); returns the estimate ŝ now. Raises
        PwmpError (the estimate unchanged) when this model tracks none or another one
        (:meth:`~pwmp.models.core.warmup.WarmupTracker.resume`)."""
        if self.warmup is None:
            raise PwmpError("this model tracks no warm-up")
        self.warmup = self.model.warmup.resume(snap, self.model.features.dt, age_s)
        return self.warmup.value

    def update(self, t, q, tau, qd=None) -> PipelineOutput:
        if self.uses_qd and qd is None:
            raise PwmpError("this model was trained with measured qd: send qd")
        t_c, x_c, tau_c = self.features.update(t, q, tau, qd if self.uses_qd else None)
        cand = robot_candidates(self._axes, self.model.detection_errors(
            x_c, tau_c, **estimate_keywords(self.warmup)))
        out = self.detector.update(t_c, cand)
        return PipelineOutput(t=out.t, M=out.M, ratio=out.ratio, in_domain=out.in_domain,
                              eta=self.detector.eta, events=list(out.events))


def detect_recording(model: PwmpModel, rec, alarm_params: AlarmParams | None = None):
    """Offline detection over a recording (the batch twin of :class:`RobotPipeline`).

    The timeline is the concatenated one, t = row · dt, so that a replay of the file
    through the agent gives the same times. Buffers reset at each trajectory start; a
    warm-up estimate runs over every row in order, as the agent's.
    Returns ``(report, M, ratio, rows)`` where ``report`` is the JSON of ``pwmp detect``;
    its ``unmonitored`` lists the axes without polynomial (M and ρ NaN, no alarm,
    ``out_of_domain`` null), ``not_fitted`` those of them the model leaves out
    (a fit of ``--axes``).
    """
    if rec.n_axes != model.n_axes:
        raise PwmpError(f"recording has {rec.n_axes} axes, model expects {model.n_axes}")
    det = build_detector(model, alarm_params)
    X, valid = model.features.transform(rec)
    rows = np.flatnonzero(valid)
    dt = model.features.dt
    events, Ms, Rs = [], [], []
    axes = robot_axes(model)
    cand_all = robot_candidates(axes, model.detection_errors(
        X[valid], model.features.torque(rec)[valid],
        **estimate_keywords(new_estimate(model))))
    traj = rec.trajectory[valid]
    for s in trajectory_slices(traj):
        det.reset_buffers()
        out = det.update(rows[s] * dt, [c[s] for c in cand_all])
        events += out.events
        Ms.append(out.M)
        Rs.append(out.ratio)
    M = np.concatenate(Ms) if Ms else np.empty((0, model.n_axes))
    ratio = np.concatenate(Rs) if Rs else np.empty((0, model.n_axes))
    intervals = alarm_intervals(events, rec.n_samples, row_of_t=lambda t: int(round(t / dt)))
    unmonitored = det.unmonitored_axes
    ood = {str(i): None if i in unmonitored else int(det.n_out_of_domain[i - 1])
           for i in range(1, model.n_axes + 1)}
    report = {"rows": rec.n_samples, "model_id": model.model_id,
              "alarms": [{k: iv[k] for k in ("axis", "start", "end", "peak_ratio",
                                             "localised_axis", "several")}
                         for iv in intervals],
              "out_of_domain": ood, "unmonitored": unmonitored,
              "not_fitted": [i for i, a in enumerate(axes, 1) if a is None],
              **not_monitored_report(det, events, rows)}
    return report, M, ratio, rows
