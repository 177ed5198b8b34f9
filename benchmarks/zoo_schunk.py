"""The zoo benchmark's real case: the Schunk LWA 4P recording (not part of the package).

``run_schunk`` fits today's defaults, literal Algorithm 1 and the explicit-regressor
peer (``detection_common.RegressorPeer``) on the recording's first 20 trajectories and
scores all three on the remaining ones (no oracle: the true dynamics are unknown, so
every rate is absolute). ``noise_floor`` is the oracle-free bound: per axis, which a
10 % relative fault the torque sensor's noise floor allows to detect at all.
The recording is read in place (``../shared/data/schunk_lwa4p.csv.gz`` beside the
repository), never copied; absent, the part is skipped.
"""

from __future__ import annotations

import math
import time
from pathlib import Path

import numpy as np
import zoo_episodes as ze
from _common import log
from detection_common import RegressorPeer
from pwmp.models.core.records import CalibrationConfig
from pwmp.models.fit import autotune as at
from pwmp.models.fit.fitting import FitConfig
from zoo_scoring import Scored, calibrate, healthy_onsets, usable

#: noise floor: a fault is allowed when its shift over a 1 s mean is >= this × σ/√n
SNR_NEEDED = 3.0
#: the relative fault size the bound is stated for
FAULT = 0.10


def noise_floor(rec, window_s: float = 1.0, fault: float = FAULT,
                snr: float = SNR_NEEDED) -> list[dict]:
    """Per axis, the noise std of the logged torque and whether a ``fault`` relative
    torque error can rise above it (an oracle-free, necessary condition).

    σ_a is the robust std of the high-pass residual, the second difference
    d_i = τ_{i+1} − 2τ_i + τ_{i−1} inside each trajectory (white noise: var d = 6σ²),
    σ = 1.4826·MAD(d)/√6; a motion smooth at the sampling rate adds little to d. The
    fault's shift is ``fault``·median|τ_a|. Per sample it is visible when shift ≥
    ``snr``·σ; over a ``window_s`` mean of n samples (white noise: σ/√n) when shift ≥
    ``snr``·σ/√n — an optimistic bound (any model's residual is at least the noise),
    so an axis failing it cannot be monitored for that fault by any residual generator.
    ``d_lag1`` is the lag-1 autocorrelation of d: −2/3 for white noise; away from it
    the residual is coloured (or the motion is not smooth at the rate) and the √n gain
    of the window is optimistic.
    """
    out = []
    dt = float(np.median(np.diff(rec.t)))
    n_w = max(1, round(window_s / dt))
    for a in range(rec.n_axes):
        d = np.concatenate([np.diff(rec.tau[rec.trajectory == k, a], 2)
                            for k in rec.trajectory_ids()])
        sigma = 1.4826 * float(np.median(np.abs(d - np.median(d)))) / math.sqrt(6.0)
        dc = d - d.mean()
        lag1 = float(np.mean(dc[1:] * dc[:-1]) / np.mean(dc * dc)) if dc.size > 1 else math.nan
        shift = fault * float(np.median(np.abs(rec.tau[:, a])))
        ratio = shift / sigma if sigma > 0 else math.inf
        out.append({"axis": a + 1, "sigma": sigma, "shift": shift, "snr_sample": ratio,
                    "snr_window": ratio * math.sqrt(n_w), "window_rows": n_w, "d_lag1": lag1,
                    "allowed_sample": bool(ratio >= snr),
                    "allowed_window": bool(ratio * math.sqrt(n_w) >= snr)})
    return out


def run_schunk(args):
    """The Schunk block of the zoo benchmark (None when the recording is absent)."""
    from pwmp.models.core.recording import load_recording

    if not Path(args.schunk).exists():
        log(f"note: {args.schunk} not found; skipping the Schunk part")
        return None
    rec = load_recording(args.schunk)
    ids = rec.trajectory_ids()
    train, test = rec.select_trajectories(ids[:20]), rec.select_trajectories(ids[20:])
    log(f"== schunk (real, held-out): {train.n_samples} fit rows, {test.n_samples} test")
    res = {"robot": "schunk-lwa4p", "split": "held-out", "n_axes": train.n_axes,
           "fit_rows": train.n_samples, "rate_hz": 1.0 / float(np.median(np.diff(train.t))),
           "noise_floor": noise_floor(rec)}
    cfg = getattr(args, "fit_config", None) or FitConfig()
    fitted, res["fitted"] = ze.fit_measured(train, cfg, "schunk defaults")
    literal, res["literal"] = ze.fit_measured(train, FitConfig(mode="literal"),
                                           "schunk literal")
    if fitted is None:
        return res
    models = [Scored("fitted", fitted)] + ([Scored("literal", literal)] if literal else [])
    cals = {s.name: usable([a.calibration for a in s.model.axes]) for s in models}
    # the peer as on the simulated robots: fitted on the fit trajectories the
    # polynomials use, calibrated on every 4th (those calibrate_model holds out)
    tids = train.trajectory_ids()
    poly_ids, cal_ids = ze.calibration_split(tids, cfg)
    t0 = time.perf_counter()
    peer = RegressorPeer(fitted.features, [a.y_scale for a in fitted.axes]).fit(
        train.select_trajectories(poly_ids),
        max_iter=60 if args.quick else 200, max_rows=15000 if args.quick else 40000)
    res["hgb"] = {"fit_wall_s": time.perf_counter() - t0}
    models.append(Scored("hgb", peer))
    cals["hgb"] = calibrate(models[-1], train.select_trajectories(cal_ids),
                            CalibrationConfig.from_dict(cfg.calibration))
    res["zero_m95"] = ze.zero_m95(fitted, test)
    for s in models:
        m95, sens = ze.precision(s, test)
        res[s.name].update(m95=m95, sensitivity=sens)
    ep = ze.episodes(models, cals, test, ze.FULL_GRID, at.Excitation(train))
    res["episodes"] = {f"{n}|{k}|{s:g}": v for (n, k, s), v in
                       ze.summarise_episodes(ep, [s.name for s in models]).items()}
    res["false_alarms"] = {}
    for s in models:
        r = healthy_onsets(s, cals[s.name], test)
        h = r["rows"] * fitted.features.dt / 3600.0
        res["false_alarms"][s.name] = {"onsets": int(r["onsets"].sum()), "hours": h,
                                       "per_axis": r["onsets"].tolist(),
                                       "per_hour": r["onsets"].sum() / h if h else math.nan}
    return res
