"""What `pwmp fit --auto` decides with a URDF: one payload direction or two (issue 12).

    python benchmarks/auto_directions_benchmark.py --split development|held-out
        [--robots a,b] [--max-fa F] [--tag T]

Under a continuous payload range th and degree do not shape the fit, so ``--auto``
compares the payload directions (``AutoConfig.directions``, docs/modelling.md §2h). Per
zoo arm: the zoo's fit recording (seed 11, contexts covered, 16 × 6000 rows, as
``zoo_benchmark.py --kinematics``) given to :func:`pwmp.models.fit.autotune.autotune`
with the defaults and the arm's URDF: its own 10 training, 3 calibration and 3
fault-test trajectories, the paper's faults and half of them injected on every axis.
``--max-fa`` is the false-alarm constraint (default 1e9, so that the table shows the
figures the choice rests on; the default constraint of 1 per hour is read off the FA
column). On held-out arms this reports what the tool decides there; nothing is chosen
from it.

Output: benchmarks/out/auto_directions{tag}.md, .json and .png (detection of the two
candidates per arm, the chosen one filled).
"""

from __future__ import annotations

import argparse
import io
import sys
import time

from _common import OUT, log
from pwmp.models.fit.autochoice import AutoRefused
from pwmp.models.fit.autotune import AutoConfig, autotune
from pwmp.models.fit.fitting import FitConfig
from pwmp.models.sim.zoo import robot
from zoo_benchmark import simulated
from zoo_dev_fit import N_FIT, duration, write_outputs
from zoo_robots import DEVELOPMENT, HELD_OUT, SEEDS, fit_contexts, with_kinematics


def run_robot(name: str, motion, max_fa: float) -> dict:
    bot = robot(name)
    cfg = with_kinematics(FitConfig(), bot)
    rec, _ = simulated(bot, N_FIT, duration(bot), SEEDS["fit"], motion,
                       cache=str(OUT / "zoo_cache"),
                       contexts=fit_contexts(bot, N_FIT, cfg.calibration_holdout))
    t0 = time.perf_counter()
    table = io.StringIO()
    try:
        model = autotune(rec, cfg, AutoConfig(max_fa_per_hour=max_fa), stream=table)
        auto = model.metadata["auto"]
        cands, chosen = auto["candidates"], auto["chosen"].get("payload_directions")
        refused = None
    except AutoRefused as exc:
        cands, chosen, refused = [], None, str(exc)
    log(f"{name}: {time.perf_counter() - t0:.0f} s, chose {chosen or refused}")
    return {"robot": name, "rate_hz": bot.rate_hz, "n_axes": bot.n_axes,
            "n_tools": getattr(bot, "n_tools", 1), "candidates": cands,
            "chosen": chosen, "refused": refused, "table": table.getvalue(),
            "seconds": time.perf_counter() - t0}


def report(results: list, cmd: str) -> str:
    lines = [f"`{cmd}`", "",
             "| arm | Hz | tools | dirs | det % | episodes | FA/h | delay s | fit s | chosen |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    for r in results:
        if r["refused"]:
            lines.append(f"| {r['robot']} | {r['rate_hz']:g} | {r['n_tools']} | | | | | "
                         f"| | refused: {r['refused']} |")
        for c in r["candidates"]:
            mark = "**chosen**" if c["directions"] == r["chosen"] else ""
            lines.append(f"| {r['robot']} | {r['rate_hz']:g} | {r['n_tools']} | "
                         f"{c['directions']} | {100 * c['detection_rate']:.1f} | "
                         f"{c['n_episodes']} | {c['false_alarms_per_hour']:.3g} | "
                         f"{c['median_delay']:.2f} | {c['fit_seconds']:.1f} | {mark} |")
    lines += ["", ("det %: injected faults detected among excited episodes on the arm's "
                   "own fault-test trajectories; FA/h: alarm onsets per hour on their "
                   "healthy part (3 trajectories: one onset is several hundred per hour).")]
    return "\n".join(lines)


def plot(results: list, path) -> None:
    import matplotlib.pyplot as plt
    import numpy as np

    fig, ax = plt.subplots(figsize=(1.6 + 1.3 * len(results), 3.4))
    for i, r in enumerate(results):
        for c in r["candidates"]:
            k = c["directions"]
            ax.bar(i + (k - 1.5) * 0.38, 100 * c["detection_rate"], 0.36,
                   color=("C0" if k == 1 else "C1"),
                   alpha=1.0 if k == r["chosen"] else 0.35,
                   label=f"{k} direction{'s' if k > 1 else ''}" if i == 0 else None)
    ax.set_xticks(np.arange(len(results)), [r["robot"] for r in results])
    ax.set_ylabel("injected faults detected (%)")
    ax.set_title("pwmp fit --auto with a URDF (filled: chosen)")
    ax.legend(frameon=False)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--split", choices=("development", "held-out"), default="development")
    p.add_argument("--robots", default="", help="comma list (default: the split's arms)")
    p.add_argument("--max-fa", type=float, default=1e9,
                   help="--auto's false-alarm constraint per hour (default 1e9)")
    p.add_argument("--tag", default="")
    args = p.parse_args()
    pool = dict(DEVELOPMENT if args.split == "development" else HELD_OUT)
    arms = {n: m for n, m in pool.items() if not n.startswith("scara")}  # need a URDF
    names = [n for n in args.robots.split(",") if n] or list(arms)
    bad = [n for n in names if n not in arms]
    if bad:
        sys.exit(f"auto_directions_benchmark: {bad} are not {args.split} arms")
    results = [run_robot(n, arms[n], args.max_fa) for n in names]
    for r in results:
        print(f"== {r['robot']}\n{r['table']}")
    write_outputs("auto_directions_benchmark.py", "auto_directions", args.tag, results,
                  report)
    plot(results, OUT / f"auto_directions{args.tag}.png")
    log(f"wrote {OUT / f'auto_directions{args.tag}.png'}")


if __name__ == "__main__":
    main()
