"""The agent's one-row cost of a URDF model with and without its load-friction term.

    python benchmarks/load_friction_row_benchmark.py [--robots ur5-1,panda-1] [--rows 2000]

Per DEVELOPMENT arm, the zoo's development fit with today's defaults (the URDF, the
load-dependent friction of docs/modelling.md §2i) and the same model with the term
removed (``load_friction=None``: the polynomials unchanged, only the term's cost
differs): thread CPU µs of ``detection_errors`` on one row, as the agent calls it per
sample, over ``--rows`` healthy fit rows, the two interleaved, best of ``--rounds``.
``ratio`` is with / without, in the same process; the process' peak RSS is printed last.
Writes ``benchmarks/out/load_friction_row.json``.
"""

from __future__ import annotations

import argparse
import dataclasses
import resource
import time

from _common import OUT, log, machine, save_json, table
from eta_rules_benchmark import development_robots
from zoo_dev_fit import development_fit


def per_row_us(model, X, tau) -> float:
    model.detection_errors(X[:1], tau[:1])   # the residual plan, built once
    t = time.thread_time()
    for i in range(X.shape[0]):
        model.detection_errors(X[i:i + 1], tau[i:i + 1])
    return (time.thread_time() - t) / X.shape[0] * 1e6


def main():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--robots", default="ur5-1,panda-1")
    p.add_argument("--rows", type=int, default=2000)
    p.add_argument("--rounds", type=int, default=3)
    p.add_argument("--cache", default=str(OUT / "zoo_cache"))
    args = p.parse_args()
    rows = []
    for name, motion in development_robots(args.robots, "load_friction_row_benchmark"):
        _, rec, _, model, _ = development_fit(name, motion, args.cache,
                                              load_friction=True)
        bare = dataclasses.replace(model, load_friction=None)
        X, valid = model.features.transform(rec)
        X, tau = X[valid][:args.rows], model.features.torque(rec)[valid][:args.rows]
        best = {"with": float("inf"), "without": float("inf")}
        for _ in range(args.rounds):
            best["with"] = min(best["with"], per_row_us(model, X, tau))
            best["without"] = min(best["without"], per_row_us(bare, X, tau))
        rows.append({"robot": name, "axes": model.n_axes, "with_us": best["with"],
                     "without_us": best["without"],
                     "ratio": best["with"] / best["without"]})
        log(f"== {name}: {rows[-1]}")
    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024 ** 2
    print(table(["robot", "axes", "with µs", "without µs", "ratio"],
                [[r["robot"], r["axes"], f"{r['with_us']:.0f}", f"{r['without_us']:.0f}",
                  f"{r['ratio']:.3f}"] for r in rows]))
    print(f"peak RSS {rss:.2f} GB")
    save_json("load_friction_row.json", {"machine": machine(), "rows": rows,
                                         "peak_rss_gb": rss})


if __name__ == "__main__":
    main()
