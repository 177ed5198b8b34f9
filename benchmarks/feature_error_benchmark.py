"""What in the estimated x separates the oracle on the features from the exact one (issue 12)

    python benchmarks/feature_error_benchmark.py [--robots ur5-1,panda-1,panda-3,ur5-5,panda-2]
        [--trajectories 8] [--scales 0.5,2] [--tag T]

On the held-out arms the oracle commissioned on the features detects 68 % of the paper's
faults and the same oracle on the simulator's exact motion 86 % (docs/zoo.md, the tenth
table): the estimated q̇ and q̈ cost 18 points before any model is fitted. Here, per
DEVELOPMENT arm (never a held-out one), on the first ``--trajectories`` trajectories of
the zoo's fit recording (seed 11, contexts covered, 16 × 6000 rows) with the default
features (the stencil h chosen per recording, ``FitConfig().feature_spec``), the exact
inverse dynamics (min over the trajectory's contexts) gives the residual

- ``exact``: τ − ID(q, q̇, q̈): the torque sensor's noise only;
- ``q̈ est.`` / ``q̇ est.``: one derivative from the stencil, the other exact;
- ``features``: both from the stencil (the oracle on the features);
- ``+ τ SG``: the features with τ smoothed by the stencil's Savitzky–Golay smoother
  (``FitConfig.tau_filter``);
- ``+ τ matched``: the features with τ smoothed by the kernel w that the q̈ stencil
  applies to q̈ itself (c = Δ²w, the double running sum of the taps: for a constant
  inertia the stencil's smoothing of q̈ and of τ then cancel; not in the product);
- ``h × s``: the features at another half width, round(s·h) for each of ``--scales``
  (is the chosen h the best fixed stencil for the tails too?).

For each, the moving mean M of |residual| (eq. 1, T = ``CalibrationConfig().window``)
over median |τ| per axis: its median (the *floor*) and its 99.9th percentile (the
*tail*, what sets η). Also the errors-in-variables check: the slope of the exact q̈ on
the estimated one (1 = no attenuation of the inertial terms by the q̈ noise).
Output benchmarks/out/feature_error{tag}.{md,json}.
"""

from __future__ import annotations

import dataclasses
import time

import numpy as np
from _common import log
from pwmp.models.core.features import apply_stencil, savgol_smoother, savgol_stencils
from pwmp.models.core.records import CalibrationConfig
from pwmp.models.fit.fitting import FitConfig
from pwmp.models.sim.zoo import robot
from zoo_benchmark import simulated
from zoo_dev_fit import N_FIT, diagnostic_main, duration, moving_mean
from zoo_robots import SEEDS, fit_contexts

VARIANTS = ("exact", "q̈ est.", "q̇ est.", "features", "+ τ SG", "+ τ matched")


def matched_taps(half_width: int, polyorder: int) -> np.ndarray:
    """w (2h + 1 taps, zero at both ends to rounding) with Σ_s c_s q_{t+s} = Σ_k w_k Δ²q_{t+k} for
    the q̈ stencil c: w_s = b_{s−1}, b the running sum of the running sum of c."""
    c = savgol_stencils(half_width, polyorder)[1]
    w = np.zeros_like(c)
    w[1:] = np.cumsum(np.cumsum(c))[:-1]
    return w


def _smoothed(tau: np.ndarray, taps: np.ndarray) -> np.ndarray:
    h = taps.shape[0] // 2
    out = np.full(tau.shape, np.nan)
    out[h:tau.shape[0] - h] = apply_stencil(tau, taps)
    return out


def _min_over_contexts(bot, contexts, tau, q, qd, qdd) -> np.ndarray:
    r = np.stack([tau - bot.inverse_dynamics(q, qd, qdd, c) for c in contexts])
    i = np.argmin(np.abs(r), axis=0)
    return np.take_along_axis(r, i[None], 0)[0]


