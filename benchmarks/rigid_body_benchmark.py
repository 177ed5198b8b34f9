"""Time and memory of the rigid-body library's ``base()`` against the manipulator one's.

    python benchmarks/rigid_body_benchmark.py [--rows 160000] [--arms ur5,panda,xarm7]

For each arm (:data:`pwmp.models.sim.arms.ARMS`, URDF from example-robot-data): the
:class:`~pwmp.models.core.rigid_body.RigidBodyLibrary` of its chain (default settings)
and the :class:`~pwmp.models.core.library.ManipulatorLibrary` (degree 3, the fit's
library) on the same ``--rows`` normalised rows (q̇, q̈ and q within the
normalisation), in the same process: best wall time of ``--rounds`` calls of
``base()``, the peak of memory numpy allocated during one call (tracemalloc) beside
the output array's size, the kept regressor columns per axis, and the best time of
``base_ones`` on one row (the agent's one-sample path, µs). ``ratio`` is rigid-body
time over manipulator time. The process' peak RSS is printed last.

Writes ``benchmarks/out/rigid_body_benchmark.json``.
"""

from __future__ import annotations

import argparse
import resource
import sys
import time
import tracemalloc
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
from _common import log, machine, save_json, table  # noqa: E402

import numpy as np  # noqa: E402

from pwmp.models.core.kinematics import SerialChain  # noqa: E402
from pwmp.models.core.library import make_library  # noqa: E402


def _measure(fn, X, rounds: int) -> tuple[float, float, float]:
    """(best seconds, peak traced MB of one call, output MB)."""
    best = float("inf")
    for _ in range(rounds):
        t0 = time.perf_counter()
        out = fn(X)
        best = min(best, time.perf_counter() - t0)
        del out
    tracemalloc.start()
    out = fn(X)
    peak = tracemalloc.get_traced_memory()[1] / 2 ** 20
    tracemalloc.stop()
    return best, peak, out.nbytes / 2 ** 20


def _one_row_us(fn, X, calls: int = 50) -> float:
    """Best µs of ``fn`` on one row over ``calls`` calls."""
    best = float("inf")
    for k in range(calls):
        row = X[k:k + 1]
        t0 = time.perf_counter()
        fn(row)
        best = min(best, time.perf_counter() - t0)
    return best * 1e6


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rows", type=int, default=160_000)
    ap.add_argument("--arms", default="ur5,panda,xarm7")
    ap.add_argument("--rounds", type=int, default=2)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)
    from pwmp.models.sim.arms import ARMS, urdf_path

    rows, results = [], []
    for kind in args.arms.split(","):
        n = ARMS[kind][1]
        chain = SerialChain.from_urdf(urdf_path(kind), n_axes=n)
        scale = np.concatenate([np.full(n, np.pi), np.full(n, 2.0), np.full(n, 8.0)])
        t0 = time.perf_counter()
        rb = make_library("rigid_body", degree=1, n_features=3 * n, chain=chain,
                          x_scale=scale)
        t_fit = time.perf_counter() - t0
        man = make_library("manipulator", degree=3, n_features=3 * n,
                           q_scale=scale[:n], axis_kinds="R" * n)
        rng = np.random.default_rng([args.seed, n])
        X = rng.uniform(-1, 1, (args.rows, 3 * n))
        log(f"{kind}: {len(rb.base_names_)} rigid-body base features")
        t_rb, m_rb, o_rb = _measure(rb.base, X, args.rounds)
        t_man, m_man, o_man = _measure(man.base, X, args.rounds)
        kept = np.bincount(rb.columns_[:, 0], minlength=n).tolist()
        one_rb, one_man = _one_row_us(rb.base_ones, X), _one_row_us(man.base_ones, X)
        rows.append((kind, n, args.rows, len(rb.base_names_), t_rb, m_rb, o_rb,
                     len(man.base_names_), t_man, m_man, t_rb / t_man, t_fit,
                     one_rb, one_man, "/".join(map(str, kept))))
        results.append({"arm": kind, "n_axes": n, "rows": args.rows,
                        "rigid_body": {"n_base": len(rb.base_names_), "s": t_rb,
                                       "peak_mb": m_rb, "output_mb": o_rb,
                                       "fit_s": t_fit, "kept_per_axis": kept,
                                       "one_row_us": one_rb},
                        "manipulator": {"n_base": len(man.base_names_), "s": t_man,
                                        "peak_mb": m_man, "output_mb": o_man,
                                        "one_row_us": one_man},
                        "ratio": t_rb / t_man})
    print(table(["arm", "axes", "rows", "rb n_g", "rb s", "rb peak MB", "rb out MB",
                 "man n_g", "man s", "man peak MB", "ratio", "rb fit s", "rb 1-row us",
                 "man 1-row us", "kept/axis"],
                rows))
    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    print(f"process peak RSS: {rss:.0f} MB")
    save_json("rigid_body_benchmark.json", {"machine": machine(), "results": results,
                                            "peak_rss_mb": rss})
    return 0


if __name__ == "__main__":
    sys.exit(main())
