"""Derivative stencils of the features x = (q, q̇, q̈): the noise floor they leave.

    python benchmarks/derivative_benchmark.py [--quick]

On the simulated SCARA robot (train simulate(20, 30 s, seed=1), test simulate(60,
30 s, seed=2); the simulator records no qd, so q̇ and q̈ both come from the stencil):

- the oracle residual (exact inverse dynamics, min over the hidden payloads) computed
  from each stencil's features: M95 of eq. (22) per axis — the best any model of
  these features can do, i.e. the physical noise floor each filter leaves; the same
  with the exact (q, q̇, q̈) gives the floor of the torque noise alone;
- a th=0.3 grown fit (fit_model, degree 3, seed 0) per stencil: held-out M95,
  sensitivity (eq. 30, 10 % torque error), n_m, #coeffs, fit wall.

Stencils: central (h=1) and Savitzky–Golay h ∈ {2, 3, 5} with polyorder 2 and 3.
--quick: 4 training / 6 test trajectories.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from _common import OUT, log, m_q, machine, save_json, table

from pwmp.models.fit.evaluate import evaluate
from pwmp.models.core.features import FeatureSpec, savgol_stencils
from pwmp.models.fit.fitting import FitConfig, ProgressPrinter, fit_model
from pwmp.models.core.recording import median_dt
from pwmp.models.sim.simulate import ScaraRobot, oracle_residual, simulate, simulate_with_truth

TH = 0.3
STENCILS = [("central", 1, 2)] + [("savgol", h, p) for h in (2, 3, 5) for p in (2, 3)]


def label(method, h, p):
    return "central h=1" if method == "central" else f"savgol h={h} p={p}"


def oracle_m95(X, tau, robot):
    e = oracle_residual(robot, X, tau)
    ef = oracle_residual(robot, X, tau * 1.10)
    return ([m_q(e[:, a], tau[:, a]) for a in range(4)],
            [float(ef[:, a].mean() / e[:, a].mean()) for a in range(4)])


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true")
    quick = ap.parse_args().quick
    t0 = time.perf_counter()
    n_tr, n_te = (4, 6) if quick else (20, 60)
    log(f"simulating train {n_tr} x 30 s (seed 1), test {n_te} x 30 s (seed 2)")
    train = simulate(n_tr, 30.0, seed=1)
    test, truth = simulate_with_truth(n_te, 30.0, seed=2)
    robot = ScaraRobot()
    dt = median_dt(test)
    exact = np.concatenate([truth.q, truth.qd, truth.qdd], axis=1)
    floor_m95, floor_sens = oracle_m95(exact, test.tau, robot)
    results = []
    for method, h, p in STENCILS:
        spec = FeatureSpec(n_axes=4, dt=dt, method=method, half_width=h, polyorder=p)
        X, valid = spec.transform(test)
        orc, orc_sens = oracle_m95(X[valid], test.tau[valid], robot)
        c1, c2 = savgol_stencils(spec.half_width, spec.polyorder)
        # white-noise gain of the q̈ stencil: how much encoder noise it amplifies
        gain = float(np.sqrt(np.sum(c2 ** 2)) / dt ** 2)
        log(f"{label(method, h, p)}: oracle M95 {np.round(orc, 3)}; fitting th={TH}")
        model = fit_model(train, FitConfig(th=TH, degree=3, mode="grown", seed=0,
                                           derivative=method, half_width=h,
                                           polyorder=p),
                          progress=ProgressPrinter([1, 2, 3, 4]))
        rep = evaluate(model, test)["axes"]
        results.append({
            "stencil": label(method, h, p), "method": method, "half_width": h,
            "polyorder": p, "lag_ms": 1e3 * spec.lag * dt, "qdd_noise_gain": gain,
            "oracle_M95": orc, "oracle_sensitivity": orc_sens,
            "fit_wall_seconds": model.metadata["fit_wall_seconds"],
            "M95": [rep[str(a)]["percentiles"]["95"] for a in range(1, 5)],
            "sensitivity": [rep[str(a)]["sensitivity"] for a in range(1, 5)],
            "coverage": [rep[str(a)]["coverage"] for a in range(1, 5)],
            "n_models": [rep[str(a)]["n_models"] for a in range(1, 5)],
            "n_coeffs": [rep[str(a)]["n_coeffs"] for a in range(1, 5)]})

    print(f"== derivative stencils on the simulator{' [QUICK]' if quick else ''}: "
          f"train {train.n_samples} samples, test {test.n_samples}; th={TH} grown fits")
    print("oracle with the exact (q, qd, qdd): M95 per axis "
          + " ".join(f"{v:.3f}" for v in floor_m95)
          + " | sens " + " ".join(f"{v:.2f}" for v in floor_sens))
    print(table(["stencil", "lag ms", "orc M95 a1..a4", "orc sens a1..a4", "fit M95 a1..a4",
                 "max M95", "sens a1..a4", "n_m", "coefs", "wall s"],
                [[r["stencil"], f"{r['lag_ms']:.0f}",
                  " ".join(f"{v:.3f}" for v in r["oracle_M95"]),
                  " ".join(f"{v:.1f}" for v in r["oracle_sensitivity"]),
                  " ".join(f"{v:.3f}" for v in r["M95"]), f"{max(r['M95']):.3f}",
                  " ".join(f"{v:.2f}" for v in r["sensitivity"]),
                  "/".join(str(v) for v in r["n_models"]), sum(r["n_coeffs"]),
                  f"{r['fit_wall_seconds']:.1f}"] for r in results]))

    # recommendation: lowest mean held-out M95 over axes; ties (within 5 %) broken by
    # the shorter lag
    score = [float(np.mean(r["M95"])) for r in results]
    best = min(score)
    cands = [r for r, s in zip(results, score) if s <= 1.05 * best]
    rec = min(cands, key=lambda r: (r["lag_ms"], float(np.mean(r["M95"]))))
    best_orc = min(results, key=lambda r: float(np.mean(r["oracle_M95"])))
    print(f"\nlowest oracle floor (mean over axes): {best_orc['stencil']}")
    print(f"recommended default by held-out M95 (mean over axes, ties within 5 % -> "
          f"shorter lag): {rec['stencil']} (mean M95 {np.mean(rec['M95']):.3f}; "
          f"the current default savgol h=3 p=2: "
          f"{np.mean(next(r['M95'] for r in results if r['stencil'] == 'savgol h=3 p=2')):.3f})")

    sfx = "_quick" if quick else ""
    png = OUT / f"derivative_benchmark{sfx}.png"
    import matplotlib.pyplot as plt

    fig, axs = plt.subplots(1, 2, figsize=(11, 3.8), sharey=False)
    xs = np.arange(len(results))
    for a in range(4):
        axs[0].plot(xs, [r["oracle_M95"][a] for r in results], "o-", label=f"axis {a + 1}")
        axs[0].axhline(floor_m95[a], color=f"C{a}", ls=":", lw=0.8)
        axs[1].plot(xs, [r["M95"][a] for r in results], "o-", label=f"axis {a + 1}")
    axs[0].set_title("oracle M95 from the stencil's features (dotted: exact features)")
    axs[1].set_title(f"held-out M95 of th={TH} grown fits")
    axs[1].axhline(1.3 * TH, color="grey", ls=":", lw=0.8)
    for ax in axs:
        ax.set_xticks(xs, [r["stencil"] for r in results], rotation=30, fontsize=7)
        ax.set_yscale("log")
        ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(png, dpi=90)
    plt.close(fig)
    save_json(f"derivative_benchmark{sfx}.json",
              {"machine": machine(), "quick": quick, "th": TH,
               "exact_oracle_M95": floor_m95, "exact_oracle_sensitivity": floor_sens,
               "results": results, "recommended": rec["stencil"], "pngs": [png.name],
               "elapsed_seconds": time.perf_counter() - t0})
    print(f"\nPNG: benchmarks/out/{png.name}\nelapsed {time.perf_counter() - t0:.0f} s")


if __name__ == "__main__":
    main()
