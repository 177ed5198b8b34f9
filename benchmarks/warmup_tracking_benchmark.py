"""Would a slow, online estimate of the drives' warm-up close the gap it leaves? (issue 12)

    python benchmarks/warmup_tracking_benchmark.py [--robots ur5-1,panda-1]
        [--time-constant 300] [--tag T]

``what_if_benchmark.py`` says that on the one-tool development arms the friction's
warm-up is, beside the load friction (now in the default), what separates the model
from the oracle; a per-row latent for it fails (docs/modelling.md §2i). This measures
the design the agent would need, offline, before it is built. Per DEVELOPMENT arm:

1. The zoo's development fit with today's defaults (load friction included,
   ``zoo_dev_fit``) and its signed residual r_a (the payload range's, with its load
   term; ``residual_budget_benchmark.signed_residual``) on the polynomial-fit rows.
2. F_a(x): axis a's own friction terms in the model's library (viscous and smooth-sign
   columns, :meth:`RigidBodyLibrary.context_directions`). A warm-up direction c_a per
   axis and one coordinate s_k per fit trajectory, r_a ≈ s_k·F_a c_a, by alternating
   least squares from the leading principal direction of the trajectories' own fits,
   every axis weighed by 1/var(r_a).
3. Online, on the zoo's first healthy false-alarm chunk (20 trajectories in shift
   order): ŝ by recursive least squares with the forgetting factor exp(−dt/τ),
   τ = ``--time-constant`` s, its state carried across the trajectories as the agent's
   would be, each row corrected with the estimate before its own update; the residual
   r − ŝ·F c.

Reported per axis: the RMS of the moving mean M (eq. 1, |·| / y_scale) over the
oracle's, untracked and tracked, and for a 10 % relative fault on axis 2 over one whole
trajectory (every fourth of the chunk, after the healthy ones before it) the median M
inside it, tracked over untracked: the share of the fault the tracking keeps (1: it
absorbs nothing). Output: benchmarks/out/warmup_tracking{tag}.md and .json.
"""

from __future__ import annotations

import time

import numpy as np
from _common import log
from pwmp.models.core.records import CalibrationConfig
from pwmp.models.fit.fitting import training_matrix
from pwmp.models.sim.oracle import OracleModel
from residual_budget_benchmark import signed_residual
from zoo_dev_fit import development_fit, false_alarm_chunk, moving_mean, diagnostic_main
from zoo_episodes import calibration_split

FAULT_AXIS, FAULT_SIZE = 2, 0.10


def friction_features(model, X) -> list[np.ndarray]:
    """F_a (n, f_a) of every modelled axis: its own friction terms on rows ``X``."""
    lib = model.library
    Xn = model.normalise(X)
    Xs = np.where(np.isfinite(Xn), Xn, 0.0)
    out = []
    for a in model.axes:
        terms = np.asarray(lib.axis_terms(a.axis), dtype=np.int64)
        pos = lib.context_directions(a.axis, terms)[1]
        out.append(lib.evaluate(Xs, terms[pos]))
    return out


def warmup_direction(F, r, traj, w, n_iter=30):
    """(c: per axis (f_a,), s: {trajectory: coordinate}) of r_a ≈ s_k·F_a c_a (ALS,
    axes weighed by ``w``), c of unit weighted norm and s centred on the trajectories."""
    ids = np.unique(traj)
    own = []   # each trajectory's own least-squares friction change, all axes
    for k in ids:
        sel = traj == k
        own.append(np.concatenate([np.linalg.lstsq(Fa[sel], r[sel, a], rcond=None)[0]
                                   * np.sqrt(w[a]) for a, Fa in enumerate(F)]))
    D = np.array(own)
    D -= D.mean(axis=0)
    vec = np.linalg.svd(D, full_matrices=False)[2][0]
    cuts = np.cumsum([0] + [Fa.shape[1] for Fa in F])
    c = [vec[cuts[a]:cuts[a + 1]] / np.sqrt(w[a]) for a in range(len(F))]
    s = {}
    for _ in range(n_iter):
        g = np.column_stack([Fa @ ca for Fa, ca in zip(F, c)])     # (n, A) per unit s
        for k in ids:
            sel = traj == k
            s[k] = float(np.sum(w * (g[sel] * r[sel]).sum(axis=0))
                         / max(np.sum(w * (g[sel] ** 2).sum(axis=0)), 1e-300))
        sk = np.array([s[k] for k in traj])
        c = [np.linalg.lstsq(Fa * sk[:, None], r[:, a], rcond=None)[0]
             for a, Fa in enumerate(F)]
    mean = np.mean(list(s.values()))
    return c, {k: v - mean for k, v in s.items()}


def tracked(r, g, w, lam, state):
    """r − ŝ·g row by row, ŝ = b/N of the forgetting-factor least squares, ``state`` =
    [N, b] carried in and out; each row uses the estimate before its own update."""
    out = np.empty_like(r)
    N, b = state
    gg = (w * g * g).sum(axis=1)
    gr = (w * g * np.where(np.isfinite(r), r, 0.0)).sum(axis=1)
    for i in range(r.shape[0]):
        s = b / N if N > 0 else 0.0
        out[i] = r[i] - s * g[i]
        N, b = lam * N + gg[i], lam * b + gr[i]
    state[:] = [N, b]
    return out


