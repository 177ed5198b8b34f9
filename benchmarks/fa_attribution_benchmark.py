"""Where do the fitted model's false alarms come from? (issue 12, thresholds)

    python benchmarks/fa_attribution_benchmark.py [--robots scara-1,scara-2,ur5-1,ur3-2]
        [--fit-trajectories 8] [--rows-per-trajectory 1500] [--fa-hours 0.25]
        [--set [calibration.]KEY=VALUE ...] [--uncovered-fit] [--domain-pad F]
        [--recalibrate] [--refit] [--kinematics] [--tag T]

Per DEVELOPMENT robot (the zoo protocol: never a held-out one): fit with the defaults as
the zoo benchmark does (``zoo_episodes.fit_measured``, the zoo's recording seeds and its
fit recording covering the robot's contexts, ``zoo_robots.fit_contexts``), the
oracle calibrated by the same code on the same calibration trajectories, then healthy
recordings of the false-alarm role (``zoo_benchmark.false_alarm_hours``' seeds and shift
times). For every alarm onset of the fitted model (the detector's transitions under the
default alarm parameters, ``zoo_scoring.hysteresis_onsets``' rule) it records, over the
rows of the metric window (the last T in-domain rows):

- the axis, the time since the trajectory's start;
- the domain: the share of the window's rows whose axis-domain features lie beyond the
  polynomial-fit rows' min/max (inside the model's 5 % pad) or beyond their 0.1/99.9 %
  quantiles, and the feature most beyond;
- |q̇_a|, |q̈_a| of the window as percentiles of the training rows' (100 = the max);
- the polynomial κ that gave the min of eq. (5) most often, and its share;
- the hidden context (payload, tool, warmth h) against those of the fit trajectories;
- the noise scale σ_a(x): the share of window rows whose (|q̇_a|, |q̈_a|) lie beyond
  the rows σ was learned on, and the window's median σ / σ_global;
- the oracle's ratio ρ = M/η at the onset (the same rule on the same calibration
  trajectories) and the model's mean raw |e| over the oracle's on the window.

Each onset then gets one primary cause (first that applies, :data:`CAUSES`); the shares
per robot are printed, with the false alarms per hour on the trajectories whose payload
and warmth lie inside the fit trajectories' ranges and the rows out of each axis'
domain. The fitted model is cached under ``--cache``; ``calibration.*`` overrides (not
``folds``), ``--domain-pad`` and ``--recalibrate`` only recalibrate it on the same
held-out trajectories. ``--uncovered-fit`` fits on the zoo's fit recording of before
2026-12-17 (seed 11's drawn contexts). Output: benchmarks/out/fa_attribution{tag}.json,
.md, .png.
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from collections import Counter

import numpy as np
from _common import OUT, log, save_json
from eta_rules_benchmark import development_robots
from pwmp.models.core.alarms import AlarmParams
from pwmp.models.core.calibration import CalibrationConfig, calibrate_model
from pwmp.models.core.noise import NoiseScale
from pwmp.models.core.polyset import min_candidate
from pwmp.models.fit import autotune as at
from pwmp.models.fit.fitting import domain_pads, training_matrix
from pwmp.models.sim.zoo import robot
from zoo_benchmark import TRUTHS, fit_config_or_exit, robot_fit_config, simulated
from zoo_episodes import calibration_split, fit_measured
from zoo_robots import SEEDS, TrainedRange, fit_contexts
from zoo_scoring import Scored, calibrate, oracle_factory, usable

#: primary causes in the order they are tested (the first that applies)
CAUSES = (
    ("oracle alarms too", "the oracle's ρ ≥ 1 at the onset: the healthy data itself moved"),
    ("payload beyond trained range", "a payload outside [min, max] of the fit "
     "trajectories' payloads"),
    ("beyond training range", "≥ 5 % of the window's rows beyond the fit rows' min/max in a "
     "domain feature (in the 5 % pad): extrapolated polynomials"),
    ("context not trained", "a payload (inside that range) or tool not among the fit "
     "trajectories', or warmth h beyond their range"),
    ("rare motion", "the window's max |q̇_a| or |q̈_a| above the training 99.9 % point"),
    ("sigma extrapolated", "≥ 5 % of the window's rows beyond the (|q̇|, |q̈|) range σ(x) "
     "was learned on"),
    ("trajectory start", "onset within 2 windows of the trajectory's start"),
    ("in the bulk", "none of the above: the model's residual on ordinary rows"),
)
SHARE = 0.05


def parse():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--robots", default="scara-1,scara-2,ur5-1,ur3-2")
    p.add_argument("--fit-trajectories", type=int, default=8)
    p.add_argument("--rows-per-trajectory", type=int, default=1500)
    p.add_argument("--fa-hours", type=float, default=0.25)
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="FitConfig override as in zoo_benchmark.py")
    p.add_argument("--cache", default=str(OUT / "zoo_cache"))
    p.add_argument("--domain-pad", type=float, default=None,
                   help="domain bounds = training min/max ± this share of the range "
                   "(the fit's is 0.05), then recalibrated")
    p.add_argument("--uncovered-fit", action="store_true",
                   help="fit on the zoo's fit recording of before 2026-12-17 (seed 11's "
                   "drawn contexts) instead of the covering one (zoo_robots.fit_contexts)")
    p.add_argument("--recalibrate", action="store_true",
                   help="calibrate a cached model again with today's code")
    p.add_argument("--refit", action="store_true",
                   help="fit again even if the model is in the cache")
    p.add_argument("--kinematics", action="store_true",
                   help="fit the arms with their URDF (library rigid_body), as "
                   "zoo_benchmark.py --kinematics")
    p.add_argument("--tag", default="")
    args = p.parse_args()
    args.fit_config = fit_config_or_exit(p, args.set)
    args.cache = args.cache or None   # "": no cache (not the working folder)
    return args


def onset_rows(ratio: np.ndarray, clear_ratio: float, active: bool):
    """Rows where an alarm goes active (zero delays: ``zoo_scoring.hysteresis_onsets``'
    rule) and the state at the end."""
    with np.errstate(invalid="ignore"):
        move = np.where(ratio >= 1.0, 1, np.where(ratio < clear_ratio, -1, 0))
    idx = np.flatnonzero(move)
    if not idx.size:
        return np.zeros(0, dtype=int), active
    on = move[idx] > 0
    before = np.concatenate([[active], on[:-1]])
    return idx[on & ~before], bool(on[-1])


def rank(sorted_ref: np.ndarray, v: float) -> float:
    """Percentile of ``v`` in ``sorted_ref`` (100 = its max; above 100 = beyond, as
    100 × v / max)."""
    top = sorted_ref[-1]
    if v > top:
        return 100.0 * v / top if top > 0 else math.inf
    return 100.0 * np.searchsorted(sorted_ref, v, side="right") / sorted_ref.size


def aligned(v: np.ndarray, rows_from: np.ndarray, rows_to: np.ndarray) -> np.ndarray:
    """``v`` (on ``rows_from``) on ``rows_to``, NaN where ``rows_from`` has no row."""
    pos = np.minimum(np.searchsorted(rows_from, rows_to), rows_from.size - 1)
    hit = rows_from[pos] == rows_to
    out = np.full((rows_to.size,) + v.shape[1:], np.nan)
    out[hit] = v[pos[hit]]
    return out


class Reference:
    """What the model was trained on: polynomial-fit rows, σ(x) rows, contexts."""

    def __init__(self, model, fit_rec, truth, poly_ids, cal_ids):
        spec = model.features
        X, _, _ = training_matrix(fit_rec.select_trajectories(poly_ids), spec)
        self.Xn = model.normalise(X)
        self.lo, self.hi = self.Xn.min(axis=0), self.Xn.max(axis=0)
        self.q_lo = np.quantile(self.Xn, 0.001, axis=0)
        self.q_hi = np.quantile(self.Xn, 0.999, axis=0)
        n = model.n_axes
        self.abs_qd = [np.sort(np.abs(self.Xn[:, n + a])) for a in range(n)]
        self.abs_qdd = [np.sort(np.abs(self.Xn[:, 2 * n + a])) for a in range(n)]
        # σ(x) learned on the first half of the calibration trajectories
        ids = np.asarray(cal_ids)
        first = ids[:max(1, ids.size // 2)]
        Xs, _, _ = training_matrix(fit_rec.select_trajectories(first), spec)
        Xsn = model.normalise(Xs)
        self.s_max = [NoiseScale.state(Xsn, a + 1, n).max(axis=0) for a in range(n)]
        fit_ids = np.concatenate([poly_ids, cal_ids])
        sel = np.isin(truth.trajectory, fit_ids)
        self.payloads = set(np.round(truth.payload_kg[sel], 9).tolist())
        self.trained = TrainedRange(truth, fit_ids)
        self.pay_range, self.warm = self.trained.payload, self.trained.warmth
        self.tools = set(self.trained.tools)
        self.continuous = len(self.payloads) > 6

    def in_range(self, truth, tr) -> bool:
        """Trajectory ``tr``'s payloads, tools and warmth inside the fit trajectories'
        ranges (the contexts "within the trained range" of issue 12's target,
        :class:`zoo_robots.TrainedRange`)."""
        return self.trained.holds(truth, tr.traj_id)


def attribute(model, cals, ref, tr, raw_all, truth, rec, o_M, o_eta, o_raw, onset,
              axis_i):
    """The record of one onset at trajectory row ``onset`` on 0-based axis ``axis_i``."""
    a = model.axes[axis_i]
    n = model.n_axes
    T = cals[axis_i].metric.window
    raw = raw_all[axis_i]
    ind = np.isfinite(raw)
    w = np.flatnonzero(ind[:onset + 1])[-T:]
    Xn = model.normalise(tr.X[w])
    dom = np.flatnonzero(model.axis_domain_mask(a))
    span = np.maximum(ref.hi - ref.lo, 1e-12)
    beyond = (Xn[:, dom] < ref.lo[dom]) | (Xn[:, dom] > ref.hi[dom])
    beyond_q = (Xn[:, dom] < ref.q_lo[dom]) | (Xn[:, dom] > ref.q_hi[dom])
    out_by = np.maximum(ref.lo[dom] - Xn[:, dom], Xn[:, dom] - ref.hi[dom]) / span[dom]
    j = int(np.argmax(out_by.max(axis=0))) if dom.size else -1
    names = model.features.names() if hasattr(model.features, "names") else None
    feat = (names[dom[j]] if names else f"x{dom[j] + 1}") if j >= 0 else None
    cand = tr.cand[axis_i][w]
    kmin = np.nanargmin(np.where(np.isnan(cand), np.inf, cand), axis=1)
    kc = Counter(kmin.tolist()).most_common(1)[0]
    S = NoiseScale.state(Xn, a.axis, n)
    s_beyond = float(np.mean((S > ref.s_max[axis_i]).any(axis=1)))
    sig = (float(np.median(a.noise.scale(S)) / a.noise.global_) if a.noise is not None
           else math.nan)
    g = tr.rows[w]   # recording rows
    pay = truth.payload_kg[g]
    tool = truth.tool[g]
    h = float(np.asarray(truth.warmth)[tr.traj_id])
    pay_in = bool(np.all((pay >= ref.pay_range[0] - 1e-9)
                         & (pay <= ref.pay_range[1] + 1e-9)))
    pay_ok = pay_in if ref.continuous else set(np.round(pay, 9).tolist()) <= ref.payloads
    tool_ok = set(tool.tolist()) <= ref.tools
    warm_ok = ref.warm[0] - 1e-9 <= h <= ref.warm[1] + 1e-9
    qd_r = rank(ref.abs_qd[axis_i], float(np.abs(Xn[:, n + axis_i]).max()))
    qdd_r = rank(ref.abs_qdd[axis_i], float(np.abs(Xn[:, 2 * n + axis_i]).max()))
    o_rho = float(o_M[onset, axis_i] / o_eta[axis_i]) if np.isfinite(o_eta[axis_i]) \
        else math.nan
    o_e = o_raw[axis_i][w]
    rec_ = {
        "axis": a.axis, "trajectory": tr.traj_id, "t_since_start": float(tr.t[onset]
                                                                          - tr.t[0]),
        "beyond_range": float(beyond.any(axis=1).mean()) if dom.size else 0.0,
        "beyond_q999": float(beyond_q.any(axis=1).mean()) if dom.size else 0.0,
        "most_beyond_feature": feat,
        "most_beyond_by": float(max(0.0, out_by.max())) if dom.size else 0.0,
        "qd_pct": qd_r, "qdd_pct": qdd_r,
        "kmin": int(kc[0]), "kmin_share": kc[1] / w.size, "n_m": a.n_models,
        "payload": sorted(set(pay.tolist())), "tool": sorted(set(tool.tolist())),
        "warmth": h, "payload_trained": pay_ok, "payload_in_range": pay_in, "tool_trained": tool_ok,
        "warmth_trained": warm_ok, "context_in_range": ref.in_range(truth, tr),
        "sigma_beyond": s_beyond, "sigma_over_global": sig,
        "oracle_rho": o_rho,
        "e_over_oracle": float(np.nanmean(raw[w]) / max(np.nanmean(o_e), 1e-12)),
        "window_rows": int(w.size), "dt": float(model.features.dt),
    }
    rec_["cause"] = primary(rec_, T * model.features.dt)
    return rec_


def primary(r, window_s):
    if np.isfinite(r["oracle_rho"]) and r["oracle_rho"] >= 1.0:
        return CAUSES[0][0]
    if not r["payload_in_range"]:
        return CAUSES[1][0]
    if r["beyond_range"] >= SHARE:
        return CAUSES[2][0]
    if not (r["payload_trained"] and r["tool_trained"] and r["warmth_trained"]):
        return CAUSES[3][0]
    if max(r["qd_pct"], r["qdd_pct"]) > 99.9:
        return CAUSES[4][0]
    if r["sigma_beyond"] >= SHARE:
        return CAUSES[5][0]
    if r["t_since_start"] < 2 * window_s:
        return CAUSES[6][0]
    return CAUSES[7][0]


def fitted(fit_rec, args, name, cfg):
    """``zoo_episodes.fit_measured`` with ``cfg``, its model kept under ``--cache``
    (keyed by robot, sizes, ``--set`` and ``--kinematics``) unless ``--refit``."""
    import hashlib
    from pathlib import Path

    from pwmp.models.core.modelfile import dumps, loads

    cal = CalibrationConfig.from_dict(args.fit_config.calibration)
    # calibration.* overrides (without cross-fitting) only recalibrate the same fit
    refit_keys = sorted(k for k in args.set if not k.startswith("calibration.")
                        or k.startswith("calibration.folds"))
    key = hashlib.sha1(repr((name, args.fit_trajectories, args.rows_per_trajectory,
                             refit_keys) + (("uncovered",) if args.uncovered_fit else ("cover",))
                            + (("kinematics",) if args.kinematics else ())
                            ).encode()).hexdigest()[:12]
    path = Path(args.cache) / f"fa_model_{name}_{key}.pwmp" if args.cache else None
    if path is not None and path.exists() and not args.refit:
        model, info = loads(path.read_bytes()), {"cached": True}
    else:
        model, info = fit_measured(fit_rec, cfg, f"{name} defaults")
        if path is not None and model is not None:
            path.write_bytes(dumps(model)[0])
    if args.domain_pad is not None:   # the training range, without the fit's pads
        pads = domain_pads(cfg, model.n_axes)
        span = (model.x_hi - model.x_lo) / (1 + 2 * pads)
        lo, hi = model.x_lo + pads * span, model.x_hi - pads * span
        model.x_lo, model.x_hi = lo - args.domain_pad * span, hi + args.domain_pad * span
    stored = model.axes[0].calibration.config
    if cal.folds < 2 and (cal.resolved(model.features.dt) != stored
                          or args.domain_pad is not None or args.recalibrate):
        poly_ids, cal_ids = calibration_split(fit_rec.trajectory_ids(), args.fit_config)
        X, tau, traj = training_matrix(fit_rec.select_trajectories(cal_ids),
                                       model.features)
        noise = (training_matrix(fit_rec.select_trajectories(poly_ids), model.features)[:2]
                 if args.fit_config.noise_rows == "fit" else None)
        calibrate_model(model, X, tau, traj, cal, noise_data=noise)
        log(f"  {name}: recalibrated with {cal}")
    return model, info


def run_robot(name, motion, args):
    bot = robot(name)
    dur = float(np.clip(args.rows_per_trajectory / bot.rate_hz, 6.0, 30.0))
    log(f"== {name}: {bot.n_axes} axes, {bot.rate_hz:g} Hz, {args.fit_trajectories} x "
        f"{dur:g} s fit")
    cover = None if args.uncovered_fit else fit_contexts(
        bot, args.fit_trajectories, args.fit_config.calibration_holdout)
    fit_rec, truth = simulated(bot, args.fit_trajectories, dur, SEEDS["fit"], motion,
                               cache=args.cache, contexts=cover)
    TRUTHS[fit_rec.source] = truth
    model, info = fitted(fit_rec, args, name, robot_fit_config(bot, args))
    poly_ids, cal_ids = calibration_split(fit_rec.trajectory_ids(), args.fit_config)
    cal_rec = fit_rec.select_trajectories(cal_ids)
    cals = usable([a.calibration for a in model.axes])
    eta = at.etas(cals)
    scale = [a.y_scale for a in model.axes]
    oracle = Scored("oracle", None, oracle_factory(bot, TRUTHS, model.features, scale))
    o_cals = calibrate(oracle, cal_rec, model.axes[0].calibration.config)
    o_eta = at.etas(o_cals)
    ref = Reference(model, fit_rec, truth, poly_ids, cal_ids)
    clear = AlarmParams().clear_ratio
    n_traj = max(1, math.ceil(args.fa_hours * 3600.0 / dur))
    chunk, records, rows, rows_trained = 20, [], 0, 0
    n_ood = np.zeros(model.n_axes)
    active = np.zeros(model.n_axes, dtype=bool)
    M_new = []
    t0 = time.perf_counter()
    for c0 in range(0, n_traj, chunk):
        n = min(chunk, n_traj - c0)
        rec, tru = simulated(bot, n, dur, SEEDS["false_alarms"] * 1000 + c0 // chunk,
                             motion, c0 * dur if hasattr(bot, "effects") else None,
                             args.cache)
        TRUTHS[rec.source] = tru
        for tr in at.trajectories(model, rec, with_pred=False):
            rows += tr.rows.size
            if ref.in_range(tru, tr):
                rows_trained += tr.rows.size
            M, ind = at.healthy_metric(cals, tr)
            _, otr = oracle.view(rec, tr.traj_id, with_pred=False)
            oM, _ = at.healthy_metric(o_cals, otr)
            o_rows = otr.rows + int(np.flatnonzero(rec.trajectory == tr.traj_id)[0])
            oM = aligned(oM, o_rows, tr.rows)   # the view's rows start at 0
            o_raw = [aligned(min_candidate(c), o_rows, tr.rows) for c in otr.cand]
            M_new.append(np.where(ind, M, np.nan))
            raw_all = [min_candidate(c) for c in model.candidate_errors(tr.X, tr.tau)]
            n_ood += [np.count_nonzero(~np.isfinite(r)) for r in raw_all]
            for ai in np.flatnonzero(np.isfinite(eta)):
                ratio = np.where(ind[:, ai], M[:, ai], np.nan) / eta[ai]
                ons, active[ai] = onset_rows(ratio, clear, active[ai])
                for i in ons:
                    records.append(attribute(model, cals, ref, tr, raw_all, tru, rec, oM,
                                             o_eta, o_raw, int(i), int(ai)))
        TRUTHS.pop(rec.source)
        log(f"  {name}: {c0 + n}/{n_traj} trajectories, {len(records)} onsets "
            f"({time.perf_counter() - t0:.0f} s)")
    hours = rows * model.features.dt / 3600.0
    Mn = np.vstack(M_new)
    summary = {
        "robot": name, "hours": hours, "onsets": len(records),
        "fa_per_h": len(records) / hours if hours else math.nan,
        "per_axis": [sum(1 for r in records if r["axis"] == a.axis) for a in model.axes],
        "hours_context_in_range": rows_trained * model.features.dt / 3600.0,
        "onsets_context_in_range": sum(1 for r in records if r["context_in_range"]),
        "fit_warmth": list(ref.warm), "fit_payload_range": list(ref.pay_range),
        "out_of_domain_share": (n_ood / max(rows, 1)).tolist(),
        "eta": eta.tolist(), "oracle_eta": o_eta.tolist(),
        "new_M_q999_over_eta": (np.nanquantile(Mn, 0.999, axis=0) / eta).tolist(),
        "n_m": [a.n_models for a in model.axes], "fit_wall_s": info.get("fit_wall_s"),
        "calibration_trajectories": np.asarray(cal_ids).tolist(),
        "causes": dict(Counter(r["cause"] for r in records)),
    }
    TRUTHS.pop(fit_rec.source, None)
    return summary, records


def flags(records):
    """Non-exclusive shares of each condition among the onsets."""
    if not records:
        return {}
    n = len(records)

    def share(f):
        return sum(1 for r in records if f(r)) / n
    return {
        "oracle rho >= 1": share(lambda r: np.isfinite(r["oracle_rho"])
                                and r["oracle_rho"] >= 1),
        "oracle rho >= 0.5": share(lambda r: np.isfinite(r["oracle_rho"])
                                   and r["oracle_rho"] >= 0.5),
        "beyond range >= 5 %": share(lambda r: r["beyond_range"] >= SHARE),
        "beyond q99.9 >= 5 %": share(lambda r: r["beyond_q999"] >= SHARE),
        "context not trained": share(lambda r: not (r["payload_trained"]
                                                    and r["tool_trained"]
                                                    and r["warmth_trained"])),
        "payload not trained": share(lambda r: not r["payload_trained"]),
        "payload beyond range": share(lambda r: not r["payload_in_range"]),
        "warmth not trained": share(lambda r: not r["warmth_trained"]),
        "|qd| or |qdd| > p99.9": share(lambda r: max(r["qd_pct"], r["qdd_pct"]) > 99.9),
        "sigma extrapolated >= 5 %": share(lambda r: r["sigma_beyond"] >= SHARE),
        "sigma < 0.5 global": share(lambda r: r["sigma_over_global"] < 0.5),
        "kmin != 0": share(lambda r: r["kmin"] != 0),
        "e / oracle e > 3": share(lambda r: r["e_over_oracle"] > 3),
        "t < 2 windows": share(lambda r: r["t_since_start"] < 2 * r["window_rows"]
                               * r["dt"]),
    }


def report(summaries, all_records, argv):
    names = [c for c, _ in CAUSES]
    out = [f"`python benchmarks/fa_attribution_benchmark.py {' '.join(argv)}`", "",
           "Primary cause of each alarm onset of the fitted model on healthy data "
           "(share of onsets; first that applies, in this order):", ""]
    out += [f"- **{c}**: {d}" for c, d in CAUSES]
    out += ["", "| robot | h | onsets | FA/h | onsets per axis | FA/h, context "
            "in trained range (h) | rows out of domain per axis | " + " | ".join(names)
            + " |", "|" + "---|" * (7 + len(names))]
    for s in summaries:
        n = max(s["onsets"], 1)
        hin = s["hours_context_in_range"]
        fin = s["onsets_context_in_range"] / hin if hin else math.nan
        out.append(f"| {s['robot']} | {s['hours']:.2f} | {s['onsets']} | "
                   f"{s['fa_per_h']:.1f} | {'/'.join(map(str, s['per_axis']))} | "
                   f"{fin:.1f} ({hin:.2f}) | "
                   + " ".join(f"{v:.3f}" for v in s["out_of_domain_share"]) + " | "
                   + " | ".join(f"{s['causes'].get(c, 0) / n:.2f}" for c in names) + " |")
    out += ["", "Conditions (not exclusive, share of onsets):", ""]
    keys = list(flags(next((r for r in all_records.values() if r), [{}]) or []) or [])
    if not keys:
        keys = list(flags([_dummy()]))
    out += ["| robot | " + " | ".join(keys) + " |", "|" + "---|" * (1 + len(keys))]
    for s in summaries:
        f = flags(all_records[s["robot"]])
        out.append(f"| {s['robot']} | " + " | ".join(
            f"{f.get(k, math.nan):.2f}" for k in keys) + " |")
    out += ["", "| robot | η per axis | oracle η | new-data q99.9 of M / η |",
            "|---|---|---|---|"]
    for s in summaries:
        out.append(f"| {s['robot']} | {' '.join(f'{v:.3g}' for v in s['eta'])} | "
                   f"{' '.join(f'{v:.3g}' for v in s['oracle_eta'])} | "
                   f"{' '.join(f'{v:.2f}' for v in s['new_M_q999_over_eta'])} |")
    return "\n".join(out) + "\n"


def _dummy():
    return {"oracle_rho": 0.0, "beyond_range": 0, "beyond_q999": 0,
            "payload_trained": True, "payload_in_range": True, "tool_trained": True, "warmth_trained": True,
            "qd_pct": 0, "qdd_pct": 0, "sigma_beyond": 0, "sigma_over_global": 1,
            "kmin": 0, "e_over_oracle": 1, "t_since_start": 99, "window_rows": 1,
            "dt": 1}


def plot(summaries, tag):
    import matplotlib.pyplot as plt

    names = [c for c, _ in CAUSES]
    fig, ax = plt.subplots(figsize=(8, 3.5))
    bottom = np.zeros(len(summaries))
    for c in names:
        v = np.array([s["causes"].get(c, 0) / max(s["onsets"], 1) for s in summaries])
        ax.bar([s["robot"] for s in summaries], v, bottom=bottom, label=c)
        bottom += v
    ax.set_ylabel("share of false-alarm onsets")
    ax.set_title("Primary cause of the fitted model's false alarms (development robots)")
    ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1, 1))
    fig.tight_layout()
    path = OUT / f"fa_attribution{tag}.png"
    fig.savefig(path, dpi=110)
    log(f"wrote {path}")


def main():
    args = parse()
    summaries, records = [], {}
    for n, motion in development_robots(args.robots, "fa_attribution_benchmark"):
        s, r = run_robot(n, motion, args)
        summaries.append(s)
        records[n] = r
    text = report(summaries, records, sys.argv[1:])
    print(text)
    OUT.mkdir(exist_ok=True)
    (OUT / f"fa_attribution{args.tag}.md").write_text(text)
    save_json(f"fa_attribution{args.tag}.json", {"argv": sys.argv[1:],
                                                 "summaries": summaries,
                                                 "onsets": records})
    plot(summaries, args.tag)


if __name__ == "__main__":
    main()
