"""The automatic derivative half width against the simulators' exact q̈.

    python benchmarks/derivative_auto_benchmark.py [--robots NAME,...] [--tag T]

For the built-in SCARA and each DEVELOPMENT robot of the zoo (the fit recording's size
and seed of ``zoo_benchmark.py``): the half width h that
:func:`pwmp.models.core.derivative_window.auto_half_width` picks from the quantised
positions alone, the h whose q̈ is truly nearest the simulator's exact q̈ (same
joint criterion: Σ_axes MSE_a(h) / min MSE_a), and the relative q̈ error
Σ_axes MSE_a(h)/min MSE_a / n_axes at the picked h, at today's fixed h = 3 and at the
true best (1 = every axis at its own best). Output benchmarks/out/derivative_auto{tag}.{md,json}.
"""

from __future__ import annotations

import argparse
import sys

import numpy as np
from _common import OUT, log, save_json
from pwmp.models.core.derivative_window import MAX_HALF_S, auto_half_width
from pwmp.models.core.features import apply_stencil, savgol_stencils
from pwmp.models.sim.simulate import simulate_with_truth
from pwmp.models.sim.zoo import robot
from zoo_robots import DEVELOPMENT, SEEDS


def true_mse(q, traj, qdd, dt, hs, polyorder=3):
    """MSE of the order-``polyorder`` SG q̈ against the exact q̈, per h and axis."""
    out = np.zeros((len(hs), q.shape[1]))
    for i, h in enumerate(hs):
        c2 = savgol_stencils(int(h), polyorder)[1] / dt ** 2
        err, n = 0.0, 0
        for k in np.unique(traj):
            m = traj == k
            est = apply_stencil(q[m], c2)
            if not est.shape[0]:
                continue
            err = err + np.sum((est - qdd[m][h:h + est.shape[0]]) ** 2, axis=0)
            n += est.shape[0]
        out[i] = err / max(n, 1)
    return out


def recordings(names):
    if "builtin" in names:
        rec, truth = simulate_with_truth(20, 30.0, seed=1)
        yield "built-in SCARA", rec, truth.qdd, 1.0 / 250.0
    for name in names:
        if name == "builtin":
            continue
        bot = robot(name)
        dur = float(np.clip(6000 / bot.rate_hz, 6.0, 30.0))   # the full protocol's size
        rec, truth = bot.simulate(16, dur, seed=SEEDS["fit"])
        yield name, rec, truth.qdd, 1.0 / bot.rate_hz


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--robots", default="builtin," + ",".join(n for n, _ in DEVELOPMENT))
    p.add_argument("--max-half-s", type=float, default=MAX_HALF_S,
                   help=f"longest half width searched, s (default {MAX_HALF_S})")
    p.add_argument("--tag", default="")
    args = p.parse_args()
    rows = []
    for name, rec, qdd, dt in recordings([r for r in args.robots.split(",") if r]):
        h_auto = auto_half_width(rec.q, rec.trajectory, dt, max_half_s=args.max_half_s)
        hs = np.arange(2, max(3, round(args.max_half_s / dt)) + 1)
        mse = true_mse(rec.q, rec.trajectory, qdd, dt, hs)
        rel = (mse / mse.min(axis=0)).mean(axis=1)
        best = int(hs[np.argmin(rel)])

        def at(h):
            return float(rel[list(hs).index(h)]) if h in hs else float("nan")
        rows.append({"robot": name, "rate_hz": 1.0 / dt, "h_auto": h_auto, "h_best": best,
                     "rel_auto": at(h_auto), "rel_h3": at(3), "rel_best": at(best)})
        log(f"{name}: auto h {h_auto}, true best {best}")
    lines = ["# Automatic derivative half width against the exact q̈", "",
             "`python benchmarks/derivative_auto_benchmark.py " + " ".join(sys.argv[1:])
             + "`: relative q̈ error = mean over axes of MSE_a(h) / min_h MSE_a "
             "(1 = every axis at its own best h)", "",
             "| robot | Hz | auto h (ms window) | true best h | rel. error at auto | at h = 3 "
             "| at true best |", "|---|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r['robot']} | {r['rate_hz']:g} | {r['h_auto']} "
                     f"({2e3 * r['h_auto'] / r['rate_hz']:.0f}) | {r['h_best']} | "
                     f"{r['rel_auto']:.2f} | {r['rel_h3']:.2f} | {r['rel_best']:.2f} |")
    text = "\n".join(lines) + "\n"
    print(text)
    (OUT / f"derivative_auto{args.tag}.md").write_text(text)
    save_json(f"derivative_auto{args.tag}.json", {"argv": sys.argv[1:], "rows": rows})
    return 0


if __name__ == "__main__":
    sys.exit(main())