def run_robot(name, motion, args):
    t0 = time.perf_counter()
    bot = robot(name)
    rec, truth = simulated(bot, N_FIT, duration(bot), SEEDS["fit"], motion,
                           cache=args.cache, contexts=fit_contexts(bot, N_FIT))
    spec = FitConfig().feature_spec(bot.n_axes, 1.0 / bot.rate_hz, rec)
    T = CalibrationConfig().resolved(spec.dt).window
    n, h = bot.n_axes, spec.half_width
    sg, matched = savgol_smoother(h, spec.polyorder), matched_taps(h, spec.polyorder)
    log(f"== {name}: {bot.rate_hz:g} Hz, h {h}, T {T}, Σw {matched.sum():.6f}")
    scaled = {f"h × {s:g}": dataclasses.replace(spec, half_width=max(2, round(s * h)))
              for s in args.scales}
    parts = {v: [] for v in (*VARIANTS, *scaled)}
    est, true = [], []
    for k in rec.trajectory_ids()[:args.trajectories]:
        sub = rec.select_trajectories([k])
        m = rec.trajectory == k
        X, ok = spec.transform(sub)
        other = {v: sp.transform(sub) for v, sp in scaled.items()}
        for _, ok_s in other.values():     # the rows every stencil covers
            ok = ok & ok_s
        q, qd, qdd = truth.q[m][ok], truth.qd[m][ok], truth.qdd[m][ok]
        qd_h, qdd_h = X[ok][:, n:2 * n], X[ok][:, 2 * n:]
        tau = sub.tau[ok]
        ctx = bot.contexts(truth, k)

        def res(t, *x):
            return _min_over_contexts(bot, ctx, t, *x)
        parts["exact"].append(res(tau, q, qd, qdd))
        parts["q̈ est."].append(res(tau, q, qd, qdd_h))
        parts["q̇ est."].append(res(tau, q, qd_h, qdd))
        parts["features"].append(res(tau, q, qd_h, qdd_h))
        parts["+ τ SG"].append(res(_smoothed(sub.tau, sg)[ok], q, qd_h, qdd_h))
        parts["+ τ matched"].append(res(_smoothed(sub.tau, matched)[ok], q, qd_h, qdd_h))
        for v, (Xs, _) in other.items():
            parts[v].append(res(tau, q, Xs[ok][:, n:2 * n], Xs[ok][:, 2 * n:]))
        est.append(qdd_h)
        true.append(qdd)
    med = np.median(np.abs(rec.tau), axis=0)
    out = {"robot": name, "rate_hz": bot.rate_hz, "h": h, "window": T, "variants": {},
           "scaled_h": {v: sp.half_width for v, sp in scaled.items()}}
    for v, rs in parts.items():
        M = np.vstack([moving_mean(np.abs(r), T) for r in rs]) / med
        out["variants"][v] = {"floor": np.median(M, axis=0).tolist(),
                              "tail": np.percentile(M, 99.9, axis=0).tolist()}
    E, Q = np.vstack(est), np.vstack(true)
    out["qdd_slope"] = [float(np.cov(E[:, a], Q[:, a])[0, 1] / np.var(E[:, a]))
                        for a in range(n)]
    out["wall_s"] = time.perf_counter() - t0
    return out


def _ratio(r, v, key):
    """Median over axes of the variant's floor or tail over the exact one's."""
    a = np.asarray(r["variants"][v][key]) / np.asarray(r["variants"]["exact"][key])
    return float(np.median(a))


def report(results, cmd):
    names = [v for v in results[0]["variants"] if v != "exact"] if results else []
    lines = [f"`{cmd}`", "",
             "Per development arm: M (eq. 1, moving mean of |τ − ID|) over median |τ|, "
             "per axis; floor = median of M, tail = its 99.9th percentile. Summary: "
             "median over axes of the variant's value over the exact motion's.", "",
             "| arm (Hz, h) | " + " | ".join(f"{v}: floor ×, tail ×" for v in names)
             + " | q̈ slope (true on est.) |", "|---|" + "---|" * (len(names) + 1)]
    for r in results:
        lines.append(f"| {r['robot']} ({r['rate_hz']:g}, {r['h']}) | " + " | ".join(
            f"{_ratio(r, v, 'floor'):.2f}, {_ratio(r, v, 'tail'):.2f}"
            for v in names) + " | "
            + f"{min(r['qdd_slope']):.3f}–{max(r['qdd_slope']):.3f} |")
    lines += ["", "Per axis, tail (p99.9 of M / median |τ|):", "",
              "| arm | exact | " + " | ".join(names) + " |",
              "|---|" + "---|" * (len(names) + 1)]
    for r in results:
        lines.append(f"| {r['robot']} | " + " | ".join(
            " ".join(f"{x:.3f}" for x in r["variants"][v]["tail"])
            for v in ("exact", *names)) + " |")
    return "\n".join(lines) + "\n"


def _options(p):
    p.add_argument("--trajectories", type=int, default=8,
                   help="fit-recording trajectories per arm (default 8)")
    p.add_argument("--scales", type=lambda t: [float(x) for x in t.split(",") if x],
                   default=[0.5, 2.0],
                   help="the features also at round(s·h) for these s (default 0.5,2)")
    return lambda args: ("--trajectories must be at least 1" if args.trajectories < 1
                         else None if all(s > 0 for s in args.scales)
                         else "--scales must be positive")


def main():
    diagnostic_main(__doc__, "feature_error_benchmark.py", "feature_error",
                    "ur5-1,panda-1,panda-3,ur5-5,panda-2", run_robot, report, _options)


if __name__ == "__main__":
    main()
