"""The derivative window against the exact dynamics, per zoo robot (issue 12).

    python benchmarks/derivative_window_benchmark.py [--robots NAME,...] [--tag T]

For each DEVELOPMENT robot of ``benchmarks/zoo_robots.py`` (only those: the window is
chosen here), the zoo's fit recordings at ``--quick`` size (6 trajectories of 1500
rows, 6–30 s; the zoo benchmark's cache) are turned into features by one
``FeatureSpec`` per (window, polyorder, τ filter) and scored by the oracle of
``pwmp.models.sim.oracle`` (exact inverse dynamics, min over the hidden contexts of each
trajectory; ``y_scale`` = p99|τ| as ``fit_model``), no fit involved:

- **M95** (eq. 22): p95|e| / median|y| per axis, on the stencil's features (``oracle``)
  and on the simulator's exact (q, q̇, q̈) of the same rows (``oracle-x``, the limit);
- **sens**: sensitivity, mean e with a 10 % relative error / mean e;
- **floor**: p99 of the 1 s mean of e (the windowed metric of eq. 1) / median|y|: the
  healthy level a fault has to rise above;
- **snr5**: mean 0.05·|y| (the shift of a 5 % relative fault) / floor.

Median over axes (worst in brackets for M95). Windows are spans 2h·dt in seconds,
converted per robot with ``half_width_for``. Output benchmarks/out/derivative_window{tag}
.{json,md,png}; see docs/modelling.md (features).
"""

from __future__ import annotations

import argparse
import time

import numpy as np
from _common import OUT, log, machine, save_json
from pwmp.models.core.features import FeatureSpec, half_width_for
from pwmp.models.core.polyset import min_candidate
from pwmp.models.core.recording import median_dt
from pwmp.models.sim.oracle import ExactFeatures, OracleModel
from pwmp.models.sim.zoo import robot
from zoo_benchmark import simulated
from zoo_robots import DEVELOPMENT, SEEDS

WINDOWS_S = (0.024, 0.04, 0.064, 0.096, 0.128, 0.192, 0.256)
POLYORDERS = (2, 3, 4)


def rolling_mean(e: np.ndarray, w: int) -> np.ndarray:
    """Means of every complete window of ``w`` rows of ``e`` (n, N)."""
    if e.shape[0] < w:
        return np.empty((0, e.shape[1]))
    c = np.cumsum(np.vstack([np.zeros((1, e.shape[1])), e]), axis=0)
    return (c[w:] - c[:-w]) / w


def scores(parts, w):
    """Per axis (M95, sens, floor, snr5) from per-trajectory (e, e_10, y)."""
    e = np.vstack([p[0] for p in parts])
    ef = np.vstack([p[1] for p in parts])
    y = np.vstack([p[2] for p in parts])
    means = np.vstack([rolling_mean(p[0], w) for p in parts])
    med = np.median(np.abs(y), axis=0)
    m95 = np.percentile(e, 95, axis=0) / med
    sens = ef.mean(axis=0) / e.mean(axis=0)
    floor = np.percentile(means, 99, axis=0) / med
    snr5 = 0.05 * np.abs(y).mean(axis=0) / (floor * med)
    return {"m95": m95.tolist(), "sens": sens.tolist(), "floor": floor.tolist(),
            "snr5": snr5.tolist()}


