"""Does a fit tell a tool changer by itself? Tools fitted on every development arm
(issue 12, docs/modelling.md §2k)

    python benchmarks/tool_gain_benchmark.py [--robots ur5-1,panda-1,panda-3,ur5-5,panda-2,ur10-2,xarm7-2]
        [--tools 2] [--tag T]

Per DEVELOPMENT arm (never a held-out one), the zoo's fit recording (``zoo_dev_fit``,
the product's defaults: load friction on) is fitted with one tool and with ``--tools``
(``FitConfig.payload_tools``), whatever the arm's own number of tools. Reported:

- the share of the one-direction fit's joint cost the tools remove (the in-sample gain
  that keeps them, ``MIN_TOOL_GAIN``) and each tool's share of the rows;
- on the first chunk of the zoo's healthy false-alarm recordings (20 trajectories), the
  share of rows whose picked tool is the true one on a two-tool arm (the better of the
  labellings: a tool's number is arbitrary; the JSON gives a one-tool arm's larger
  tool's share);
- a 10 % relative fault on each axis in turn over those trajectories: the share of its
  windows whose moving mean M (eq. 1) exceeds that model's healthy 99.9th percentile
  on the axis, the mean over the axes (one tool, the tools, the oracle).

If the gain were larger on the two-tool arms than on the one-tool arms, the fit could
decide the number of tools itself; it is not, so the number is the user's.
Output benchmarks/out/tool_gain{tag}.{md,json}.
"""

from __future__ import annotations

import time

import numpy as np
from _common import log
from pwmp.models.core.records import CalibrationConfig
from pwmp.models.sim.oracle import OracleModel
from zoo_dev_fit import (PRODUCT_FIT, development_fit, diagnostic_main, false_alarm_chunk,
                         min_errors, moving_mean, signed_parts)

#: the relative fault of the sensitivity column (the paper's λ_r)
FAULT = 0.10


def run_robot(name, motion, args):
    t0 = time.perf_counter()
    bot, _, _, one, _ = development_fit(name, motion, args.cache, **PRODUCT_FIT)
    tools = development_fit(name, motion, args.cache, **PRODUCT_FIT,
                            payload_tools=args.tools)[3]
    fit = tools.metadata["payload_fit"]
    frec, ftruth = false_alarm_chunk(bot, motion, 0, args.cache)
    T = CalibrationConfig().resolved(one.features.dt).window
    scale = np.array([a.y_scale for a in one.axes])
    A = len(one.axes)
    healthy = {k: [] for k in ("one tool", "tools", "oracle")}
    faulted = {k: [] for k in healthy}
    agree = []
    for k in frec.trajectory_ids():
        sub = frec.select_trajectories([k])
        X, valid = one.features.transform(sub)
        X, tau = X[valid], sub.tau[valid]
        rows = np.flatnonzero(ftruth.trajectory == k)[valid]
        oracle = OracleModel(one.features, scale, robot=bot,
                             payloads=bot.contexts(ftruth, k))
        fns = {"one tool": lambda t: min_errors(one, X, t),
               "tools": lambda t: min_errors(tools, X, t)
               * np.array([a.y_scale for a in tools.axes]) / scale,
               "oracle": lambda t: oracle.residuals(X, t)}
        for key, fn in fns.items():
            healthy[key].append(moving_mean(fn(tau), T))
            cols = []
            for a in range(A):
                t = tau.copy()
                t[:, a] *= 1.0 + FAULT
                cols.append(moving_mean(fn(t), T)[:, a])
            faulted[key].append(np.column_stack(cols))
        if tools.payload.tools is not None:
            picked = tools.payload.tool_of(*signed_parts(tools, X, tau))
            agree.append((picked, np.asarray(ftruth.tool)[rows]))
    out = {"robot": name, "rate_hz": bot.rate_hz, "n_tools": int(getattr(bot, "n_tools", 1)),
           "gain": float(fit["second_gain"]), "kept": int(fit.get("tools", 1)),
           "shares": fit.get("tool_shares"), "agreement": None, "sensitivity": {}}
    if agree:
        p = np.concatenate([a for a, _ in agree])
        t = np.concatenate([b for _, b in agree])
        out["agreement"] = float(max(np.mean(p == t), np.mean(p != t))
                                 if out["n_tools"] == 2 else
                                 max(np.mean(p == j) for j in range(out["kept"])))
    for key in healthy:
        Mh, Mf = np.vstack(healthy[key]), np.vstack(faulted[key])
        tail = np.nanpercentile(Mh, 99.9, axis=0)
        out["sensitivity"][key] = np.nanmean(Mf > tail, axis=0).tolist()
    out["wall_s"] = time.perf_counter() - t0
    log(f"== {name}: gain {out['gain']:.3f}, kept {out['kept']}, agreement "
        f"{out['agreement']}, sensitivity " + ", ".join(
            f"{k} {np.mean(v):.2f}" for k, v in out["sensitivity"].items()))
    return out


def report(results, cmd):
    lines = [f"`{cmd}`", "",
             "Tools fitted on every development arm whatever its own number: the share of "
             "the one-direction fit's joint cost they remove, the tools kept and their "
             "shares of the rows, the share of healthy rows whose picked tool is the true "
             f"one (two-tool arms), and per model the share of windows of a {100 * FAULT:g} % relative "
             "fault (each axis in turn) above that model's healthy 99.9th percentile of "
             "M, the mean over the axes.", "",
             "| arm (Hz, tools) | gain | kept (shares) | true tool picked | one tool | "
             "tools | oracle |", "|---|---|---|---|---|---|---|"]
    for r in results:
        shares = ("" if not r["shares"] else
                  " (" + " / ".join(f"{100 * x:.0f}" for x in r["shares"]) + " %)")
        agree = ("–" if r["agreement"] is None or r["n_tools"] == 1
                 else f"{100 * r['agreement']:.0f} %")
        s = r["sensitivity"]
        lines.append(f"| {r['robot']} ({r['rate_hz']:g}, {r['n_tools']}) | "
                     f"{100 * r['gain']:.1f} % | {r['kept']}{shares} | {agree} | "
                     + " | ".join(f"{np.mean(s[k]):.2f}" for k in ("one tool", "tools",
                                                                    "oracle")) + " |")
    return "\n".join(lines) + "\n"


def options(p):
    p.add_argument("--tools", type=int, default=2, help="tools asked (default 2)")
    return lambda args: (None if 2 <= args.tools <= 4 else "--tools takes 2 to 4")


def main():
    diagnostic_main(__doc__, "tool_gain_benchmark.py", "tool_gain",
                    "ur5-1,panda-1,panda-3,ur5-5,panda-2,ur10-2,xarm7-2", run_robot,
                    report, options)


if __name__ == "__main__":
    main()
