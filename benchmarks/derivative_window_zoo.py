"""Before → after of a feature change on zoo benchmark runs (issue 12, features).

    python benchmarks/derivative_window_zoo.py BEFORE_TAG AFTER_TAG [--out NAME]

Reads ``benchmarks/out/zoo{TAG}.json`` (or the ``.partial.json`` of an unfinished run)
of two ``zoo_benchmark.py`` runs and prints, per robot present in both, for the fitted
model and the two oracles: M95 median [worst] axis, sensitivity (median axis), the
paper's faults (λ_r 10 %, λ_f 0.1, λ_b 0.12) and λ_r 5 % detected (% of excited
episodes; brackets: of those the features' oracle detects), false alarms per hour.
Output benchmarks/out/{NAME}.md (default derivative_window_zoo).
"""

from __future__ import annotations

import argparse
import json

import numpy as np
from _common import OUT

PAPER = (("relative", 0.1), ("friction", 0.1), ("bias", 0.12))
MODELS = ("fitted", "oracle", "oracle-x")


def load(tag):
    for name in (f"zoo{tag}.json", f"zoo{tag}.partial.json"):
        if (OUT / name).exists():
            return {r["robot"]: r for r in json.loads((OUT / name).read_text())["robots"]}
    raise SystemExit(f"no benchmarks/out/zoo{tag}[.partial].json")


def rates(r, model, kinds):
    ep = [r["episodes"].get(f"{model}|{k}|{s:g}") for k, s in kinds]
    ep = [e for e in ep if e]
    exc = sum(e["excited"] for e in ep)
    det = sum(e["detected"] for e in ep)
    dbl = sum(e["detectable"] for e in ep)
    rel = sum((e["rel_rate"] or 0.0) * e["detectable"] for e in ep)
    out = f"{100 * det / exc:.0f}" if exc else "–"
    return out + (f" ({100 * rel / dbl:.0f})" if dbl else "")


def cells(r, model):
    m = r[model]
    m95 = np.array(m["m95"], dtype=float)
    ok = np.isfinite(m95)
    fa = r["false_alarms"][model]
    return [f"{np.median(m95[ok]):.3f} [{m95[ok].max():.2f}]" if ok.any() else "–",
            f"{np.nanmedian(np.array(m['sensitivity'], dtype=float)):.2f}",
            rates(r, model, PAPER), rates(r, model, (("relative", 0.05),)),
            f"{fa['per_hour']:.0f} ({fa['hours']:.2f} h)"]


def main():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("before")
    p.add_argument("after")
    p.add_argument("--out", default="derivative_window_zoo")
    args = p.parse_args()
    before, after = load(args.before), load(args.after)
    head = ("| robot | model | M95 median [worst] | sensitivity | paper faults det % | "
            "rel. 5 % det % | FA/h |")
    lines = [f"zoo{args.before} → zoo{args.after}", "", head, "|---" * 7 + "|"]
    for name in (n for n in before if n in after):
        for model in MODELS:
            b, a = cells(before[name], model), cells(after[name], model)
            lines.append(f"| {name} | {model} | "
                         + " | ".join(f"{x} → {y}" for x, y in zip(b, a)) + " |")
        lines.append(f"| {name} | fitted n_m | {before[name]['fitted']['n_m']} → "
                     f"{after[name]['fitted']['n_m']} | | | | |")
    text = "\n".join(lines)
    print(text)
    (OUT / f"{args.out}.md").write_text(text + "\n")


if __name__ == "__main__":
    main()
