"""Per-axis training domain: a joint turned beyond its training range (issue 12).

    python benchmarks/domain_benchmark.py [--quick] [--robots scara,ur5-1]

Per robot: fit with the defaults on the zoo's fit recordings (``zoo_robots.SEEDS``,
the zoo benchmark's sizes), then take its healthy test recordings and turn one joint
(SCARA: joint 1, about the vertical, which leaves the dynamics unchanged; an arm: the
flange, joint 6) by ``--shift`` rad, beyond its training range, the torque recomputed
from the exact dynamics. Printed per axis: whether that joint bounds the axis' domain
(``domain_features``), the share of test rows and of runs out of domain with the
global box (every feature, as before) and with the axis' own domain, the alarm
intervals per axis before and after the turn, and, on the axes the joint no longer
bounds, RMS(e_turned − e) / RMS(e) over the rows both have. Output:
benchmarks/out/domain{--tag}.json; see docs/agent.md, "Not monitored".
"""

from __future__ import annotations

import argparse
import time
from collections import Counter
from dataclasses import replace

import numpy as np
from _common import log, machine, save_json, table
from zoo_robots import SEEDS

from pwmp.models.core.calibration import calibrate_model
from pwmp.models.core.pipeline import detect_recording
from pwmp.models.fit.fitting import FitConfig, fit_model
from pwmp.models.sim.zoo import robot

#: robot -> (motion, joint turned, 1-based)
ROBOTS = {"scara": (None, 1), "scara-1": (None, 1), "ur5-1": ("pick-place", 6)}


def exact_torque(bot, truth, q):
    """Noise-free torque at joint positions ``q`` (truth's velocities, accelerations
    and hidden contexts)."""
    if hasattr(bot, "effects"):              # an arm: contexts per row
        ctx = (truth.payload_kg, truth.tool, truth.warmth[truth.trajectory])
        return bot.inverse_dynamics(q, truth.qd, truth.qdd, ctx)
    out = np.empty_like(truth.tau_clean)
    for p in np.unique(truth.payload_kg):    # the SCARA: one payload per call
        sel = truth.payload_kg == p
        out[sel] = bot.inverse_dynamics(q[sel], truth.qd[sel], truth.qdd[sel], p)
    return out


def turned(bot, rec, truth, joint, shift):
    q_true = truth.q.copy()
    q_true[:, joint - 1] += shift
    dtau = exact_torque(bot, truth, q_true) - exact_torque(bot, truth, truth.q)
    q = rec.q.copy()
    q[:, joint - 1] += shift
    return replace(rec, q=q, tau=rec.tau + dtau), float(np.abs(dtau).max())


def domain_shares(model, rec):
    X, valid = model.features.transform(rec)
    Xn = model.normalise(X[valid])
    traj = rec.trajectory[valid]

    def runs(ok):
        return int(sum(bool((~ok[traj == k]).any()) for k in np.unique(traj)))
    box = model.in_training_domain(Xn)
    per = {a.axis: model.in_axis_domain(Xn, a) for a in model.axes if a.n_models}
    return ({"rows": float(1 - box.mean()), "runs": runs(box)},
            {ax: {"rows": float(1 - ok.mean()), "runs": runs(ok)}
             for ax, ok in per.items()}, int(np.unique(traj).size))


def alarms_per_axis(model, rec):
    report, *_ = detect_recording(model, rec)
    return Counter(iv["axis"] for iv in report["alarms"]), report


def residual_change(model, rec, rec2):
    X, v = model.features.transform(rec)
    X2, _ = model.features.transform(rec2)
    e = model.residuals(X[v], rec.tau[v])
    e2 = model.residuals(X2[v], rec2.tau[v])
    out = []
    for k in range(e.shape[1]):
        both = np.isfinite(e[:, k]) & np.isfinite(e2[:, k])
        out.append(float(np.sqrt(np.mean((e2[both, k] - e[both, k]) ** 2))
                         / np.sqrt(np.mean(e[both, k] ** 2))) if both.any() else None)
    return out


