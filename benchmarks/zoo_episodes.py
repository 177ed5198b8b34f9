"""Per-model scores of the zoo benchmark (not part of the pwmp package): a fit measured
in a forked child, held-out precision (M95 of eq. 22, sensitivity) and the fault
episodes of eqs. (30)-(32) with their summary (detection, delay, localisation,
chattering; *detectable* = the oracle detects the episode)."""

from __future__ import annotations

import math
import time
from collections import defaultdict
from dataclasses import replace

import numpy as np
from _common import log
from detection_common import median
from pwmp.models.core.calibration import calibrate_model
from pwmp.models.core.modelfile import dumps, loads
from pwmp.models.fit import autotune as at
from pwmp.models.fit.evaluate import axis_scores, evaluate
from pwmp.models.fit.fitting import FitConfig, fit_model
from pwmp.models.fit.warmup import warmup_summary
from pwmp.models.fit.fitting import calibration_split as fitting_split
from pwmp.models.sim.faults import velocity
from zoo_scoring import Scored, count_onsets, measured

#: the fault grid: λ_r of eq. (30) 2-10 %, the paper's λ_f (31) and λ_b (32)
FULL_GRID = {"relative": (0.02, 0.03, 0.05, 0.10), "friction": (0.10,), "bias": (0.12,)}
PAPER = dict(at.PAPER_FAULTS)
ALLOWANCE_S = 2.0


def calibration_split(ids, cfg=None):
    """(polynomial-fit ids, calibration ids) as ``fit_model`` splits them
    (:func:`pwmp.models.fit.fitting.calibration_split`); without a holdout, the fit ids
    for both (the peer and the oracles are calibrated on the same rows)."""
    fit_ids, cal = fitting_split(ids, (cfg or FitConfig()).calibration_holdout)
    return fit_ids, (fit_ids if cal is None else cal)


def _fit(rec, cfg):
    return dumps(fit_model(rec, cfg, calibrate=calibrate_model))[0]


def fit_measured(rec, cfg, label):
    data, err, wall, rss = measured(_fit, rec, cfg)
    if err:
        log(f"  {label}: fit failed: {err}")
        return None, {"error": err, "fit_wall_s": wall, "peak_rss_gb": rss / 2**30}
    model = loads(data)
    info = {"fit_wall_s": wall, "peak_rss_gb": rss / 2**30,
            "n_m": [a.n_models for a in model.axes],
            "n_coeffs": int(sum(a.n_coeffs for a in model.axes)),
            **({} if "warmup" not in model.metadata
               else {"warmup": warmup_summary(model.metadata)})}
    log(f"  {label}: n_m {info['n_m']}, {info['n_coeffs']} coeffs, {wall:.1f} s, "
        f"{info['peak_rss_gb']:.2f} GB")
    return model, info


def precision(scored: Scored, rec):
    """Per axis M95 (eq. 22) and sensitivity (10 % relative error) on healthy ``rec``."""
    if scored.oracle_of is None:
        ev = evaluate(scored.model, rec, baselines=False)["axes"]  # a peer/oracle too
        return ([ev[str(k)]["percentiles"]["95"] for k in sorted(map(int, ev))],
                [ev[str(k)]["sensitivity"] for k in sorted(map(int, ev))])
    es, efs, ys = [], [], []
    for k in rec.trajectory_ids():
        m, tr = scored.view(rec, k, with_pred=False)
        es.append(m.residuals(tr.X, tr.tau))
        efs.append(m.residuals(tr.X, tr.tau * 1.1))
        ys.append(tr.tau / np.array([a.y_scale for a in m.axes]))
    e, ef, y = (np.vstack(v) for v in (es, efs, ys))
    m95 = [axis_scores(e[:, a], y[:, a], 1)["percentiles"]["95"] for a in range(y.shape[1])]
    sens = [float(np.mean(ef[:, a]) / np.mean(e[:, a])) if np.mean(e[:, a]) > 0
            else math.inf for a in range(y.shape[1])]
    return m95, sens


def zero_m95(model, rec):
    from pwmp.models.fit.evaluate import model_inputs

    _, tau, _ = model_inputs(model, rec)
    y = tau / np.array([a.y_scale for a in model.axes])
    return [axis_scores(np.abs(y[:, a]), y[:, a], 1)["percentiles"]["95"]
            for a in range(y.shape[1])]


def faulty_tau(tau_axis, direction, size, start, stop):
    """τ of the faulty axis: the healthy ``tau_axis`` with ``size`` times the unit fault
    ``direction`` (:func:`pwmp.models.fit.autotune.fault_directions`, every row) added on
    rows ``[start, stop)`` only; before and after the fault the axis is healthy (as in
    ``autotune`` and the detection benchmark)."""
    tau_f = np.array(tau_axis, dtype=float, copy=True)
    tau_f[start:stop] += size * np.asarray(direction)[start:stop]
    return tau_f


