"""The zoo benchmark's summary table, markdown and PNG (not part of the pwmp package)."""

from __future__ import annotations

import math

import numpy as np
from _common import OUT, log, table

MODELS = ("fitted", "literal", "hgb", "oracle", "oracle-x")
#: detection rows: the oracles also at the fitted model's false alarms (matched FA)
DETECTORS = ("fitted", "literal", "hgb", "oracle", "oracle@fa", "oracle-x", "oracle-x@fa")
PAPER = (("relative", 0.10), ("friction", 0.10), ("bias", 0.12))


def _ep(r, model, kinds):
    """Pooled (detected, excited, detected∩detectable, detectable) over (kind, size)s."""
    d = e = dd = n = 0
    for kind, size in kinds:
        s = r.get("episodes", {}).get(f"{model}|{kind}|{size:g}")
        if not s:
            continue
        d, e = d + s["detected"], e + s["excited"]
        if s["detectable"]:
            n += s["detectable"]
            dd += round(s["rel_rate"] * s["detectable"]) if np.isfinite(s["rel_rate"]) else 0
    return d, e, dd, n


def _pct(a, b):
    return "-" if not b else f"{100 * a / b:.0f}"


def _rate_cell(rs, model, kinds):
    tot = [0, 0, 0, 0]
    for r in rs:
        tot = [x + y for x, y in zip(tot, _ep(r, model, kinds))]
    d, e, dd, n = tot
    if not e:
        return "-"
    return f"{_pct(d, e)} ({_pct(dd, n)})" if n else _pct(d, e)


def _med(v):
    v = [x for x in v if x is not None and np.isfinite(x)]
    return float(np.median(v)) if v else math.nan


def _worst(v):
    v = [x for x in v if x is not None and np.isfinite(x)]
    return max(v) if v else math.nan


def _f(x, nd=2):
    return "-" if x is None or not np.isfinite(x) else f"{x:.{nd}f}"


def _fa_cell(rs, model):
    on = sum(r.get("false_alarms", {}).get(model, {}).get("onsets", 0) for r in rs)
    h = sum(r.get("false_alarms", {}).get(model, {}).get("hours", 0.0) for r in rs)
    return "-" if not h else f"{on / h:.2f} ({h:.1f} h)"


def _fa_inside_cell(rs, model):
    """False alarms per hour on the trajectories within the fit's trained range."""
    fa = [r.get("false_alarms", {}).get(model, {}) for r in rs]
    h = sum(f.get("hours_inside", 0.0) for f in fa)
    if not any("hours_inside" in f for f in fa):
        return "-"
    on = sum(f.get("onsets_inside", 0) for f in fa)
    return f"{on / h:.2f} ({h:.1f} h)" if h else "- (0 h)"


def _context_cells(r):
    t, o = r.get("trained_range"), r.get("outside_trained_range", {})
    if not t:
        return "-", "-"
    fit = (f"{t['payload_kg'][0]:g}–{t['payload_kg'][1]:g} kg / tools "
           f"{','.join(map(str, t['tools']))} / h {t['warmth'][0]:.2f}–{t['warmth'][1]:.2f}"
           + ("" if r.get("fit_covers") else " (uncovered)"))
    out = " / ".join(_pct(100 * o.get(k, math.nan), 100) if np.isfinite(o.get(k, math.nan))
                     else "-" for k in ("false_alarm_hours", "test", "episodes"))
    return fit, out


def _factor_cell(r, m):
    f = r.get("false_alarms", {}).get(m, {}).get("eta_factors", [])
    return f"{_f(_med(f))} [{_f(_worst(f))}]" if f else "-"


def commissioned(results) -> tuple:
    """The models scored with η re-set on a commissioning shift (``name+c:rule``,
    ``zoo_benchmark.py --commission-hours``), in the order first met."""
    out = []
    for r in results:
        out += [n for n in r.get("false_alarms", {}) if "+c:" in n and n not in out]
    return tuple(out)


