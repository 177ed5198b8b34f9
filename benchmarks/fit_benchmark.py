"""Tables 1, 2 and 5 of the paper on our data, plus a speed ratio against a naive
literal Algorithm 1.

    python benchmarks/fit_benchmark.py [--quick] [--modes merged,grown,literal]

Simulated SCARA: train simulate(20, 30 s, seed=1), test simulate(60, 30 s, seed=2);
Schunk LWA 4P (if ../shared/data/schunk_lwa4p.csv.gz exists): first 20 trajectories
train, the rest test. For th in {0.1, 0.2, 0.3, 0.4} and mode in {merged, grown, literal}:
fit_model(FitConfig(th, degree=3, mode, seed=0)) on all cores, evaluate on the test
set. On the simulator the oracle residual (exact dynamics, min over the hidden
payloads) on the same test features gives the physical limit.

Speed: a naive literal Algorithm 1 (dense Φ of all samples × all monomials built up
front, linear scan of the remaining samples at every ρ step, sklearn LassoLarsCV,
acceptance on the cube, removal by evaluating Φ on all remaining) against ours
(mode="literal", same cap on iterations) on axis 1, in the same process.

--quick: smaller data (4/6 simulated trajectories, 8/12 Schunk), th=0.3 only and a
cap of 10 iterations for the speed comparison; for smoke-testing only.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from _common import OUT, load_schunk, log, m_q, machine, save_json, table

from pwmp.models.fit.algorithm import PiecewisePolynomialFitter, accept
from pwmp.models.fit.evaluate import PERCENTILES, evaluate, format_table
from pwmp.models.fit.fitting import FitConfig, ProgressPrinter, fit_model, training_matrix
from pwmp.models.sim.simulate import ScaraRobot, oracle_residual, simulate
from pwmp.models.fit.solvers import make_solver

TARGET_WALL = 10.0
TARGET_RATIO = 20.0
TARGET_M95 = 1.3


# ------------------------------------------------------------ naive Algorithm 1
def naive_algorithm1(Xn, y, library, *, th, n_min=100, rho0=0.02, growth=1.2, q=95.0,
                     max_iter=60, max_failures=150, seed=0):
    """Algorithm 1 written the naive way (the paper's text, no data structures).

    Returns a dict of timings: ``setup`` (dense Φ), per-phase totals (``scan``,
    ``solve``, ``accept``, ``remove``), iterations, accepted count.
    """
    timings = {"setup": 0.0, "scan": 0.0, "solve": 0.0, "accept": 0.0, "remove": 0.0}
    t0 = time.perf_counter()
    Phi = library.evaluate(Xn)                      # dense n × n_c, built once
    timings["setup"] = time.perf_counter() - t0
    solver = make_solver("lassolarscv")            # sklearn LassoLarsCV
    rng = np.random.default_rng(seed)
    n = Xn.shape[0]
    y_ref = float(np.median(np.abs(y)))
    remaining = np.ones(n, dtype=bool)
    i = failures = accepted = 0
    rho_steps = 0
    t_loop = time.perf_counter()
    while remaining.sum() > n_min and i < max_iter and failures < max_failures:
        ta = time.perf_counter()
        rem = np.flatnonzero(remaining)
        x = Xn[rem[rng.integers(rem.size)]]                              # Step 1
        rho = rho0
        while True:                                                      # Step 2
            inside = rem[np.abs(Xn[rem] - x).max(axis=1) <= rho]  # linear scan
            rho_steps += 1
            if inside.size >= n_min:
                break
            rho *= growth
        tb = time.perf_counter()
        coef = solver.solve(Phi[inside], y[inside])                      # Step 3
        tc = time.perf_counter()
        ok = accept(y[inside] - Phi[inside] @ coef, y_ref, th, q)        # Step 4
        td = time.perf_counter()
        if ok:                                                           # Step 5
            err = y[rem] - Phi[rem] @ coef
            remaining[rem[np.abs(err) / y_ref <= th]] = False
            accepted += 1
            failures = 0
        else:
            failures += 1
        te = time.perf_counter()
        timings["scan"] += tb - ta
        timings["solve"] += tc - tb
        timings["accept"] += td - tc
        timings["remove"] += te - td
        i += 1
    timings["loop"] = time.perf_counter() - t_loop
    timings.update(iterations=i, accepted=accepted, rho_steps=rho_steps,
                   remaining=int(remaining.sum()), total=time.perf_counter() - t0)
    return timings


def ours_literal(Xn, y, library, *, th, max_iter, solver="omp", seed=0):
    cfg = FitConfig(th=th, solver=solver)
    fitter = PiecewisePolynomialFitter(
        library, make_solver(solver, **cfg.solver_params()), th=th, mode="literal",
        max_iter=max_iter, n_min=cfg.n_min, rho0=cfg.rho0, growth=cfg.growth, q=cfg.q,
        max_failures=cfg.max_failures, random_state=seed)
    fitter.fit(Xn, y)
    acc = sum(h["accepted"] for h in fitter.history_)
    return {"iterations": fitter.n_iter_, "accepted": int(acc),
            "total": fitter.fit_seconds_, "remaining": fitter.remaining_,
            "n_models": fitter.polyset_.n_models}


def speed_comparison(train, model, th, max_iter, with_lassocv_ours=True):
    """Naive vs ours on axis 1 of ``train`` with the preprocessing of ``model``."""
    X, tau, _ = training_matrix(train, model.features)
    Xn = model.normalizer.transform(X)
    a = model.axes[0]
    y = tau[:, a.axis - 1] / a.y_scale
    lib = model.library
    log(f"speed: n={Xn.shape[0]} n_c={lib.n_terms} axis {a.axis} cap {max_iter}")
    out = {"n_samples": int(Xn.shape[0]), "n_terms": int(lib.n_terms),
           "axis": a.axis, "max_iter": max_iter, "th": th}
    t = time.perf_counter()
    out["ours_omp"] = ours_literal(Xn, y, lib, th=th, max_iter=max_iter)
    log(f"  ours (literal, omp): {time.perf_counter() - t:.2f} s")
    t = time.perf_counter()
    out["naive"] = naive_algorithm1(Xn, y, lib, th=th, max_iter=max_iter)
    log(f"  naive: {time.perf_counter() - t:.2f} s")
    if with_lassocv_ours:
        t = time.perf_counter()
        out["ours_lassolarscv"] = ours_literal(Xn, y, lib, th=th, max_iter=max_iter,
                                               solver="lassolarscv")
        log(f"  ours (literal, lassolarscv): {time.perf_counter() - t:.2f} s")
    # a second ours run, to see the run-to-run noise of the machine
    out["ours_omp_repeat"] = ours_literal(Xn, y, lib, th=th, max_iter=max_iter)
    for k in ("ours_omp", "ours_omp_repeat", "naive", "ours_lassolarscv"):
        if k in out:
            r = out[k]
            r["s_per_iter"] = r["total"] / max(r["iterations"], 1)
            if k == "naive":
                r["s_per_iter_loop"] = r["loop"] / max(r["iterations"], 1)
    base = out["ours_omp"]["s_per_iter"]
    out["ratio_naive_over_ours"] = out["naive"]["s_per_iter"] / base
    out["ratio_naive_loop_over_ours"] = out["naive"]["s_per_iter_loop"] / base
    if "ours_lassolarscv" in out:
        out["ratio_ours_lassolarscv_over_ours"] = out["ours_lassolarscv"]["s_per_iter"] / base
        out["ratio_naive_over_ours_lassolarscv"] = (out["naive"]["s_per_iter"]
                                                    / out["ours_lassolarscv"]["s_per_iter"])
    return out


def speed_table(sp) -> str:
    rows = []
    for k, label in (("ours_omp", "ours literal omp (baseline)"),
                     ("ours_omp_repeat", "ours literal omp (repeat)"),
                     ("ours_lassolarscv", "ours literal lassolarscv"),
                     ("naive", "naive literal lassolarscv")):
        if k not in sp:
            continue
        r = sp[k]
        rows.append([label, r["iterations"], r["accepted"], f"{r['total']:.2f}",
                     f"{r['s_per_iter']:.4f}",
                     f"{r['s_per_iter'] / sp['ours_omp']['s_per_iter']:.1f}"])
    s = table(["implementation", "iters", "accepted", "total s", "s/iter",
               "ratio"], rows)
    nv = sp["naive"]
    s += (f"\nnaive breakdown (s): dense Phi setup {nv['setup']:.2f}, hypercube scans "
          f"{nv['scan']:.2f} ({nv['rho_steps']} rho steps), LassoLarsCV {nv['solve']:.2f},"
          f" acceptance {nv['accept']:.3f}, removal {nv['remove']:.2f}")
    s += (f"\nratio naive/ours per iteration: {sp['ratio_naive_over_ours']:.1f}x incl. "
          f"the dense-Phi setup, {sp['ratio_naive_loop_over_ours']:.1f}x loop only")
    return s


# ------------------------------------------------------------------ evaluation
def oracle_scores(model, test):
    """Oracle residual (exact dynamics) on the test features of ``model``."""
    from pwmp.models.fit.evaluate import model_inputs

    X, tau, _ = model_inputs(model, test)
    robot = ScaraRobot()
    e = oracle_residual(robot, X, tau)
    ef = oracle_residual(robot, X, tau * 1.10)
    out = {}
    for a in range(4):
        out[str(a + 1)] = {"M95": m_q(e[:, a], tau[:, a]),
                           "M50": m_q(e[:, a], tau[:, a], 50),
                           "sensitivity": float(ef[:, a].mean() / e[:, a].mean())}
    return out


def safe_evaluate(model, test):
    """evaluate(); if it raises (an axis with n_m = 0 -> PwmpError; median |y| = 0 on
    the covered test rows -> ZeroDivisionError, both seen on the Schunk data), redo
    its computation axis by axis and report the failing axes with NaN scores."""
    from pwmp.models.fit.evaluate import axis_scores, model_inputs
    from pwmp.models.core.polyset import min_candidate

    try:
        return evaluate(model, test)
    except Exception as exc:  # noqa: BLE001 - reported, then handled per axis
        log(f"  evaluate raised {exc!r}; scoring axis by axis")
    X, tau, _ = model_inputs(model, test)
    cand = model.candidate_errors(X, tau)
    faulty = model.candidate_errors(X, tau * 1.10)
    nan = float("nan")
    out = {}
    for a, c, cf in zip(model.axes, cand, faulty):
        e = min_candidate(c)
        y = tau[:, a.axis - 1] / a.y_scale
        try:
            with np.errstate(all="ignore"):
                scores = axis_scores(e, y, a.n_models)
            ef = min_candidate(cf)
            both = np.isfinite(e) & np.isfinite(ef)
            base = float(np.mean(e[both])) if both.any() else nan
            scores["sensitivity"] = float(np.mean(ef[both])) / base if base > 0 else nan
        except Exception as exc:  # noqa: BLE001
            ok = np.isfinite(e)
            scores = {"percentiles": {str(q): nan for q in PERCENTILES},
                      "trivial": {"50": nan, "90": nan, "99": nan}, "mae": nan,
                      "mse": nan, "coverage": float(ok.mean()), "sensitivity": nan,
                      "n_samples": int(e.size), "error": repr(exc),
                      "median_abs_y_covered": (float(np.median(np.abs(y[ok])))
                                               if ok.any() else nan)}
            log(f"  axis {a.axis}: {exc!r}")
        scores.update(n_models=a.n_models, n_coeffs=a.n_coeffs,
                      fit_seconds=float(nan if a.fit.fit_seconds is None
                                        else a.fit.fit_seconds))
        out[str(a.axis)] = scores
    return {"axes": out}


def run_dataset(name, train, test, ths, modes, oracle):
    results = []
    for th in ths:
        for mode in modes:
            log(f"[{name}] th={th} mode={mode}: fitting on {train.n_samples} samples")
            axes = list(range(1, train.n_axes + 1))
            t = time.perf_counter()
            model = fit_model(train, FitConfig(th=th, degree=3, mode=mode, seed=0),
                              progress=ProgressPrinter(axes))
            fit_total = time.perf_counter() - t
            t = time.perf_counter()
            rep = safe_evaluate(model, test)
            log(f"  evaluate {time.perf_counter() - t:.1f} s")
            res = {"dataset": name, "th": th, "mode": mode,
                   "fit_wall_seconds": model.metadata["fit_wall_seconds"],
                   "fit_model_seconds": fit_total, "jobs": model.metadata["jobs"],
                   "n_train": model.metadata["training"]["n_samples"],
                   "n_terms": model.library.n_terms,
                   "report": rep,
                   "fit_info": {str(a.axis): {k: a.fit.to_dict()[k] for k in
                                              ("n_iter", "fit_seconds", "remaining",
                                               "n_train", "tree_rebuilds", "history")}
                                for a in model.axes}}
            if oracle:
                res["oracle"] = oracle_scores(model, test)
            results.append(res)
            print(f"\n== {name}: th={th} mode={mode}  fit wall (all axes, "
                  f"{res['jobs']} jobs) {res['fit_wall_seconds']:.1f} s, "
                  f"{res['n_train']} training samples, {res['n_terms']} monomials")
            print(format_table(rep))
            if oracle:
                print("oracle " + "  ".join(
                    f"axis {k}: M95 {v['M95']:.3f} sens {v['sensitivity']:.2f}"
                    for k, v in res["oracle"].items()))
    return results


# ------------------------------------------------------------------------ plots
def plot_convergence(res, path):
    import matplotlib.pyplot as plt

    info = res["fit_info"]
    n = len(info)
    fig, axs = plt.subplots(1, n, figsize=(3.6 * n, 3.2), squeeze=False)
    for ax, (axis, fi) in zip(axs[0], info.items()):
        h = np.asarray(fi["history"], dtype=float).reshape(-1, 3)
        k = np.arange(1, h.shape[0] + 1)
        ax.plot(k, h[:, 2], "b-", label="#coeffs")
        ax.set_xlabel("accepted polynomials n_m")
        ax.set_ylabel("#coeffs", color="b")
        ax2 = ax.twinx()
        ax2.plot(k, h[:, 1], "r-", label="remaining %")
        ax2.set_ylabel("remaining data %", color="r")
        ax2.set_ylim(0, 100)
        ax.set_title(f"axis {axis} ({fi['n_iter']} iterations)")
    fig.suptitle(f"{res['dataset']} th={res['th']} {res['mode']}: convergence (Fig. 5)")
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def plot_m95(results, name, path):
    import matplotlib.pyplot as plt

    rs = [r for r in results if r["dataset"] == name]
    ths = sorted({r["th"] for r in rs})
    modes = sorted({r["mode"] for r in rs})
    axes = list(rs[0]["report"]["axes"].keys())
    fig, ax = plt.subplots(figsize=(1.8 + 1.6 * len(axes), 3.6))
    nb = len(ths) * len(modes)
    width = 0.8 / nb
    j = 0
    for mode in modes:
        for th in ths:
            r = next(x for x in rs if x["th"] == th and x["mode"] == mode)
            vals = [r["report"]["axes"][a]["percentiles"]["95"] for a in axes]
            xs = np.arange(len(axes)) + (j - nb / 2 + 0.5) * width
            ax.bar(xs, vals, width, label=f"th={th} {mode}",
                   hatch="//" if mode == "literal" else None, alpha=0.85)
            j += 1
    for th in ths:
        ax.axhline(TARGET_M95 * th, color="grey", lw=0.6, ls=":")
    if "oracle" in rs[0]:
        for i, a in enumerate(axes):
            v = rs[0]["oracle"][a]["M95"]
            ax.hlines(v, i - 0.45, i + 0.45, colors="k", lw=2,
                      label="oracle" if i == 0 else None)
    ax.set_xticks(np.arange(len(axes)), [f"axis {a}" for a in axes])
    ax.set_ylabel("held-out M95 (eq. 22)")
    ax.set_yscale("log")
    ax.set_title(f"{name}: held-out M95 per axis (dotted: 1.3·th)")
    ax.legend(fontsize=7, ncol=2)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


# ------------------------------------------------------------------------- main
def summary_table(results) -> str:
    rows = []
    for r in results:
        for a, s in r["report"]["axes"].items():
            fi = r["fit_info"][a]
            orc = r.get("oracle", {}).get(a)
            rows.append([r["dataset"], r["th"], r["mode"], a, s["n_models"],
                         s["n_coeffs"], f"{fi['fit_seconds']:.1f}",
                         f"{r['fit_wall_seconds']:.1f}", fi["n_iter"],
                         f"{s['percentiles']['95']:.3f}",
                         f"{s['percentiles']['95'] / r['th']:.2f}",
                         f"{s['trivial']['90']:.2f}",
                         f"{s['sensitivity']:.2f}", f"{s['coverage']:.3f}",
                         "-" if orc is None else f"{orc['M95']:.3f}",
                         "-" if orc is None else f"{orc['sensitivity']:.2f}"])
    return table(["data", "th", "mode", "axis", "n_m", "coefs", "fit s", "wall s",
                  "iters", "M95", "M95/th", "triv90", "sens", "cover", "orcM95",
                  "orcSens"], rows)


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--modes", default="merged,grown,literal",
                    help="fitting modes to run, comma-separated (the first of them at "
                    "th 0.3 is scored against the targets when it is the default)")
    args = ap.parse_args()
    quick = args.quick
    ths = [0.3] if quick else [0.1, 0.2, 0.3, 0.4]
    modes = [m for m in args.modes.split(",") if m]
    cap = 10 if quick else 60
    t_start = time.perf_counter()
    data = {"machine": machine(), "quick": quick, "results": []}

    n_tr, n_te = (4, 6) if quick else (20, 60)
    log(f"simulating train {n_tr} x 30 s (seed 1), test {n_te} x 30 s (seed 2)")
    train = simulate(n_tr, 30.0, seed=1)
    test = simulate(n_te, 30.0, seed=2)
    sim_res = run_dataset("sim", train, test, ths, modes, oracle=True)
    data["results"] += sim_res

    # speed: naive vs ours, axis 1, th=0.3, same cap; preprocessing from a fitted model
    ref = next(r for r in sim_res if r["th"] == 0.3 and r["mode"] in
               (FitConfig.mode, modes[0]))
    model_ref = fit_model(train, FitConfig(th=0.3, degree=3, mode="literal", seed=0,
                                           axes=[1], max_iter=1, jobs=1))
    sp = speed_comparison(train, model_ref, 0.3, cap)
    data["speed"] = sp
    print(f"\n== speed: literal Algorithm 1, axis 1, th=0.3, {sp['n_samples']} samples x "
          f"{sp['n_terms']} monomials, cap {cap} iterations, same process")
    print(speed_table(sp))
    print("normalisation: seconds per Algorithm-1 iteration (accepted or not) = total "
          "time / iterations run; ratio = s/iter of the row / s/iter of the 'ours literal "
          "omp (baseline)' row run first in this process. The naive total includes "
          "building the dense Phi once.")

    sch = load_schunk(*((8, 12) if quick else (20, None)))
    if sch is not None:
        save_json("fit_benchmark_quick.json" if quick else "fit_benchmark.json", data)
        data["results"] += run_dataset("schunk", sch[0], sch[1], ths, modes,
                                       oracle=False)

    OUT.mkdir(exist_ok=True)
    pngs = []
    sfx = "_quick" if quick else ""
    for r in data["results"]:
        if r["th"] == 0.3:
            p = OUT / f"fit_convergence_{r['dataset']}_th0.3_{r['mode']}{sfx}.png"
            plot_convergence(r, p)
            pngs.append(p.name)
    for name in sorted({r["dataset"] for r in data["results"]}):
        p = OUT / f"fit_m95_{name}{sfx}.png"
        plot_m95(data["results"], name, p)
        pngs.append(p.name)

    print("\n== summary (held-out; M95 of eq. 22; orc = oracle on the same test features)")
    print(summary_table(data["results"]))

    # targets
    print(f"\n== targets (simulator, {ref['n_train']} training samples, degree 3, "
          f"th=0.3, {FitConfig.mode}){' [QUICK: smaller data, not the target size]' if quick else ''}")
    checks = []
    w = ref["fit_wall_seconds"]
    checks.append(("all axes fit wall <= 10 s", f"{w:.1f} s", w <= TARGET_WALL))
    ratio = sp["ratio_naive_over_ours"]
    checks.append(("ours >= 20x faster than literal (s/iter, naive/ours)",
                   f"{ratio:.1f}x", ratio >= TARGET_RATIO))
    for a, s in ref["report"]["axes"].items():
        m = s["percentiles"]["95"]
        checks.append((f"axis {a} held-out M95 <= 1.3*th = {TARGET_M95 * 0.3:.2f}",
                       f"{m:.3f}", m <= TARGET_M95 * 0.3))
    for what, val, ok in checks:
        print(f"{'PASS' if ok else 'FAIL'}  {what}: {val}")
    data["targets"] = [{"check": c, "value": v, "pass": bool(o)} for c, v, o in checks]
    data["pngs"] = pngs
    data["elapsed_seconds"] = time.perf_counter() - t_start
    save_json("fit_benchmark_quick.json" if quick else "fit_benchmark.json", data)
    print(f"\nPNGs in benchmarks/out/: {', '.join(pngs)}")
    print(f"elapsed {data['elapsed_seconds']:.0f} s")


if __name__ == "__main__":
    main()
