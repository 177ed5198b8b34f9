"""Fitting modes side by side: the paper's literal Algorithm 1, the grown and merged modes.

Same training/test data and seed in one run; per configuration and th, the held-out
table of `pwmp evaluate` (percentiles of eq. 22, trivial eq. 6, MAE, MSE, sensitivity),
then the oracle (exact dynamics, min over the hidden payloads) as the physical limit.

    python benchmarks/modes_benchmark.py [--quick]
"""

from __future__ import annotations

import argparse
import sys
import time

import numpy as np

from pwmp.models.core.calibration import calibrate_model
from pwmp.models.fit.evaluate import evaluate, format_table, model_inputs
from pwmp.models.fit.fitting import FitConfig, fit_model
from pwmp.models.sim.simulate import PAYLOADS_KG, ScaraRobot, oracle_residual, simulate

CONFIGS = {
    "paper literal (monomial, cube)": dict(
        library="monomial", mode="literal", neighbourhood="cube", domains=False,
        n_grow=8, max_fit_rows=3000, max_terms=40),
    "grown, monomial, cube, box domains": dict(
        library="monomial", mode="grown", neighbourhood="cube", domains=True,
        n_grow=8, max_fit_rows=3000, max_terms=40),
    "grown, manipulator, time window": dict(mode="grown", max_terms=40),
    "merged trajectories, manipulator (default)": dict(),
}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--quick", action="store_true", help="small data, one th")
    args = p.parse_args(argv)
    n_train, n_test, ths = (6, 4, (0.3,)) if args.quick else (20, 20, (0.1, 0.3))
    train = simulate(n_train, 30.0, seed=1)
    test = simulate(n_test, 30.0, seed=2)
    model = None
    for name, kw in CONFIGS.items():
        for th in ths:
            print(f"fitting {name}, th={th}", file=sys.stderr, flush=True)
            t0 = time.perf_counter()
            model = fit_model(train, FitConfig(th=th, axis_kinds="RRPR", **kw),
                              calibrate=calibrate_model)
            wall = time.perf_counter() - t0
            print(f"== {name}  th={th}  fit wall {wall:.1f} s")
            print(format_table(evaluate(model, test)), flush=True)
    X, tau, _ = model_inputs(model, test)
    robot = ScaraRobot()
    base = oracle_residual(robot, X, tau)
    faulty = oracle_residual(robot, X, 1.1 * tau, PAYLOADS_KG)
    for a in range(4):
        med = np.median(np.abs(tau[:, a]))
        print(f"oracle axis {a + 1}: M95 {np.percentile(base[:, a], 95) / med:.3f} "
              f"sensitivity {faulty[:, a].mean() / base[:, a].mean():.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