def summary(results):
    detectors = DETECTORS + commissioned(results)
    cols = [[r] for r in results]
    groups = {}
    for r in results:
        groups.setdefault(r["split"], []).append(r)
    head = ["", *[f"{r['robot']} ({r['split'][:3]})" for r in results],
            *[f"{g} pooled" for g in groups]]
    pooled = list(groups.values())
    rows = []

    def row(label, per_robot, pool=None):
        rows.append([label, *[per_robot(c[0]) for c in cols],
                     *[(pool(g) if pool else "") for g in pooled]])

    row("axes / Hz / fit rows", lambda r: f"{r['n_axes']} / {r['rate_hz']:g} / {r['fit_rows']}")
    for m in ("fitted", "literal"):
        row(f"{m} n_m", lambda r, m=m: "/".join(map(str, r.get(m, {}).get("n_m", []))) or "fail")
        row(f"{m} #coeffs", lambda r, m=m: str(r.get(m, {}).get("n_coeffs", "-")))
        row(f"{m} fit s / peak RSS GB", lambda r, m=m: (
            f"{r[m]['fit_wall_s']:.0f} / {r[m]['peak_rss_gb']:.2f}" if m in r else "-"))
    row("zero predictor M95 (median axis)", lambda r: _f(_med(r.get("zero_m95", []))))
    for m in MODELS:
        row(f"{m} M95 median [worst]", lambda r, m=m: (
            f"{_f(_med(r[m]['m95']))} [{_f(_worst(r[m]['m95']))}]"
            if "m95" in r.get(m, {}) else "-"))
    for m in ("fitted", "literal", "hgb"):
        row(f"{m} sensitivity median", lambda r, m=m: _f(_med(r.get(m, {}).get("sensitivity", []))))
    for label, kinds in (("paper faults", PAPER), ("relative 5 %", (("relative", 0.05),)),
                         ("relative 2 %", (("relative", 0.02),))):
        for m in detectors:
            row(f"{label}: {m} det % (of detectable)",
                lambda r, m=m, k=kinds: _rate_cell([r], m, k),
                lambda g, m=m, k=kinds: _rate_cell(g, m, k))
    for m in ("fitted", "oracle", "oracle-x"):
        row(f"{m} median delay s (paper faults)", lambda r, m=m: _f(_med(
            [r.get("episodes", {}).get(f"{m}|{k}|{s:g}", {}).get("median_delay", math.nan)
             for k, s in PAPER])))
    for m in ("fitted", *(d for d in detectors if d.startswith("fitted+c:"))):
        row(f"{m} localisation % (paper faults)", lambda r, m=m: _pct(
            *[sum(r.get("episodes", {}).get(f"{m}|{k}|{s:g}", {}).get(x, 0)
                  for k, s in PAPER) for x in ("loc_ok", "loc_n")]))
    row("fitted onsets per detected episode", lambda r: _f(_med(
        [r.get("episodes", {}).get(f"fitted|{k}|{s:g}", {}).get("onsets_per_episode",
                                                                 math.nan) for k, s in PAPER])))
    for m in detectors:
        row(f"{m} false alarms / h", lambda r, m=m: _fa_cell([r], m),
            lambda g, m=m: _fa_cell(g, m))
    for m in ("fitted", "oracle"):
        row(f"{m} false alarms / h within trained range", lambda r, m=m: _fa_inside_cell(
            [r], m), lambda g, m=m: _fa_inside_cell(g, m))
    row("fit contexts: payload / tools / warmth h", lambda r: _context_cells(r)[0])
    row("% outside trained range: FA hours / test / episode trajectories",
        lambda r: _context_cells(r)[1])
    for m in ("oracle@fa", "oracle-x@fa", *commissioned(results)):
        row(f"{m} eta factor median [max]", lambda r, m=m: _factor_cell(r, m))
    return table(head, rows)