def run_robot(name, motion, windows, polyorders):
    bot = robot(name)
    dur = min(max(1500 / bot.rate_hz, 6.0), 30.0)
    rec, truth = simulated(bot, 6, dur, SEEDS["fit"], motion, cache=str(OUT / "zoo_cache"))
    dt = median_dt(rec)
    s = np.percentile(np.abs(rec.tau), 99, axis=0)
    y_scale = np.where(s > 0, s, 1.0)
    w = round(1.0 / dt)
    subs = [(k, rec.select_trajectories([k]), truth.trajectory == k)
            for k in rec.trajectory_ids()]
    rows = []
    for window in windows:
        for p in polyorders:
            h = half_width_for(window, dt, p)
            if any(r["half_width"] == h and r["polyorder"] == p for r in rows):
                continue
            t0 = time.perf_counter()
            acc = {"oracle": [], "oracle+tau": [], "oracle-x": [], "oracle-x+tau": []}
            for k, sub, sel in subs:
                for filt in (False, True):
                    spec = FeatureSpec(n_axes=rec.n_axes, dt=dt, half_width=h,
                                       polyorder=p, tau_filter=filt)
                    tau_all = spec.torque(sub)
                    for kind, feats in (("oracle", spec), ("oracle-x", ExactFeatures(
                            spec, truth.q[sel], truth.qd[sel], truth.qdd[sel]))):
                        if filt and kind == "oracle-x" and p != polyorders[0]:
                            continue  # exact x: the polyorder only moves the τ filter
                        X, valid = feats.transform(sub)
                        m = OracleModel(feats, y_scale, robot=bot,
                                        payloads=bot.contexts(truth, k))
                        tau = tau_all[valid]
                        e = np.stack([min_candidate(c) for c in
                                      m.candidate_errors(X[valid], tau)], axis=1)
                        ef = np.stack([min_candidate(c) for c in
                                       m.candidate_errors(X[valid], tau * 1.1)], axis=1)
                        acc[kind + ("+tau" if filt else "")].append(
                            (e, ef, tau / y_scale))
            row = {"robot": name, "rate_hz": bot.rate_hz, "window_s": 2 * h * dt,
                   "half_width": h, "polyorder": p,
                   "wall_s": time.perf_counter() - t0}
            for kind, parts in acc.items():
                if parts:
                    row[kind] = scores(parts, w)
            rows.append(row)
            log(f"  {name} h {h} ({2e3 * h * dt:.0f} ms) p {p}: oracle M95 "
                f"{np.median(row['oracle']['m95']):.3f}, +tau "
                f"{np.median(row['oracle+tau']['m95']):.3f}, x "
                f"{np.median(row['oracle-x']['m95']):.3f}")
    return rows


def med(v):
    return float(np.median(v))


def table(rows) -> str:
    head = ("| robot | Hz | window ms (h) | p | oracle M95 med [worst] | +τ filter | "
            "oracle-x M95 (+τ) | sens (+τ) | floor (+τ) | snr5 (+τ) |")
    out = [head, "|" + "---|" * 10]
    for r in rows:
        o, ot, x = r["oracle"], r["oracle+tau"], r["oracle-x"]
        xt = f"{med(r['oracle-x+tau']['m95']):.3f}" if "oracle-x+tau" in r else "–"
        out.append(
            f"| {r['robot']} | {r['rate_hz']:g} | {1e3 * r['window_s']:.0f} "
            f"({r['half_width']}) | {r['polyorder']} | {med(o['m95']):.3f} "
            f"[{max(o['m95']):.2f}] | {med(ot['m95']):.3f} [{max(ot['m95']):.2f}] | "
            f"{med(x['m95']):.3f} ({xt}) | {med(o['sens']):.2f} ({med(ot['sens']):.2f}) | "
            f"{med(o['floor']):.3f} ({med(ot['floor']):.3f}) | "
            f"{med(o['snr5']):.2f} ({med(ot['snr5']):.2f}) |")
    return "\n".join(out)


def nominal(rows, windows):
    """(robot, nominal window, polyorder) -> row (a window rounds to one h per rate)."""
    out = {}
    for r in rows:
        for w in windows:
            if half_width_for(w, 1.0 / r["rate_hz"], r["polyorder"]) == r["half_width"]:
                out[(r["robot"], w, r["polyorder"])] = r
    return out