def episodes(models, cals, ep_rec, grid, excitation, params=None):
    """(model, kind, size, axis, traj) -> (excited, detected, delay, localised ok,
    onsets in the window or None, window s).

    One episode per trajectory, axis, kind and size, the fault over the middle third of
    the trajectory (rows ``[L/3, 2L/3)``), healthy before and after; a model that tracks
    the warm-up starts each trajectory with the estimate the shift's earlier healthy
    trajectories left. Detected: an onset
    of the faulty axis in the window ``[fault start, fault end + ALLOWANCE_S)`` (an
    alarm already active at fault start is not one); the onsets are counted in the same
    window. ``params``: the :class:`~pwmp.models.core.alarms.AlarmParams` of every
    detector (default ``AlarmParams()``)."""
    dirs = at.fault_directions(ep_rec, list(grid))
    qd = velocity(ep_rec)
    starts = {k: int(np.flatnonzero(ep_rec.trajectory == k)[0])
              for k in ep_rec.trajectory_ids()}
    out = {}
    for s in models:
        t0 = time.perf_counter()
        c = cals[s.name]
        # a warm-up estimate carried over the shift's trajectories, as the agent's
        warm = ({} if getattr(s.model, "warmup", None) is None else
                {tr.traj_id: tr.warm for tr in at.trajectories(s.model, ep_rec,
                                                               with_pred=False)})
        for k in ep_rec.trajectory_ids():
            m, tr = s.view(ep_rec, k)
            if tr is None:
                continue
            if int(k) in warm:
                tr = replace(tr, warm=warm[int(k)])
                tr = replace(tr, cand=at.seen_errors(m, tr, tr.tau))
            L = tr.rows.size
            a0, a1 = L // 3, 2 * L // 3
            allowance = round(ALLOWANCE_S / m.features.dt)
            end = min(L, a1 + allowance)
            window_s = float(tr.t[end - 1] - tr.t[a0]) + m.features.dt
            Mh, indh = at.healthy_metric(c, tr)
            g = starts[k] + tr.rows
            for axis in range(1, m.n_axes + 1):
                for kind, szs in grid.items():
                    exc = excitation(kind, axis, tr.tau[a0:a1, axis - 1],
                                     qd[g[a0:a1], axis - 1])
                    for size in szs:
                        key = (s.name, kind, size, axis, int(k))
                        if not exc or not c[axis - 1].calibrated:
                            out[key] = (exc, None if exc else False, math.nan, None, None,
                                        window_s)
                            continue
                        tau_f = faulty_tau(tr.tau[:, axis - 1], dirs[(kind, axis)][g],
                                           size, a0, a1)
                        r = at.run_episode(m, c, Mh, indh, tr, axis, tau_f, a0, a1,
                                           allowance, params=params, chunk=125)
                        ons = (count_onsets(s, c, ep_rec, k, axis, tau_f, tr.rows,
                                            tr.t[a0], tr.t[end - 1], params)
                               if PAPER.get(kind) == size else None)
                        out[key] = (True, r.detected, r.delay,
                                    None if r.localised is None else r.localised == axis,
                                    ons, window_s)
        log(f"  episodes {s.name}: {time.perf_counter() - t0:.1f} s")
    return out


def chattering(excited) -> dict:
    """Onsets of the faulty axis in the episode window (the entries of
    :func:`episodes` with counted onsets): mean per detected episode, the share of
    detected episodes with exactly one, the most, and per minute of window over every
    excited episode (NaN without counted onsets)."""
    counted = [v for v in excited if v[4] is not None]
    det = [v[4] for v in counted if v[1]]
    minutes = sum(v[5] for v in counted) / 60.0
    return {"onsets_per_episode": float(np.mean(det)) if det else math.nan,
            "one_onset_share": float(np.mean([n == 1 for n in det])) if det else math.nan,
            "onsets_max": int(max(det, default=0)),
            "onsets_per_minute": (sum(v[4] for v in counted) / minutes if minutes
                                  else math.nan)}


def summarise_episodes(ep, names, oracle="oracle"):
    """(model, kind, size) -> excited, detected, detectable, rate, rel. rate, delay,
    localisation, chattering (:func:`chattering`); ``detected`` None (unmonitored)
    counts as missed."""
    g = defaultdict(list)
    for (n, kind, size, axis, k), v in ep.items():
        g[(n, kind, size)].append(((axis, k), v))
    out = {}
    for (n, kind, size), items in g.items():
        o = {key: v for key, v in (g.get((oracle, kind, size)) or [])}
        exc = [(key, v) for key, v in items if v[0]]
        det = [v for _, v in exc if v[1]]
        dtb = [(key, v) for key, v in exc if key in o and o[key][1]]
        out[(n, kind, size)] = {
            "excited": len(exc), "detected": len(det),
            "rate": len(det) / len(exc) if exc else math.nan,
            "detectable": len(dtb) if o else None,
            "rel_rate": (sum(1 for _, v in dtb if v[1]) / len(dtb)) if dtb else math.nan,
            "median_delay": median([v[2] for v in det]),
            "loc_ok": sum(1 for v in det if v[3]), "loc_n": sum(1 for v in det
                                                               if v[3] is not None),
            **chattering([v for _, v in exc])}
    return out


