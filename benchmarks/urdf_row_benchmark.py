"""The agent's one-row cost of a URDF model, part by part: the warm-up estimate, the
load-friction term, neither.

    python benchmarks/urdf_row_benchmark.py [--robots ur5-1,panda-1] [--rows 2000]

Per DEVELOPMENT arm, the zoo's development fit with today's defaults (the URDF, the
load-dependent friction of docs/modelling.md §2i, the warm-up tracked, §2j) and the
same model without its parts (``warmup=None``, then also ``load_friction=None``: the
polynomials unchanged, only the parts' cost differs). Thread CPU µs of one row as the
agent's pipeline computes it per sample, over ``--rows`` healthy fit rows:
``detection_errors`` with the warm-up estimate carried from row to row (``warmup=``);
the three interleaved, best of ``--rounds``.
Ratios are to the model without either part, in the same process; the process' peak
RSS is printed last. Writes ``benchmarks/out/urdf_row.json``.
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
    """Thread CPU µs per row of the pipeline's residual step on ``model``."""
    state = None if model.warmup is None else model.warmup.state(model.features.dt)
    model.detection_errors(X[:1], tau[:1])   # the residual plan, built once
    t = time.thread_time()
    kw = {} if state is None else {"warmup": state}
    for i in range(X.shape[0]):
        model.detection_errors(X[i:i + 1], tau[i:i + 1], **kw)
    return (time.thread_time() - t) / X.shape[0] * 1e6


def main():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--robots", default="ur5-1,panda-1")
    p.add_argument("--rows", type=int, default=2000)
    p.add_argument("--rounds", type=int, default=3)
    p.add_argument("--cache", default=str(OUT / "zoo_cache"))
    args = p.parse_args()
    rows = []
    for name, motion in development_robots(args.robots, "urdf_row_benchmark"):
        _, rec, _, model, _ = development_fit(name, motion, args.cache,
                                              load_friction=True, warmup_tracking=True)
        if model.warmup is None:
            raise SystemExit(f"urdf_row_benchmark: {name}'s fit does not track the "
                             f"warm-up ({model.metadata['warmup'].get('reason')})")
        parts = {"default": model,
                 "no warm-up": dataclasses.replace(model, warmup=None),
                 "neither": dataclasses.replace(model, warmup=None, load_friction=None)}
        X, valid = model.features.transform(rec)
        X, tau = X[valid][:args.rows], model.features.torque(rec)[valid][
            :args.rows]
        best = dict.fromkeys(parts, float("inf"))
        for _ in range(args.rounds):
            for key, m in parts.items():
                best[key] = min(best[key], per_row_us(m, X, tau))
        rows.append({"robot": name, "axes": model.n_axes,
                     **{f"{k}_us": v for k, v in best.items()},
                     **{f"{k}_ratio": v / best["neither"] for k, v in best.items()}})
        log(f"== {name}: {rows[-1]}")
    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024 ** 2
    print(table(["robot", "axes", "default µs", "no warm-up µs", "neither µs",
                 "default / neither", "no warm-up / neither"],
                [[r["robot"], r["axes"], f"{r['default_us']:.0f}",
                  f"{r['no warm-up_us']:.0f}", f"{r['neither_us']:.0f}",
                  f"{r['default_ratio']:.3f}", f"{r['no warm-up_ratio']:.3f}"]
                 for r in rows]))
    print(f"peak RSS {rss:.2f} GB")
    save_json("urdf_row.json", {"machine": machine(), "rows": rows, "peak_rss_gb": rss})


if __name__ == "__main__":
    main()
