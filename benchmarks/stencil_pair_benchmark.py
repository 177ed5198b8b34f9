"""Are the healthy tails of M the derivative stencil's bias? (issue 12, false alarms)

    python benchmarks/stencil_pair_benchmark.py [--robots ur5-5,panda-2,panda-3]
        [--short 0.5] [--fa-chunks 1] [--tag T]

The oracle with its own η raises 100-260 false alarms per hour on some zoo arms and
none on the exact motion (``oracle-x``, docs/zoo.md), so its tails come from the
estimated q̇, q̈. A Savitzky–Golay stencil of half width h errs by its bias (∝ h²
q⁗) where the motion is fast and by its noise (∝ h^-5/2) where it is slow. Here every
residual is also computed on a second, shorter stencil h' = round(``--short`` · h)
centred on the same row (no extra lag), and the *pair* residual is the smaller of the
two: eq. (5)'s min taken over the stencil as well as over the polynomials.

Per DEVELOPMENT robot (never a held-out one): the zoo's fit recording (seed 11,
contexts covered, 16 × 6000 rows) fitted with the defaults and the arm's URDF (as
``zoo_benchmark.py --kinematics``), and the oracle (exact dynamics, min over the
trajectory's contexts) on the same features. η of each residual (raw, pair) is eq. (2)
on the moving mean of the calibration trajectories (``CalibrationConfig()``, every
held-out row; the fitted model's e divided by its own σ(x) in both). Then on the
zoo's false-alarm recordings (its seeds; ``--fa-chunks`` chunks of 20 trajectories):

- healthy onsets per hour: rising edges of M ≥ η (no off-delay: a crude count, the same
  for both residuals), and the largest M / η per axis;
- the response to faults on the first 8 of those trajectories, each axis in turn over
  the whole trajectory: relative 10 % and 5 % (τ·(1 + λ)) and a bias of 0.02·y_scale:
  median M / η and the share of windows with M ≥ η.

Output: benchmarks/out/stencil_pair{tag}.md and .json.
"""

from __future__ import annotations

import time
from dataclasses import replace

import numpy as np
from _common import log
from pwmp.models.core.calibration import calibrate_axis
from pwmp.models.core.polyset import min_candidate
from pwmp.models.core.records import CalibrationConfig
from pwmp.models.sim.oracle import OracleModel
from zoo_dev_fit import development_fit, false_alarm_chunk, moving_mean, diagnostic_main
from zoo_episodes import calibration_split

FAULTS = (("relative", 0.10), ("relative", 0.05), ("bias", 0.02))
N_FAULT_TRAJ = 8


def _faulty(tau, kind, axis, size, scale):
    out = tau.copy()
    if kind == "relative":
        out[:, axis] *= 1.0 + size
    else:
        out[:, axis] += size * scale[axis]
    return out


class Residuals:
    """e per axis of one model on one trajectory, at the stencils h and h'."""

    def __init__(self, bot, model, short):
        self.bot, self.model = bot, model
        self.spec = model.features
        h2 = max(2, round(short * self.spec.half_width))
        self.spec2 = replace(self.spec, half_width=min(h2, self.spec.half_width))
        self.scale = np.array([a.y_scale for a in model.axes])

    def rows(self, rec, k):
        sub = rec.select_trajectories([k])
        X, v = self.spec.transform(sub)
        X2, v2 = self.spec2.transform(sub)
        ok = v & v2
        return X[ok], X2[ok], self.spec.torque(sub)[ok]

    def oracle(self, X, X2, tau, contexts):
        """(e at h, e at the pair): the oracle's eq. (5) over the contexts, then the
        smaller of the two stencils'."""
        oracle = OracleModel(self.spec, self.scale, robot=self.bot, payloads=contexts)
        e1 = oracle.residuals(X, tau)
        return e1, np.minimum(e1, oracle.residuals(X2, tau))

    def fitted(self, X, X2, tau):
        e1 = np.column_stack([min_candidate(c) for c in self.model.detection_errors(X, tau)])
        e2 = np.column_stack([min_candidate(c) for c in self.model.detection_errors(X2, tau)])
        return e1, np.fmin(e1, e2)


