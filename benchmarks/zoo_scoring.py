"""Scoring pieces of the zoo benchmark (not part of the pwmp package).

Every model is seen trajectory by trajectory through :func:`per_trajectory`, which
gives the :class:`pwmp.models.fit.autotune.Trajectory` of a fitted model, a peer, or the
oracle of that trajectory (exact dynamics, min over the hidden contexts present in it).
Then the same code scores every model: calibration (``calibrate_axis``), alarm onsets
on healthy data, fault episodes (``autotune.run_episode``) and the chattering count.
"""

from __future__ import annotations

import math
import multiprocessing as mp
import resource
import time
from dataclasses import dataclass, replace

import numpy as np

from pwmp.models.core.calibration import (
    AxisCalibration,
    CalibrationConfig,
    calibrate_axis_or_error,
    metric_of,
)
from pwmp.models.core.detector import Detector
from pwmp.models.fit import autotune as at
from pwmp.models.sim.oracle import OracleModel


@dataclass
class Scored:
    """A model under test: its name, the object, and how to get one trajectory's view."""

    name: str
    model: object
    oracle_of: object = None  # (rec, k) -> OracleModel of trajectory k, for the oracle

    def view(self, rec, k, with_pred=True):
        m = self.oracle_of(rec, k) if self.oracle_of else self.model
        sub = rec.select_trajectories([k])
        return m, next(at.trajectories(m, sub, with_pred=with_pred), None)


def oracle_factory(bot, truths, features, y_scale):
    """(rec, k) -> the oracle of trajectory k of ``rec`` (``truths[rec.source]`` its
    truth: a faulty copy or a selection of trajectories keeps the source)."""
    def make(rec, k):
        return OracleModel(features, y_scale, robot=bot,
                           payloads=bot.contexts(truths[rec.source], k))
    return make


def calibrate(scored: Scored, rec, cfg: CalibrationConfig | None = None) -> list[dict]:
    """Per-axis calibration of a peer or the oracle on healthy ``rec`` (every trajectory)."""
    cfg = cfg or CalibrationConfig()
    parts, trajs = [], []
    for k in rec.trajectory_ids():
        _, tr = scored.view(rec, k, with_pred=False)
        if tr is None:
            continue
        parts.append(tr.cand)
        trajs.append(np.full(tr.rows.size, k))
    # an oracle has as many candidates as contexts in the trajectory: pad with +inf
    # (never the min) to stack trajectories with one and two contexts
    cands = []
    for a in range(len(parts[0])):
        width = max(p[a].shape[1] for p in parts)
        cands.append(np.vstack([np.pad(p[a], ((0, 0), (0, width - p[a].shape[1])),
                                       constant_values=np.inf) for p in parts]))
    traj = np.concatenate(trajs)
    return usable([calibrate_axis_or_error(c, traj, cfg) for c in cands])


def usable(cals: list[AxisCalibration]) -> list[AxisCalibration]:
    """Calibrations with an axis that could not be calibrated marked unmonitored."""
    return [c if c.calibrated or c.unmonitored is not None
            else AxisCalibration(unmonitored=c.error or "not calibrated") for c in cals]


def healthy_onsets(scored: Scored, cals, rec, params=None, only=None) -> dict:
    """Alarm onsets on ``rec`` (buffers reset per trajectory): counts per axis, rows
    scored and the onset events (times on each trajectory's own timeline for a single
    trajectory ``only=[k]``)."""
    det = Detector(len(cals), [metric_of(c) for c in cals],
                   at.etas(cals), params)
    onsets = np.zeros(len(cals), dtype=int)
    rows, clock = 0, 0.0
    events = []
    for k in (rec.trajectory_ids() if only is None else only):
        _, tr = scored.view(rec, k, with_pred=False)
        if tr is None:
            continue
        rows += tr.rows.size
        det.reset_buffers()
        # one timeline: each trajectory after the last (a sub-recording restarts at 0)
        t = tr.t + clock
        clock = float(t[-1]) + 1.0
        for ev in det.update(t, tr.cand).events:
            if getattr(ev, "kind", None) == "active":
                onsets[ev.axis - 1] += 1
                events.append(ev)
    return {"onsets": onsets, "rows": rows, "events": events}


def count_onsets(scored: Scored, cals, rec, k, axis, tau_f, tr_rows, t0, t1,
                 params=None) -> int:
    """Onsets of the faulty axis within ``[t0, t1]`` s of trajectory ``k`` (chattering):
    the detector runs over the whole trajectory with ``tau_f``, the τ of ``axis`` on its
    rows ``tr_rows`` (positions inside the trajectory, as ``Trajectory.rows``)."""
    rows = np.flatnonzero(rec.trajectory == k)[tr_rows]
    tau = rec.tau.copy()
    tau[rows, axis - 1] = tau_f
    faulty = replace(rec, tau=tau)
    events = healthy_onsets(scored, cals, faulty, params, only=[k])["events"]
    return sum(1 for ev in events if ev.axis == axis and t0 <= ev.t <= t1)


def _child(conn, fn, args):
    t0 = time.perf_counter()
    try:
        out = fn(*args)
        err = None
    except Exception as exc:  # reported to the parent, which prints it
        out, err = None, f"{type(exc).__name__}: {exc}"
    wall = time.perf_counter() - t0
    rss = max(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss,
              resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss)
    conn.send((out, err, wall, rss * 1024))
    conn.close()


def measured(fn, *args):
    """``fn(*args)`` in a forked child: (result, error, wall s, peak RSS bytes)."""
    ctx = mp.get_context("fork")
    a, b = ctx.Pipe(duplex=False)
    p = ctx.Process(target=_child, args=(b, fn, args))
    p.start()
    b.close()
    try:
        res = a.recv()
    except EOFError:
        res = (None, f"fit process died (exit {p.exitcode})", math.nan, math.nan)
    p.join()
    return res
