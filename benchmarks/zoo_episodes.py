"""Per-model scores of the zoo benchmark (not part of the pwmp package): a fit measured
in a forked child, held-out precision (M95 of eq. 22, sensitivity) and the fault
episodes of eqs. (30)-(32) with their summary (detection, delay, localisation,
chattering; *detectable* = the oracle detects the episode)."""

from __future__ import annotations

import math
import time
from collections import defaultdict

import numpy as np
from _common import log
from detection_common import median
from pwmp.models.core.calibration import calibrate_model
from pwmp.models.core.modelfile import dumps, loads
from pwmp.models.fit import autotune as at
from pwmp.models.fit.evaluate import axis_scores, evaluate
from pwmp.models.fit.fitting import FitConfig, fit_model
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
            "n_coeffs": int(sum(a.n_coeffs for a in model.axes))}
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


def episodes(models, cals, ep_rec, grid, excitation):
    """(model, kind, size, axis, traj) -> (excited, detected, delay, localised ok,
    onsets in the window or None)."""
    dirs = at.fault_directions(ep_rec, list(grid))
    qd = velocity(ep_rec)
    starts = {k: int(np.flatnonzero(ep_rec.trajectory == k)[0])
              for k in ep_rec.trajectory_ids()}
    out = {}
    for s in models:
        t0 = time.perf_counter()
        c = cals[s.name]
        for k in ep_rec.trajectory_ids():
            m, tr = s.view(ep_rec, k)
            if tr is None:
                continue
            L = tr.rows.size
            a0, a1 = L // 3, 2 * L // 3
            allowance = round(ALLOWANCE_S / m.features.dt)
            Mh, indh = at.healthy_metric(c, tr)
            g = starts[k] + tr.rows
            for axis in range(1, m.n_axes + 1):
                for kind, szs in grid.items():
                    exc = excitation(kind, axis, tr.tau[a0:a1, axis - 1],
                                     qd[g[a0:a1], axis - 1])
                    for size in szs:
                        key = (s.name, kind, size, axis, int(k))
                        if not exc or not c[axis - 1].calibrated:
                            out[key] = (exc, None if exc else False, math.nan, None, None)
                            continue
                        tau_f = tr.tau[:, axis - 1] + size * dirs[(kind, axis)][g]
                        r = at.run_episode(m, c, Mh, indh, tr, axis, tau_f, a0, a1,
                                           allowance, chunk=125)
                        ons = (count_onsets(s, c, ep_rec, k, axis, tau_f, tr.rows,
                                            tr.t[a0], tr.t[a1 - 1])
                               if PAPER.get(kind) == size else None)
                        out[key] = (True, r.detected, r.delay,
                                    None if r.localised is None else r.localised == axis,
                                    ons)
        log(f"  episodes {s.name}: {time.perf_counter() - t0:.1f} s")
    return out


def summarise_episodes(ep, names, oracle="oracle"):
    """(model, kind, size) -> excited, detected, detectable, rate, rel. rate, delay,
    localisation, chattering; ``detected`` None (unmonitored) counts as missed."""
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
            "onsets_per_episode": (float(np.mean([v[4] for v in det if v[4] is not None]))
                                   if any(v[4] is not None for v in det) else math.nan)}
    return out