def run_robot(name, motion, args):
    t0 = time.perf_counter()
    bot, rec, truth, model, cfg = development_fit(name, motion, args.cache)
    res = Residuals(bot, model, args.short)
    cal = CalibrationConfig().resolved(model.features.dt)
    T = cal.window
    log(f"== {name}: h {res.spec.half_width}, h' {res.spec2.half_width} "
        f"({bot.rate_hz:g} Hz), window {T}")
    _, cal_ids = calibration_split(rec.trajectory_ids(), cfg)

    def residual(which, r, tr, k, tau=None):
        X, X2, t = res.rows(r, k)
        t = t if tau is None else tau(t)
        if which == "oracle":
            return res.oracle(X, X2, t, bot.contexts(tr, k))
        return res.fitted(X, X2, t)

    out = {"robot": name, "rate_hz": bot.rate_hz, "h": res.spec.half_width,
           "h_short": res.spec2.half_width, "window": T, "models": {}}
    fa = [false_alarm_chunk(bot, motion, c, args.cache) for c in range(args.fa_chunks)]
    for which in ("oracle", "fitted"):
        cal_e = [residual(which, rec, truth, k) for k in cal_ids]
        traj = np.concatenate([np.full(e[0].shape[0], i) for i, e in enumerate(cal_e)])
        row = {}
        for v, variant in enumerate(("raw", "pair")):
            E = np.vstack([e[v] for e in cal_e])
            E = np.where(np.isfinite(E), E, np.nan)
            eta = np.array([calibrate_axis(E[:, [a]], traj, cal).eta.eta
                            for a in range(E.shape[1])])
            row[variant] = {"eta": eta.tolist(), "onsets": np.zeros(bot.n_axes, int),
                            "peak": np.zeros(bot.n_axes), "faults": {}}
        hours = 0.0
        for frec, ftruth in fa:
            for k in frec.trajectory_ids():
                pair = residual(which, frec, ftruth, k)
                hours += pair[0].shape[0] * model.features.dt / 3600.0
                for v, variant in enumerate(("raw", "pair")):
                    rr = row[variant]
                    M = moving_mean(pair[v], T) / np.array(rr["eta"])
                    up = M >= 1.0
                    rr["onsets"] += up[0] + (up[1:] & ~up[:-1]).sum(axis=0)
                    rr["peak"] = np.maximum(rr["peak"], M.max(axis=0))
        frec, ftruth = fa[0]
        for kind, size in FAULTS:
            got = {variant: ([], []) for variant in row}
            for k in frec.trajectory_ids()[:N_FAULT_TRAJ]:
                for a in range(bot.n_axes):
                    pair = residual(which, frec, ftruth, k, lambda t, a=a: _faulty(
                        t, kind, a, size, res.scale))
                    for v, variant in enumerate(row):
                        M = moving_mean(pair[v][:, [a]], T)[:, 0] / row[variant]["eta"][a]
                        got[variant][0].append(float(np.median(M)))
                        got[variant][1].append(float(np.mean(M >= 1.0)))
            for variant, (med, share) in got.items():
                row[variant]["faults"][f"{kind} {size:g}"] = {
                    "median_ratio": float(np.median(med)), "share_alarmed": float(np.mean(share))}
        for variant in row:
            rr = row[variant]
            rr["onsets_per_hour"] = float(rr["onsets"].sum() / hours)
            rr["onsets"] = rr["onsets"].tolist()
            rr["peak"] = rr["peak"].tolist()
            rr["hours"] = hours
        out["models"][which] = row
        log(f"  {name} {which}: onsets/h raw {row['raw']['onsets_per_hour']:.1f}, pair "
            f"{row['pair']['onsets_per_hour']:.1f} ({hours:.2f} h)")
    out["wall_s"] = time.perf_counter() - t0
    return out


def report(results, cmd):
    lines = [f"`{cmd}`", "",
             "Per development robot, model and residual: healthy onsets per hour (M ≥ η, no "
             "off-delay), largest M/η per axis on the healthy data, and the response to "
             "faults on every axis (median M/η, share of windows alarmed). raw = e at the "
             "stencil h of the model; pair = min of e at h and at h' (same centre).", "",
             "| robot (Hz, h, h') | model | residual | onsets / h (h) | largest M/η per axis "
             "| " + " | ".join(f"{k} {s:g}: median M/η, alarmed" for k, s in FAULTS) + " |",
             "|---|---|---|---|---|" + "---|" * len(FAULTS)]
    for r in results:
        for which, row in r["models"].items():
            for variant, rr in row.items():
                f = " | ".join(f"{rr['faults'][f'{k} {s:g}']['median_ratio']:.2f}, "
                               f"{rr['faults'][f'{k} {s:g}']['share_alarmed']:.2f}"
                               for k, s in FAULTS)
                lines.append(
                    f"| {r['robot']} ({r['rate_hz']:g}, {r['h']}, {r['h_short']}) | {which} | "
                    f"{variant} | {rr['onsets_per_hour']:.1f} ({rr['hours']:.2f}) | "
                    + " ".join(f"{p:.2f}" for p in rr["peak"]) + f" | {f} |")
    return "\n".join(lines) + "\n"


def _options(p):
    p.add_argument("--short", type=float, default=0.5,
                   help="h' / h of the second stencil (default 0.5)")
    p.add_argument("--fa-chunks", type=int, default=1,
                   help="chunks of 20 false-alarm trajectories (default 1)")
    return lambda args: (None if 0.0 < args.short < 1.0
                         else "--short must lie in (0, 1)")


def main():
    diagnostic_main(__doc__, "stencil_pair_benchmark.py", "stencil_pair",
                    "ur5-5,panda-2,panda-3", run_robot, report, _options)


if __name__ == "__main__":
    main()