def summary(rows, windows) -> str:
    """Per (window, polyorder, τ filter): each robot's median-axis M95 and 1 s floor as
    a ratio to that robot's best over every configuration; geometric mean [worst]."""
    robots = list(dict.fromkeys(r["robot"] for r in rows))
    by = nominal(rows, windows)
    kinds = ("oracle", "oracle+tau")
    best = {(rb, m): min(med(r[k][m]) for (b, _, _), r in by.items() if b == rb
                         for k in kinds) for rb in robots for m in ("m95", "floor")}
    out = [("| window ms | p | τ filter | M95 / best: geo-mean [worst] | "
            "floor / best: geo-mean [worst] | snr5 median over robots |"), "|---" * 6 + "|"]
    for w in windows:
        for p in POLYORDERS:
            for k in kinds:
                rs = [by.get((rb, w, p)) for rb in robots]
                if None in rs:
                    continue
                cells = []
                for m in ("m95", "floor"):
                    rat = np.array([med(r[k][m]) / best[(rb, m)]
                                    for rb, r in zip(robots, rs)])
                    cells.append(f"{np.exp(np.log(rat).mean()):.2f} [{rat.max():.2f}]")
                snr = np.median([med(r[k]["snr5"]) for r in rs])
                out.append(f"| {1e3 * w:.0f} | {p} | {'on' if k != 'oracle' else 'off'} | "
                           f"{cells[0]} | {cells[1]} | {snr:.2f} |")
    return "\n".join(out)


def plot(rows, path):
    import matplotlib.pyplot as plt

    names = sorted({r["robot"] for r in rows}, key=[r["robot"] for r in rows].index)
    fig, axs = plt.subplots(1, len(names), figsize=(3.6 * len(names), 3.4), squeeze=False)
    for ax, name in zip(axs[0], names):
        for p, style in zip(POLYORDERS, ("-", "--", ":")):
            rs = [r for r in rows if r["robot"] == name and r["polyorder"] == p]
            ws = [1e3 * r["window_s"] for r in rs]
            ax.plot(ws, [med(r["oracle"]["m95"]) for r in rs], "C0" + style,
                    label=f"oracle p{p}")
            ax.plot(ws, [med(r["oracle+tau"]["m95"]) for r in rs], "C1" + style,
                    label=f"oracle +τ filter p{p}")
        rs = [r for r in rows if r["robot"] == name and r["polyorder"] == POLYORDERS[0]]
        ax.plot([1e3 * r["window_s"] for r in rs], [med(r["oracle-x"]["m95"]) for r in rs],
                "k-", lw=0.8, label="oracle-x")
        ax.set_yscale("log")
        ax.set_title(name)
        ax.set_xlabel("derivative window 2h·dt (ms)")
    axs[0][0].set_ylabel("M95 (median axis)")
    axs[0][0].legend(fontsize=6)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--robots", default=",".join(n for n, _ in DEVELOPMENT),
                   help="DEVELOPMENT robots (comma list; default all of them)")
    p.add_argument("--windows", default=",".join(f"{w:g}" for w in WINDOWS_S),
                   help="stencil spans 2h·dt in seconds")
    p.add_argument("--tag", default="")
    p.add_argument("--report-only", action="store_true",
                   help="rewrite the .md and .png from the existing .json")
    args = p.parse_args()
    stem = f"derivative_window{args.tag}"
    if args.report_only:
        import json

        data = json.loads((OUT / f"{stem}.json").read_text())
        return report(data["rows"], data["windows_s"], stem)
    motions = dict(DEVELOPMENT)
    names = [n for n in args.robots.split(",") if n]
    bad = [n for n in names if n not in motions]
    if bad:
        p.error(f"not DEVELOPMENT robots (the window is chosen on them only): {bad}")
    windows = [float(w) for w in args.windows.split(",")]
    rows = []
    for name in names:
        log(f"== {name}")
        rows += run_robot(name, motions[name], windows, POLYORDERS)
    save_json(f"{stem}.json", {"machine": machine(), "windows_s": windows,
                               "polyorders": list(POLYORDERS), "rows": rows})
    report(rows, windows, stem)


def report(rows, windows, stem):
    md = (table(rows) + "\n\nAcross the robots (ratio to each robot's best "
          "configuration):\n\n" + summary(rows, windows))
    print(md)
    (OUT / f"{stem}.md").write_text(
        "# Derivative window against the exact dynamics (oracle, no fit)\n\n"
        "`python benchmarks/derivative_window_benchmark.py` — medians over axes; "
        "brackets: the τ-filtered value\n\n" + md + "\n")
    plot(rows, OUT / f"{stem}.png")
    log(f"wrote {OUT / stem}.{{md,json,png}}")


if __name__ == "__main__":
    main()