def run_robot(name, args):
    motion, joint = ROBOTS[name]
    bot = robot(name)
    dur = float(np.clip((1500 if args.quick else 6000) / bot.rate_hz, 6.0, 30.0))
    n_fit = 6 if args.quick else 16
    fit_rec, _ = bot.simulate(n_fit, dur, SEEDS["fit"], motion=motion)
    test_rec, truth = bot.simulate(args.test_runs, dur, SEEDS["test"], motion=motion)
    t0 = time.perf_counter()
    model = fit_model(fit_rec, FitConfig(), calibrate=calibrate_model)
    fit_s = time.perf_counter() - t0
    rec2, max_dtau = turned(bot, test_rec, truth, joint, args.shift)
    col = joint - 1
    bounds = {a.axis: col in (a.domain_features or ()) for a in model.axes if a.n_models}
    box0, per0, n_runs = domain_shares(model, test_rec)
    box1, per1, _ = domain_shares(model, rec2)
    al0, _ = alarms_per_axis(model, test_rec)
    al1, rep1 = alarms_per_axis(model, rec2)
    de = residual_change(model, test_rec, rec2)
    q_lo, q_hi = fit_rec.q[:, col].min(), fit_rec.q[:, col].max()
    log(f"== {name}: {n_fit} x {dur:g} s fit in {fit_s:.0f} s; joint {joint} trained "
        f"{q_lo:.2f}..{q_hi:.2f} rad, turned by {args.shift:g} rad (max |Δτ| "
        f"{max_dtau:.3g} N·m); {n_runs} test runs; global box: "
        f"{100 * box1['rows']:.1f} % rows, {box1['runs']} runs out of domain")
    rows = []
    for k, a in enumerate(model.axes):
        if not a.n_models:
            continue
        rows.append((a.axis, "yes" if bounds[a.axis] else "no",
                     f"{100 * per0[a.axis]['rows']:.1f}", f"{100 * per1[a.axis]['rows']:.1f}",
                     per1[a.axis]["runs"], al0.get(a.axis, 0), al1.get(a.axis, 0),
                     "-" if bounds[a.axis] or de[k] is None else f"{de[k]:.3g}"))
    print(f"\n{name}: joint {joint} turned by {args.shift:g} rad; global box "
          f"{100 * box1['rows']:.1f} % rows / {box1['runs']} of {n_runs} runs out")
    print(table(["axis", f"q{joint} bounds", "out % before", "out % turned",
                 "runs out", "alarms before", "alarms turned", "RMS Δe / RMS e"], rows))
    return {"robot": name, "joint": joint, "shift_rad": args.shift, "fit_s": fit_s,
            "fit_runs": n_fit, "trajectory_s": dur, "test_runs": n_runs,
            "joint_trained_rad": [float(q_lo), float(q_hi)], "max_dtau": max_dtau,
            "global_box": {"before": box0, "turned": box1},
            "axes": {str(r[0]): dict(zip(
                ["bounds", "out_pct_before", "out_pct_turned", "runs_out_turned",
                 "alarms_before", "alarms_turned", "rms_de_over_rms_e"], r[1:]))
                for r in rows},
            "domain_features": [a.domain_features for a in model.axes],
            "not_monitored_share_turned": rep1["not_monitored_share"]}


def main():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--quick", action="store_true", help="6 short fit runs")
    p.add_argument("--robots", default="scara,ur5-1",
                   help=f"comma list of {', '.join(ROBOTS)}")
    p.add_argument("--shift", type=float, default=1.5, help="turn, rad (default 1.5)")
    p.add_argument("--test-runs", type=int, default=11, help="test runs (default 11)")
    p.add_argument("--tag", default="")
    args = p.parse_args()
    res = [run_robot(name, args) for name in args.robots.split(",")]
    path = save_json(f"domain{args.tag}.json", {"machine": machine(), "args": vars(args),
                                                "robots": res})
    log(f"written {path}")


if __name__ == "__main__":
    main()
