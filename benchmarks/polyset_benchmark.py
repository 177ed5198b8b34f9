"""n_m against hidden contexts, coverage, held-out M95 and sensitivity, per fit variant.

    python benchmarks/polyset_benchmark.py [--robots scara,scara-1,...] [--variants ...]

For each DEVELOPMENT robot of the zoo (benchmarks/zoo_robots.py) and the built-in SCARA:
simulate a fit recording (seed SEEDS["fit"]) and a healthy test one (SEEDS["test"]),
fit every variant (FitConfig overrides, no η calibration: only the polynomial set is
judged), and print per axis the number of polynomials n_m beside the number of hidden
contexts of the fit data, the share of training rows the fit leaves unexplained
(FitInfo.remaining), the final th, the held-out M95 and the sensitivity of
:func:`pwmp.models.fit.evaluate.evaluate` (mean e with a 10 % relative fault over mean
e). Variants: ``paper`` (no coverage rule, no consolidation: the fit before issue 12),
``coverage`` (coverage rule only), ``default`` (FitConfig()). Output: a table on stdout
and benchmarks/out/polyset_benchmark.json.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from zoo_robots import DEVELOPMENT, SEEDS  # noqa: E402

from pwmp.models.core.records import fitted_th  # noqa: E402
from pwmp.models.fit.evaluate import evaluate  # noqa: E402
from pwmp.models.fit.fitting import FitConfig, fit_model  # noqa: E402
from pwmp.models.sim.zoo import robot  # noqa: E402

VARIANTS = {
    "paper": {"coverage_target": 0.0, "consolidate": False},
    "coverage": {"consolidate": False},
    "default": {},
}


def n_contexts(bot, truth, rec) -> int:
    """Distinct hidden contexts of a recording (payload, tool; warmth ignored)."""
    seen = set()
    for tid in rec.trajectory_ids():
        for c in bot.contexts(truth, int(tid)):
            seen.add(c[:2] if isinstance(c, tuple) else c)
    return len(seen)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--robots", default="scara," + ",".join(n for n, _ in DEVELOPMENT))
    p.add_argument("--variants", default=",".join(VARIANTS))
    p.add_argument("--fit-trajectories", type=int, default=8)
    p.add_argument("--test-trajectories", type=int, default=3)
    p.add_argument("--rows-per-trajectory", type=int, default=1500)
    p.add_argument("--out", default=str(Path(__file__).resolve().parent / "out"
                                        / "polyset_benchmark.json"))
    args = p.parse_args(argv)
    motions = dict(DEVELOPMENT)
    rows = []
    head = (f"{'robot':>8} {'variant':>9} {'axis':>4} {'ctx':>4} {'n_m':>4} "
            f"{'left %':>7} {'th':>5} {'M95':>7} {'sens':>6} {'fit s':>6}")
    print(head)
    print("-" * len(head))
    for name in args.robots.split(","):
        bot = robot(name)
        motion = motions.get(name)
        dur = args.rows_per_trajectory / bot.rate_hz
        fit_rec, fit_truth = bot.simulate(args.fit_trajectories, dur, SEEDS["fit"],
                                          motion=motion)
        test_rec, _ = bot.simulate(args.test_trajectories, dur, SEEDS["test"],
                                   motion=motion)
        ctx = n_contexts(bot, fit_truth, fit_rec)
        for var in args.variants.split(","):
            cfg = FitConfig(axis_kinds=bot.axis_kinds, **VARIANTS[var])
            t0 = time.perf_counter()
            model = fit_model(fit_rec, cfg)
            wall = time.perf_counter() - t0
            rep = evaluate(model, test_rec)["axes"]
            for a in model.axes:
                s = rep[str(a.axis)]
                left = (100.0 * a.fit.remaining / a.fit.n_train
                        if a.fit.n_train else float("nan"))
                th = fitted_th(model, a.axis)
                row = {"robot": name, "variant": var, "axis": a.axis, "contexts": ctx,
                       "n_m": a.n_models, "left_pct": left, "th": th,
                       "m95": s["percentiles"]["95"], "sensitivity": s["sensitivity"],
                       "fit_wall_s": wall}
                rows.append(row)
                print(f"{name:>8} {var:>9} {a.axis:>4} {ctx:>4} {a.n_models:>4} "
                      f"{left:>7.1f} {th:>5.3g} {row['m95']:>7.3f} "
                      f"{row['sensitivity']:>6.2f} {wall:>6.1f}", flush=True)
        Path(args.out).parent.mkdir(parents=True, exist_ok=True)  # after each robot
        Path(args.out).write_text(json.dumps({"args": vars(args), "rows": rows},
                                             indent=1))
    print(f"written {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
