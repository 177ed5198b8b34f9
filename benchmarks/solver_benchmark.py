"""The sparse solver S of eq. (16) on the real sub-problem of Algorithm 1.

    python benchmarks/solver_benchmark.py [--quick]

Hypercubes of 100–400 rows (a random centre and its N nearest remaining samples in
the L∞ norm, i.e. the hypercube of eq. (20) whose size just holds N samples) are
drawn from the training features of the simulated SCARA robot (12 normalised
features, degree 3: 455 monomials) and, if present, of the Schunk recording
(18 features: 1330 monomials). Each cube is fitted with omp (the default: tolerance
stop on locally standardised monomials), lassolarsic and lassolarscv on 70 % of its
rows; we report the time of solver.solve() (Φ built beforehand), the held-out M95 of
eq. (22) on the other 30 % (normalised, like the acceptance test, by median |y| of
the axis' training target), the number of non-zeros. Definition 1 check: data from
an exact sparse polynomial → are its coefficients recovered?

--quick: 8 cubes (4 on Schunk) from smaller data, 2 exact-recovery trials.
"""

from __future__ import annotations

import argparse
import time

import numpy as np
from scipy.spatial import cKDTree

from _common import OUT, load_schunk, log, machine, save_json, table

from pwmp.models.core.features import Normalizer
from pwmp.models.fit.fitting import FitConfig, training_matrix
from pwmp.models.core.library import make_library
from pwmp.models.core.recording import median_dt
from pwmp.models.sim.simulate import simulate
from pwmp.models.fit.solvers import make_solver

SOLVERS = ("omp", "lassolarsic", "lassolarscv")
TH = 0.3


def problem(rec):
    """Normalised features and per-axis normalised torques, as fit_model builds them."""
    cfg = FitConfig()
    spec = cfg.feature_spec(rec.n_axes, median_dt(rec), rec)
    X, tau, _ = training_matrix(rec, spec)
    Xn = Normalizer().fit(X).transform(X)
    Y = tau / np.percentile(np.abs(tau), 99, axis=0)
    lib = make_library("monomial", degree=3, n_features=Xn.shape[1])
    return Xn, Y, lib


def solvers():
    cfg = {s: FitConfig(solver=s).solver_params() for s in SOLVERS}
    return {s: make_solver(s, **cfg[s]) for s in SOLVERS}


def cube_benchmark(name, Xn, Y, lib, n_cubes, rng):
    tree = cKDTree(Xn)
    sv = solvers()
    rows = []
    for c in range(n_cubes):
        axis = c % Y.shape[1]
        y = Y[:, axis]
        y_ref = float(np.median(np.abs(y)))
        tol = TH * y_ref
        n_rows = int(rng.integers(100, 401))
        centre = int(rng.integers(Xn.shape[0]))
        _, nb = tree.query(Xn[centre], k=n_rows, p=np.inf)
        perm = rng.permutation(np.asarray(nb))
        n_fit = int(round(0.7 * perm.size))
        fit, hold = perm[:n_fit], perm[n_fit:]
        Phi_fit, Phi_hold = lib.evaluate(Xn[fit]), lib.evaluate(Xn[hold])
        for s, solver in sv.items():
            t = time.perf_counter()
            coef = solver.solve(Phi_fit, y[fit], tol=tol)
            dt = time.perf_counter() - t
            e_hold = y[hold] - Phi_hold @ coef
            e_fit = y[fit] - Phi_fit @ coef
            rows.append({"data": name, "cube": c, "axis": axis + 1, "rows": n_rows,
                         "solver": s, "seconds": dt,
                         "M95_hold": float(np.percentile(np.abs(e_hold), 95)) / y_ref,
                         "M95_fit": float(np.percentile(np.abs(e_fit), 95)) / y_ref,
                         "nnz": int(np.count_nonzero(coef))})
        log(f"[{name}] cube {c + 1}/{n_cubes}: {n_rows} rows, axis {axis + 1}: " + ", ".join(
            f"{r['solver']} {r['seconds'] * 1e3:.0f} ms nnz {r['nnz']} M95 {r['M95_hold']:.2f}"
            for r in rows[-len(sv):]))
    return rows


def summarise(rows):
    out = []
    for name in sorted({r["data"] for r in rows}, key=lambda n: n != "sim"):
        base = np.median([r["seconds"] for r in rows
                          if r["data"] == name and r["solver"] == "omp"])
        for s in SOLVERS:
            rs = [r for r in rows if r["data"] == name and r["solver"] == s]
            t = np.median([r["seconds"] for r in rs])
            out.append({"data": name, "solver": s, "n_cubes": len(rs),
                        "median_s": float(t), "ratio_vs_omp": float(t / base),
                        "median_M95_hold": float(np.median([r["M95_hold"] for r in rs])),
                        "p90_M95_hold": float(np.percentile([r["M95_hold"] for r in rs], 90)),
                        "median_M95_fit": float(np.median([r["M95_fit"] for r in rs])),
                        "accept_hold": float(np.mean([r["M95_hold"] <= TH for r in rs])),
                        "median_nnz": float(np.median([r["nnz"] for r in rs])),
                        "max_nnz": int(max(r["nnz"] for r in rs))})
    return out


