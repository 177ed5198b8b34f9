"""Pooled detection against false alarms of several zoo runs, one plot (issue 12)

    python benchmarks/zoo_tradeoff.py TAG[,TAG...] [--labels A,B,...] [--out NAME]

Reads ``benchmarks/out/zoo{TAG}.json`` of runs of ``zoo_benchmark.py`` with
``--commission-hours`` (the same robots in each), pools every model over their robots
(paper faults detected over excited, eq. 30-32's sizes of the paper; onsets over
healthy hours) and draws, per run, the fitted model and the oracle on the features at
the fit's η and at each commissioning rule, joined in the order of their false
alarms: the curve that η draws for that run's features and alarm timing. Output
``benchmarks/out/{NAME}.png`` and ``.md`` (default NAME ``zoo_tradeoff``).
"""

from __future__ import annotations

import argparse
import json
import sys

from _common import OUT, log
from zoo_report import PAPER, _ep, commissioned

#: what each run is drawn with: the fitted model, the oracle on the features
BASES = (("fitted", "-"), ("oracle", ":"))


def pooled(results, model) -> tuple[float, float, int, float, float, float] | None:
    """(paper faults detected %, false alarms per hour, onsets, hours, localised %,
    λ_r 5 % detected %) of ``model`` over the robots of one run (localised: of the
    detected paper-fault episodes, those localised to the faulty axis); None when a
    robot lacks it."""
    d = e = on = ok = n = d5 = e5 = 0
    hours = 0.0
    for r in results:
        fa = r.get("false_alarms", {}).get(model)
        if fa is None:
            return None
        dr, er, _, _ = _ep(r, model, PAPER)
        d, e, on, hours = d + dr, e + er, on + fa["onsets"], hours + fa["hours"]
        for kind, size in PAPER:
            s = r.get("episodes", {}).get(f"{model}|{kind}|{size:g}", {})
            ok, n = ok + s.get("loc_ok", 0), n + s.get("loc_n", 0)
        r5, e5r, _, _ = _ep(r, model, (("relative", 0.05),))
        d5, e5 = d5 + r5, e5 + e5r
    if not e or not hours:
        return None
    nan = float("nan")
    return (100.0 * d / e, on / hours, on, hours, 100.0 * ok / n if n else nan,
            100.0 * d5 / e5 if e5 else nan)


def rules_of(results) -> list[str]:
    """The commissioning rules the run scored, in the order first met."""
    out = []
    for name in commissioned(results):
        rule = name.split("+c:", 1)[1]
        if "σ" not in rule and rule not in out:
            out.append(rule)
    return out


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("tags", help="comma list of zoo run tags (benchmarks/out/zoo{TAG}.json)")
    p.add_argument("--labels", default="", help="comma list, one per tag (default the tags)")
    p.add_argument("--out", default="zoo_tradeoff")
    args = p.parse_args()
    tags = [t for t in args.tags.split(",") if t]
    labels = [x for x in args.labels.split(",") if x] or tags
    if len(labels) != len(tags):
        p.error("--labels needs one label per tag")
    runs = []
    for tag in tags:
        path = OUT / f"zoo{tag}.json"
        try:
            runs.append(json.loads(path.read_text())["robots"])
        except (OSError, ValueError, KeyError) as exc:
            p.error(f"{path}: {exc}")
    table_rules = []   # the union of the runs' rules, a run without one shows "–" there
    for results in runs:
        table_rules += [r for r in rules_of(results) if r not in table_rules]
    lines = [f"`python benchmarks/zoo_tradeoff.py {' '.join(sys.argv[1:])}`", "",
             "Pooled over each run's robots: paper faults detected % / false alarms per "
             "hour (onsets in hours) / localised % of the detected / λ_r 5 % detected %.",
             "",
             "| run | model | fit's η | " + " | ".join(f"η re-set: {r}" for r in
                                                     table_rules) + " |",
             "|---|---|---|" + "---|" * len(table_rules)]
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7.0, 4.6))
    for k, (label, results) in enumerate(zip(labels, runs)):
        rules = rules_of(results)
        for base, style in BASES:
            pts = [pooled(results, base)] + [pooled(results, f"{base}+c:{r}")
                                             for r in table_rules]
            cells = ["–" if q is None else f"{q[0]:.0f} / {q[1]:.2g} ({q[2]} in "
                     f"{q[3]:.1f} h) / {q[4]:.1f} / {q[5]:.0f}" for q in pts]
            lines.append(f"| {label} | {base} | " + " | ".join(cells) + " |")
            xy = sorted((max(q[1], 0.05), q[0]) for q in pts[1:] if q is not None)
            if xy:
                ax.plot(*zip(*xy), style, marker="o", color=f"C{k}",
                        label=f"{label}: {base}, η re-set ({', '.join(rules)})")
            if pts[0] is not None:
                ax.scatter(max(pts[0][1], 0.05), pts[0][0], marker="s",
                           facecolors="none", edgecolors=f"C{k}")
    ax.set_xscale("log")
    ax.set_xlim(0.03, 1000)
    ax.set_xticks([0.05, 0.1, 1, 10, 100, 1000], ["0", "0.1", "1", "10", "100", "1k"])
    ax.minorticks_off()
    ax.axvline(0.1, color="grey", lw=0.6)
    ax.axhline(95, color="grey", lw=0.6)
    ax.set_xlabel("false alarms per hour, pooled (none: at 0; squares: the fit's η)")
    ax.set_ylabel("paper faults detected %, pooled")
    ax.set_ylim(0, 102)
    ax.legend(fontsize=6, loc="lower right")
    ax.set_title("Detection against false alarms (grey: issue 12's targets)", fontsize=10)
    fig.tight_layout()
    png = OUT / f"{args.out}.png"
    fig.savefig(png, dpi=110)
    plt.close(fig)
    text = "\n".join(lines) + "\n"
    print(text)
    (OUT / f"{args.out}.md").write_text(text)
    log(f"wrote {png}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
