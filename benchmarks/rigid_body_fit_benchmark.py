"""The rigid-body library against the manipulator library on a development arm.

    python benchmarks/rigid_body_fit_benchmark.py [--robot ur5-1] [--configs A,B] [--sizes all|full] [--tag T]

Fits ``fit_model(rec, FitConfig())`` (manipulator library),
``FitConfig(library="rigid_body", urdf=<the arm's URDF>)`` in mode ``"merged"`` and in
mode ``"clustered"`` (:mod:`pwmp.models.fit.contexts`) with ``context_terms`` ``"all"``,
``"payload"`` and ``"continuous"`` (the default, :mod:`pwmp.models.fit.payload_range`)
on the zoo robot's covering
fit recording (``zoo_robots.fit_contexts``, seed 11) at two sizes, 8 trajectories of
3 000 rows and 16 of 6 000 (the protocol's cut-down and full fit sizes), and scores
each on 3 held-out healthy trajectories (seed 12): held-out M95 of eq. (22) and the
sensitivity to a 10 % torque error per axis (:func:`pwmp.models.fit.evaluate.evaluate`;
the exact dynamics' figures on these robots are the zoo benchmark's oracle rows). Then the
CPU cost per sample of ``RobotPipeline.update`` for both models (the larger fit), one
sample a call and 25 a call, as a ratio to the manipulator model's. A DEVELOPMENT
robot only (``benchmarks/zoo_robots.py``). Writes
``benchmarks/out/rigid_body_fit{tag}.{md,json}``.
"""

from __future__ import annotations

import argparse
import time
import warnings

import numpy as np
from _common import OUT, log, machine, save_json, table
from zoo_robots import DEVELOPMENT, SEEDS, fit_contexts, with_kinematics

SIZES = ((8, 3000), (16, 6000))
N_TEST = 3


#: the fits compared: (row name, library, FitConfig fields)
CONFIGS = (("manipulator", "manipulator", {"mode": "merged"}),
           ("rigid_body", "rigid_body", {"mode": "merged"}),
           ("rigid_body clustered all", "rigid_body",
            {"mode": "clustered", "context_terms": "all"}),
           ("rigid_body clustered payload", "rigid_body",
            {"mode": "clustered", "context_terms": "payload"}),
           ("rigid_body clustered continuous", "rigid_body",
            {"mode": "clustered", "context_terms": "continuous"}))


def _fit(bot, rec, library, fields):
    import dataclasses

    from pwmp.models.core.calibration import calibrate_model
    from pwmp.models.fit.fitting import FitConfig, fit_model

    cfg = FitConfig() if library == "manipulator" else with_kinematics(FitConfig(), bot)
    cfg = dataclasses.replace(cfg, **fields)
    t0 = time.perf_counter()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")   # thin-data warnings: the sizes are the point
        model = fit_model(rec, cfg, calibrate=calibrate_model)
    return model, time.perf_counter() - t0


def _scores(model, test):
    from pwmp.models.fit.evaluate import evaluate

    ev = evaluate(model, test, baselines=False)["axes"]
    keys = sorted(ev, key=int)
    return ([ev[k]["percentiles"]["95"] for k in keys],
            [ev[k].get("sensitivity", float("nan")) for k in keys])


def _row_cost(model, test, batch: int, n: int) -> float:
    from pwmp.models.core.pipeline import RobotPipeline

    p = RobotPipeline(model)
    t0 = time.process_time()
    for i in range(0, n, batch):
        p.update(test.t[i:i + batch], test.q[i:i + batch], test.tau[i:i + batch])
    return (time.process_time() - t0) / n * 1e6


def main():
    from pwmp.models.sim.zoo import robot

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--robot", default="ur5-1", help="a DEVELOPMENT arm (default ur5-1)")
    ap.add_argument("--motion", default=None,
                    help="motion style(s) (default: the DEVELOPMENT list's for the robot)")
    ap.add_argument("--tag", default="")
    ap.add_argument("--configs", default=",".join(c[0] for c in CONFIGS),
                    help="comma list of the fits to run (default: all; the first is the "
                         "cost baseline)")
    ap.add_argument("--sizes", default="all", choices=("all", "full"),
                    help="both fit sizes, or the full one only")
    args = ap.parse_args()
    chosen = args.configs.split(",")
    configs = [c for name in chosen for c in CONFIGS if c[0] == name]
    if len(configs) != len(chosen):
        raise SystemExit(f"rigid_body_fit_benchmark: --configs takes "
                         f"{', '.join(c[0] for c in CONFIGS)}")
    motions = dict(DEVELOPMENT)
    names = list(motions)
    if args.robot not in names or args.robot.startswith("scara"):
        raise SystemExit(f"rigid_body_fit_benchmark: {args.robot!r} is not a development "
                         f"arm ({', '.join(n for n in names if not n.startswith('scara'))})")
    bot = robot(args.robot)
    runs, rows, models = [], [], {}
    for n_fit, n_rows in SIZES if args.sizes == "all" else SIZES[-1:]:
        dur = float(np.clip(n_rows / bot.rate_hz, 6, 30))
        motion = args.motion or motions[args.robot]
        fit = bot.simulate(n_fit, dur, SEEDS["fit"], motion=motion,
                           contexts=fit_contexts(bot, n_fit))[0]
        test = bot.simulate(N_TEST, dur, SEEDS["test"], motion=motion)[0]
        for library, lib, fields in configs:
            log(f"{args.robot}: {n_fit} x {dur:g} s, {library}")
            model, wall = _fit(bot, fit, lib, fields)
            m95, sens = _scores(model, test)
            models[library] = (model, test)
            r = {"fit": f"{n_fit} x {dur:g} s", "library": library, "wall_s": wall,
                 "n_m": [a.n_models for a in model.axes], "m95": m95, "sensitivity": sens}
            runs.append(r)
            rows.append([r["fit"], library, "/".join(map(str, r["n_m"])),
                         " ".join(f"{v:.3f}" for v in m95),
                         " ".join(f"{v:.2f}" for v in sens), round(wall, 1)])
    cost = {}
    for library, (model, test) in models.items():
        cost[library] = {b: _row_cost(model, test, b, n)
                         for b, n in ((1, 1000), (25, 2500))}
    base = cost[configs[0][0]]
    crow = [[lib, *(f"{c[b]:.0f} ({c[b] / base[b]:.2f})" for b in (1, 25))]
            for lib, c in cost.items()]
    text = (f"{args.robot} ({args.motion or motions[args.robot]}): held-out M95 (eq. 22) and sensitivity per axis\n\n"
            + table(["fit", "library", "n_m", "held-out M95 per axis",
                     "sensitivity per axis", "fit wall s"], rows)
            + f"\n\nRobotPipeline.update CPU µs per sample (ratio to {configs[0][0]}), larger fit\n\n"
            + table(["library", "1 sample a call", "25 samples a call"], crow) + "\n")
    print(text)
    OUT.mkdir(parents=True, exist_ok=True)
    (OUT / f"rigid_body_fit{args.tag}.md").write_text("```\n" + text + "```\n")
    save_json(f"rigid_body_fit{args.tag}.json",
              {"machine": machine(), "robot": args.robot,
               "motion": args.motion or motions[args.robot], "runs": runs,
               "row_cost_us": cost})


if __name__ == "__main__":
    main()