def rate_plot(results, path):
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(1, 2, figsize=(12, 4))
    names = [r["robot"] for r in results]
    x = np.arange(len(names))
    for i, m in enumerate(MODELS):
        v = []
        fa = []
        for r in results:
            d, e, _, _ = _ep(r, m, PAPER)
            v.append(100 * d / e if e else np.nan)
            f = r.get("false_alarms", {}).get(m, {})
            fa.append(f.get("per_hour", np.nan) if f else np.nan)
        w = 0.8 / len(MODELS)
        ax[0].bar(x + w * (i - (len(MODELS) - 1) / 2), v, w, label=m)
        ax[1].bar(x + w * (i - (len(MODELS) - 1) / 2), np.asarray(fa, dtype=float) + 1e-3,
                  w, label=m)
    for a in ax:
        a.set_xticks(x, names, rotation=30, fontsize=8)
    ax[0].set_ylabel("paper faults detected % of excited")
    ax[1].set_ylabel("false alarms per hour (healthy)")
    ax[1].set_yscale("log")
    ax[0].legend(fontsize=8)
    fig.suptitle("zoo benchmark: today's defaults vs literal Algorithm 1, HGB peer, oracle",
                 fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    log(f"wrote {path}")


def commission_plot(results, path):
    """Per robot, the trade-off of each η: paper faults detected against false alarms
    per hour, the fit's η (open) and each commissioning rule (filled), fitted model
    and oracle (``--commission-hours``)."""
    import matplotlib.pyplot as plt

    rules = sorted({n.split("+c:")[1] for n in commissioned(results)})
    fig, axes = plt.subplots(1, len(results), figsize=(3.2 * len(results), 3.4),
                             squeeze=False)
    markers = dict(zip(["", *rules], "osD^v<>"))
    for ax, r in zip(axes[0], results):
        fa = r.get("false_alarms", {})
        for base, colour in (("fitted", "C0"), ("oracle", "C3"), ("oracle-x", "C2")):
            for rule in ["", *rules]:
                m = base + (f"+c:{rule}" if rule else "")
                d, e, _, _ = _ep(r, m, PAPER)
                if m not in fa or not e:
                    continue
                h = fa[m].get("hours") or math.nan
                ax.scatter(max(fa[m]["onsets"] / h, 0.05), 100 * d / e,
                           marker=markers[rule], color=colour,
                           facecolors="none" if not rule else colour,
                           label=f"{base} {rule or 'fit η'}")
        ax.set_xscale("log")
        ax.set_xlim(0.03, 3000)
        ax.set_xticks([0.05, 0.1, 1, 10, 100, 1000], ["0", "0.1", "1", "10", "100", "1k"],
                      fontsize=7)
        ax.minorticks_off()
        ax.set_title(r["robot"], fontsize=9)
        ax.set_xlabel("false alarms / h (none: at 0)", fontsize=8)
        ax.set_ylim(0, 102)
    axes[0][0].set_ylabel("paper faults detected %")
    axes[0][-1].legend(fontsize=6, loc="lower right")
    fig.suptitle("η of the fit against η re-set on a commissioning shift", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    log(f"wrote {path}")


def noise_table(results) -> str:
    """Per axis of the robots with a ``noise_floor`` (the Schunk recording): the
    oracle-free bound of ``zoo_schunk.noise_floor``."""
    rows = []
    for r in results:
        for a in r.get("noise_floor", []):
            rows.append([r["robot"], str(a["axis"]), f"{a['sigma']:.4g}", f"{a['shift']:.4g}",
                         f"{a['snr_sample']:.2f}", f"{a['snr_window']:.1f}",
                         f"{a['d_lag1']:.2f}",
                         "yes" if a["allowed_sample"] else "no",
                         "yes" if a["allowed_window"] else "no"])
    if not rows:
        return ""
    return table(["robot", "axis", "noise sigma", "10 % shift", "SNR sample",
                  "SNR 1 s mean", "d lag-1", ">= 3 per sample", ">= 3 over 1 s"], rows)


def write_report(results, meta, tag) -> str:
    OUT.mkdir(parents=True, exist_ok=True)
    text = summary(results)
    noise = noise_table(results)
    if noise:
        text += ("\n\nNoise floor (oracle-free): sigma = 1.4826 MAD(second difference of "
                 "tau)/sqrt(6) per axis; 10 % shift = 0.1 median|tau|; SNR = shift/sigma, "
                 "over a 1 s mean x sqrt(rows) (white noise; d lag-1 = -0.67 if white)\n"
                 + noise)
    cells = ("det % (of detectable): detected among excited episodes (in brackets: among "
             "those the oracle detects; no bracket: the oracle detects none). FA/h: alarm "
             "onsets per hour of healthy data (hours in brackets). M95: eq. (22) per axis "
             "on a held-out healthy recording, median over monitored axes [worst]. "
             "Models: fitted = today's defaults (FitConfig()), literal = Algorithm 1 "
             "(mode literal), hgb = explicit regressor peer, oracle = exact dynamics "
             "over the hidden contexts present, on the fitted model's features (the "
             "limit for the features); oracle-x = the same on the simulator's exact "
             "(q, qd, qdd) (the limit for the robot: only the torque sensor's noise "
             "remains); @fa = that oracle with each axis' eta scaled (factor row) to "
             "the smallest value whose healthy onsets do not exceed the fitted "
             "model's on the same data (matched false alarms). Detectable = the "
             "oracle on the features detects the episode.")
    md = [f"# Zoo benchmark{' ' + tag if tag else ''}", "",
          f"`python benchmarks/zoo_benchmark.py {' '.join(meta.get('argv', []))}`"
          f"{' (merged: ' + ','.join(meta['merged']) + ')' if meta.get('merged') else ''}, "
          f"{meta['machine']['time']}, "
          f"{meta['wall_s']:.0f} s wall", "", cells, "", "```", text, "```"]
    (OUT / f"zoo{tag}.md").write_text("\n".join(md) + "\n")
    log(f"wrote {OUT / f'zoo{tag}.md'}")
    rate_plot(results, OUT / f"zoo_rates{tag}.png")
    if commissioned(results):
        commission_plot(results, OUT / f"zoo_commission{tag}.png")
    return text