def run_robot(name, motion, args):
    t0 = time.perf_counter()
    bot, rec, truth, model, cfg = development_fit(name, motion, args.cache,
                                                  load_friction=True)
    T = CalibrationConfig().resolved(model.features.dt).window
    scale = np.array([a.y_scale for a in model.axes])
    fit_ids, _ = calibration_split(rec.trajectory_ids(), cfg)
    X, tau, traj = training_matrix(rec.select_trajectories(fit_ids), model.features)
    r = signed_residual(model, X, tau)
    ok = np.isfinite(r).all(axis=1)
    F = [Fa[ok] for Fa in friction_features(model, X)]
    w = 1.0 / np.var(r[ok], axis=0)
    c, s_fit = warmup_direction(F, r[ok], traj[ok], w)
    lam = float(np.exp(-model.features.dt / args.time_constant))
    frec, ftruth = false_alarm_chunk(bot, motion, 0, args.cache)
    ids = frec.trajectory_ids()
    runs = {"untracked": [], "tracked": [], "oracle": []}
    per_traj = []   # (X, tau, g) of each healthy trajectory, in shift order
    state = [0.0, 0.0]
    for k in ids:
        sub = frec.select_trajectories([k])
        Xk, valid = model.features.transform(sub)
        Xk, tk = Xk[valid], model.features.torque(sub)[valid]
        g = np.column_stack([Fa @ ca for Fa, ca in zip(friction_features(model, Xk), c)])
        rk = signed_residual(model, Xk, tk)
        runs["untracked"].append(moving_mean(np.abs(rk), T))
        runs["tracked"].append(moving_mean(np.abs(tracked(rk, g, w, lam, state)), T))
        runs["oracle"].append(moving_mean(OracleModel(
            model.features, scale, robot=bot, payloads=bot.contexts(ftruth, k)).residuals(
            Xk, tk), T))
        per_traj.append((Xk, tk, g, rk))
    rms = {key: np.sqrt(np.mean(np.vstack(v) ** 2, axis=0)) for key, v in runs.items()}
    keep = []   # the fault's M inside it, tracked over untracked
    for j in range(3, len(ids), 4):
        state = [0.0, 0.0]
        for Xk, tk, g, rk in per_traj[:j]:
            tracked(rk, g, w, lam, state)
        Xk, tk, g, _ = per_traj[j]
        tf = tk.copy()
        tf[:, FAULT_AXIS - 1] *= 1.0 + FAULT_SIZE
        rf = signed_residual(model, Xk, tf)
        a = FAULT_AXIS - 1
        keep.append(float(np.median(moving_mean(np.abs(tracked(rf, g, w, lam, state)), T)[:, a])
                          / np.median(moving_mean(np.abs(rf), T)[:, a])))
    out = {"robot": name, "rate_hz": bot.rate_hz, "time_constant_s": args.time_constant,
           "untracked_over_oracle": (rms["untracked"] / rms["oracle"]).tolist(),
           "tracked_over_oracle": (rms["tracked"] / rms["oracle"]).tolist(),
           "fault_kept": keep,
           "fit_coordinates": [s_fit[k] for k in sorted(s_fit)],
           "fit_warmth": [float(truth.warmth[k]) for k in sorted(s_fit)],
           "coordinate_warmth_correlation": float(np.corrcoef(
               [s_fit[k] for k in sorted(s_fit)],
               [truth.warmth[k] for k in sorted(s_fit)])[0, 1]),
           "wall_s": time.perf_counter() - t0}
    log(f"== {name}: untracked {np.round(out['untracked_over_oracle'], 2).tolist()}, "
        f"tracked {np.round(out['tracked_over_oracle'], 2).tolist()}, fault kept "
        f"{np.round(keep, 2).tolist()}, corr(s, warmth) "
        f"{out['coordinate_warmth_correlation']:.2f}")
    return out


def report(results, cmd):
    lines = [f"`{cmd}`", "",
             "Per axis, the RMS of M over the oracle's on the first healthy chunk (20 "
             "trajectories), untracked and with the warm-up tracked (mean over the axes in "
             "brackets); the median M of a 10 % relative fault on axis "
             f"{FAULT_AXIS} over one trajectory, tracked over untracked.", "",
             "| robot (Hz, τ s) | untracked / oracle | tracked / oracle | fault kept | "
             "corr(s_k, warmth) |",
             "|---|---|---|---|---|"]
    for r in results:
        u, t = r["untracked_over_oracle"], r["tracked_over_oracle"]
        lines.append(f"| {r['robot']} ({r['rate_hz']:g}, {r['time_constant_s']:g}) | "
                     + " ".join(f"{v:.2f}" for v in u) + f" [{np.mean(u):.2f}] | "
                     + " ".join(f"{v:.2f}" for v in t) + f" [{np.mean(t):.2f}] | "
                     + " ".join(f"{v:.2f}" for v in r["fault_kept"])
                     + f" | {r['coordinate_warmth_correlation']:.2f} |")
    return "\n".join(lines) + "\n"


def _options(p):
    p.add_argument("--time-constant", type=float, default=300.0)
    return lambda args: (None if args.time_constant > 0
                         else "--time-constant must be positive")


def main():
    diagnostic_main(__doc__, "warmup_tracking_benchmark.py", "warmup_tracking",
                    "ur5-1,panda-1", run_robot, report, _options)


if __name__ == "__main__":
    main()
