"""Would a slow, online estimate of the drives' warm-up close the gap it leaves? (issue 12)

    python benchmarks/warmup_tracking_benchmark.py [--robots ur5-1,panda-1]
        [--time-constant 300] [--tag T]

``what_if_benchmark.py`` says that on the one-tool development arms the friction's
warm-up is, beside the load friction, what separates the model from the oracle. This
measures the product's answer, ``FitConfig.warmup_tracking``
(:mod:`pwmp.models.core.warmup`, :mod:`pwmp.models.fit.warmup`), per DEVELOPMENT arm:

1. The zoo's development fit with the load friction and the warm-up tracked
   (``zoo_dev_fit``, time constant ``--time-constant`` s): its direction c_a over each
   axis' own friction features, from the polynomial-fit trajectories, and the fit's
   decision (its gain on the calibration trajectories).
2. Online, on the zoo's first healthy false-alarm chunk (20 trajectories in shift
   order): the model's estimate carried across the trajectories as the agent's would
   be, each row corrected with the estimate before its own update
   (``PwmpModel.candidate_errors(..., warmup=state)``).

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
from pwmp.models.core.warmup import WARMUP_TIME_CONSTANT_S
from pwmp.models.sim.oracle import OracleModel
from zoo_dev_fit import development_fit, false_alarm_chunk, moving_mean, diagnostic_main
from zoo_episodes import calibration_split

FAULT_AXIS, FAULT_SIZE = 2, 0.10


def tracked_residuals(model, X, tau, state):
    """e of eq. (5) per axis (n, A) with the warm-up estimate ``state`` carried on."""
    return np.column_stack([c[:, 0] for c in model.candidate_errors(X, tau, warmup=state)])


def run_robot(name, motion, args):
    t0 = time.perf_counter()
    bot, rec, truth, model, cfg = development_fit(
        name, motion, args.cache, load_friction=True, warmup_tracking=True,
        warmup_time_constant_s=args.time_constant)
    meta = model.metadata["warmup"]
    out = {"robot": name, "rate_hz": bot.rate_hz, "time_constant_s": args.time_constant,
           "fit": {k: v for k, v in meta.items() if k != "fit_coordinates"}}
    if model.warmup is None:
        log(f"== {name}: not tracked: {meta['reason']}")
        return out | {"wall_s": time.perf_counter() - t0}
    T = CalibrationConfig().resolved(model.features.dt).window
    scale = np.array([a.y_scale for a in model.axes])
    frec, ftruth = false_alarm_chunk(bot, motion, 0, args.cache)
    ids = frec.trajectory_ids()
    runs = {"untracked": [], "tracked": [], "oracle": []}
    per_traj = []   # (X, τ, the estimate at its start) of each trajectory, shift order
    state = model.warmup.state(model.features.dt)
    for k in ids:
        sub = frec.select_trajectories([k])
        Xk, valid = model.features.transform(sub)
        Xk, tk = Xk[valid], model.features.torque(sub)[valid]
        per_traj.append((Xk, tk, state.copy()))
        runs["untracked"].append(moving_mean(model.residuals(Xk, tk), T))
        runs["tracked"].append(moving_mean(tracked_residuals(model, Xk, tk, state), T))
        runs["oracle"].append(moving_mean(OracleModel(
            model.features, scale, robot=bot, payloads=bot.contexts(ftruth, k)).residuals(
            Xk, tk), T))
    rms = {key: np.sqrt(np.mean(np.vstack(v) ** 2, axis=0)) for key, v in runs.items()}
    keep = []   # the fault's M inside it, tracked over untracked
    a = FAULT_AXIS - 1
    for Xk, tk, start in per_traj[3::4]:
        tf = tk.copy()
        tf[:, a] *= 1.0 + FAULT_SIZE
        seen = tracked_residuals(model, Xk, tf, start.copy())
        keep.append(float(np.median(moving_mean(seen, T)[:, a])
                          / np.median(moving_mean(model.residuals(Xk, tf), T)[:, a])))
    fit_ids, _ = calibration_split(rec.trajectory_ids(), cfg)
    kept = [k for k in fit_ids if k not in meta["trimmed_trajectories"]]
    warmth = [float(truth.warmth[k]) for k in kept]
    out.update({
        "untracked_over_oracle": (rms["untracked"] / rms["oracle"]).tolist(),
        "tracked_over_oracle": (rms["tracked"] / rms["oracle"]).tolist(),
        "fault_kept": keep, "fit_coordinates": meta["fit_coordinates"],
        "fit_warmth": warmth,
        "coordinate_warmth_correlation": float(np.corrcoef(meta["fit_coordinates"],
                                                           warmth)[0, 1]),
        "wall_s": time.perf_counter() - t0})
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
        if "tracked_over_oracle" not in r:
            lines.append(f"| {r['robot']} ({r['rate_hz']:g}, {r['time_constant_s']:g}) | "
                         f"not tracked: {r['fit']['reason']} | | | |")
            continue
        u, t = r["untracked_over_oracle"], r["tracked_over_oracle"]
        lines.append(f"| {r['robot']} ({r['rate_hz']:g}, {r['time_constant_s']:g}) | "
                     + " ".join(f"{v:.2f}" for v in u) + f" [{np.mean(u):.2f}] | "
                     + " ".join(f"{v:.2f}" for v in t) + f" [{np.mean(t):.2f}] | "
                     + " ".join(f"{v:.2f}" for v in r["fault_kept"])
                     + f" | {r['coordinate_warmth_correlation']:.2f} |")
    return "\n".join(lines) + "\n"


def _options(p):
    p.add_argument("--time-constant", type=float, default=WARMUP_TIME_CONSTANT_S)
    return lambda args: (None if args.time_constant > 0
                         else "--time-constant must be positive")


def main():
    diagnostic_main(__doc__, "warmup_tracking_benchmark.py", "warmup_tracking",
                    "ur5-1,panda-1", run_robot, report, _options)


if __name__ == "__main__":
    main()