def definition1(lib, X_real, n_trials, rng, n_terms=6, n_rows=300):
    """Exact sparse polynomial data → recovered coefficients (Definition 1)."""
    sv = solvers()
    res = []
    for where in ("uniform[-1,1]", "real cube"):
        for trial in range(n_trials):
            if where == "uniform[-1,1]":
                X = rng.uniform(-1, 1, size=(n_rows, lib.n_features_in_))
            else:
                tree_rows = rng.integers(X_real.shape[0])
                d = np.abs(X_real - X_real[tree_rows]).max(axis=1)
                X = X_real[np.argsort(d)[:n_rows]]
            Phi = lib.evaluate(X)
            true = np.zeros(lib.n_terms)
            terms = np.concatenate([[0], rng.choice(np.arange(1, lib.n_terms),
                                                    n_terms - 1, replace=False)])
            true[terms] = rng.normal(0, 1, n_terms)
            y = Phi @ true
            tol = 1e-6 * float(np.std(y))
            for s, solver in sv.items():
                coef = solver.solve(Phi, y, tol=tol)
                res.append({"data": where, "trial": trial, "solver": s,
                            "max_abs_coef_err": float(np.max(np.abs(coef - true))),
                            "max_abs_pred_err": float(np.max(np.abs(Phi @ coef - y))),
                            "support_exact": bool(set(np.flatnonzero(coef))
                                                  == set(terms)),
                            "nnz": int(np.count_nonzero(coef))})
    out = []
    for where in ("uniform[-1,1]", "real cube"):
        for s in SOLVERS:
            rs = [r for r in res if r["data"] == where and r["solver"] == s]
            out.append({"data": where, "solver": s, "trials": len(rs),
                        "worst_coef_err": max(r["max_abs_coef_err"] for r in rs),
                        "worst_pred_err": max(r["max_abs_pred_err"] for r in rs),
                        "support_exact": sum(r["support_exact"] for r in rs),
                        "max_nnz": max(r["nnz"] for r in rs)})
    return res, out


def plot(rows, path):
    import matplotlib.pyplot as plt

    names = sorted({r["data"] for r in rows}, key=lambda n: n != "sim")
    fig, axs = plt.subplots(1, 3, figsize=(12, 3.6))
    for k, (key, label, logy) in enumerate((("seconds", "seconds per fit", True),
                                            ("M95_hold", "held-out M95 (22)", True),
                                            ("nnz", "non-zeros", False))):
        ax = axs[k]
        data, labels = [], []
        for name in names:
            for s in SOLVERS:
                data.append([r[key] for r in rows if r["data"] == name and r["solver"] == s])
                labels.append(f"{name}\n{s}")
        ax.boxplot(data)
        ax.set_xticks(np.arange(1, len(labels) + 1), labels, fontsize=7)
        if logy:
            ax.set_yscale("log")
        if key == "M95_hold":
            ax.axhline(TH, color="r", ls=":", lw=0.8, label=f"th={TH}")
            ax.legend(fontsize=7)
        ax.set_title(label)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true")
    quick = ap.parse_args().quick
    t0 = time.perf_counter()
    rng = np.random.default_rng(0)
    n_cubes = 8 if quick else 30
    data = {"machine": machine(), "quick": quick, "th": TH}
    log("simulating the training data")
    Xn, Y, lib = problem(simulate(4 if quick else 20, 30.0, seed=1))
    rows = cube_benchmark("sim", Xn, Y, lib, n_cubes, rng)
    d1_rows, d1 = definition1(lib, Xn, 2 if quick else 5, rng)
    sch = load_schunk(8 if quick else 20, 0)
    if sch is not None:
        Xs, Ys, libs = problem(sch[0])
        rows += cube_benchmark("schunk", Xs, Ys, libs, 4 if quick else n_cubes, rng)
    summ = summarise(rows)
    print(f"== sparse solvers on hypercubes of 100-400 rows (fit on 70 %, held-out 30 %;"
          f" th={TH}, tol = th * median|y|){' [QUICK]' if quick else ''}")
    print(table(["data", "solver", "cubes", "median s/fit", "ratio vs omp",
                 "med M95 hold", "p90 M95 hold", "med M95 fit", "hold<=th",
                 "med nnz", "max nnz"],
                [[s["data"], s["solver"], s["n_cubes"], f"{s['median_s'] * 1e3:.1f} ms",
                  f"{s['ratio_vs_omp']:.1f}", f"{s['median_M95_hold']:.3f}",
                  f"{s['p90_M95_hold']:.3f}", f"{s['median_M95_fit']:.3f}",
                  f"{s['accept_hold']:.2f}", f"{s['median_nnz']:.0f}", s["max_nnz"]]
                 for s in summ]))
    print(f"\n== Definition 1: y = exact sparse polynomial (6 terms incl. constant, "
          f"coefs ~ N(0,1)) on 300 rows, degree 3, 12 features ({lib.n_terms} monomials)")
    print(table(["x data", "solver", "trials", "worst max|c-c*|", "worst max|pred err|",
                 "support exact", "max nnz"],
                [[s["data"], s["solver"], s["trials"], f"{s['worst_coef_err']:.2e}",
                  f"{s['worst_pred_err']:.2e}", f"{s['support_exact']}/{s['trials']}",
                  s["max_nnz"]] for s in d1]))
    sfx = "_quick" if quick else ""
    png = OUT / f"solver_benchmark{sfx}.png"
    plot(rows, png)
    data.update(cubes=rows, summary=summ, definition1=d1, definition1_trials=d1_rows,
                pngs=[png.name], elapsed_seconds=time.perf_counter() - t0)
    save_json(f"solver_benchmark{sfx}.json", data)
    print(f"\nPNG: benchmarks/out/{png.name}\nelapsed {data['elapsed_seconds']:.0f} s")


if __name__ == "__main__":
    main()
