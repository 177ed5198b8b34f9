"""Cost of the default fit against the number of axes, rows and pieces.

    python benchmarks/fit_scale_benchmark.py [--quick] [--tag T]

Each cell simulates a zoo DEVELOPMENT robot (``scara-1`` 4 axes, ``ur5-1`` 6 axes,
``panda-1`` 7 axes; fit seed 11) and runs ``fit_model(rec, FitConfig())`` (mode
"merged", library screening on) in a forked child: wall and CPU time of the fit (CPU
of the child and of the axis processes it forks), peak RSS of the child
(``resource.getrusage(RUSAGE_SELF)`` in the child, recording included, as ``pwmp fit``
holds it) and, apart, the largest of its axis processes (RUSAGE_CHILDREN; they share
the child's design pages copy-on-write, so the two do not add up). Pieces (segments) are trajectories: a cell with
``pieces`` P of R rows simulates P trajectories of R / P rows.

Baselines, in the same process (:data:`BASELINES`): the whole-library fit of before
the screening (``SegmentMergingFitter(screen_terms=0)``) or the default fit on a small
cell of each baseline axis count; every cell of that axis count gets its wall and CPU time divided
by that baseline's. Targets (issue 12): 6 axes, 160 k rows ≤ 30 s wall and ≤ 2 GB; 7 axes,
160 k rows ≤ 45 s.

Full grid: axes 4/6/7 × rows 20k/80k/160k at 2 500 rows a piece, pieces 8/32/64 at
80 k rows on 6 axes, whole-library baselines on 4 and 6 axes at 20 k rows.
``--quick``: axes 4/6/7 at 20 k rows and 6 and 7 axes at 160 k; baselines: the whole
library on 4 axes, the default fit on 6 axes at 20 k (the 160 k cell's ratio is then the growth with the
rows). ``--cells 6x160000x64,...`` replaces the grid's cells (and keeps the baselines
of their axis counts); ``--first-design`` runs each cell also with
``FitConfig(reuse_design=True)`` (coverage refits on the first fit's design);
``--kinematics`` runs each arm cell also with the rigid-body library on the arm's URDF
(``FitConfig(library="rigid_body", urdf=...)``), the URDF with
``load_friction=False`` (``--no-load-friction``), ``--clustered`` the same in mode
``"clustered"``, ``--warmup`` the URDF with its η calibration (as ``pwmp fit``) with and
without the warm-up tracked; ``--variants-only`` runs those variants without the plain
cells. Writes
``benchmarks/out/fit_scale_benchmark{tag}.json``, ``.md`` and ``.png``.

``--quality ROBOTS`` (comma list; ``builtin`` is the built-in SCARA): instead of the
grid, held-out M95 and sensitivity of :func:`pwmp.models.fit.evaluate.evaluate` per
axis, whole library (``screen_terms=0``) against the default, each fit in a forked
child. Built-in: train ``simulate(20, 30 s, seed=1)``, test ``simulate(10, 30 s,
seed=2)``; zoo robots: 6 fit trajectories of 1 500 rows (seed 11), 3 test ones (seed
12). Writes ``benchmarks/out/fit_scale_quality{tag}.json`` and ``.md``.
"""

from __future__ import annotations

import argparse
import math
import multiprocessing as mp
import os
import resource
import time

from _common import OUT, log, machine, save_json, table
from zoo_robots import with_kinematics

ROBOTS = {4: ("scara-1", None), 6: ("ur5-1", "pick-place"), 7: ("panda-1", "mixed")}
TARGETS = {6: (30.0, 2.0), 7: (45.0, 2.0)}   # at 160 k rows: wall s, peak RSS GB
TARGET_ROWS = 160_000


#: the baselines: the whole library (as before the screening), the default fit (on a
#: smaller cell: the growth), the coverage refits on the first fit's design
#: "kinematics": the rigid-body library on the arm's own URDF (zoo_robots.with_kinematics);
#: "kinematics clustered": the same in mode "clustered" (pwmp.models.fit.contexts)
BASELINES = {"whole library": {"screen_terms": 0}, "default": {},
             "first design": {"reuse_design": True},
             "kinematics": {"kinematics": True},
             "kinematics clustered": {"kinematics": True, "mode": "clustered"},
             "kinematics no load friction": {"kinematics": True, "load_friction": False},
             "kinematics calibrated": {"kinematics": True, "calibrate": True},
             "kinematics calibrated no warm-up": {"kinematics": True, "calibrate": True,
                                                  "warmup_tracking": False}}


def grid(quick: bool):
    """(cells, baselines): cells (axes, rows, pieces); baselines (axes, rows, pieces,
    name in :data:`BASELINES`)."""
    if quick:
        cells = [(a, 20_000, 8) for a in (4, 6, 7)] + [(6, 160_000, 64),
                                                       (7, 160_000, 64)]
        return cells, [(4, 20_000, 8, "whole library"), (6, 20_000, 8, "default")]
    cells = [(a, r, r // 2500) for a in (4, 6, 7) for r in (20_000, 80_000, 160_000)]
    cells += [(6, 80_000, p) for p in (8, 64) if (6, 80_000, p) not in cells]
    return cells, [(4, 20_000, 8, "whole library"), (6, 20_000, 8, "whole library")]


def parse_cells(text: str) -> list[tuple[int, int, int]]:
    """``AxR xP`` cells, comma-separated: "6x160000x64,7x160000x64"."""
    try:
        cells = [tuple(int(v) for v in c.split("x")) for c in text.split(",")]
    except ValueError:
        cells = []
    if not cells or any(len(c) != 3 or c[0] not in ROBOTS or min(c) < 1
                        for c in cells):
        raise SystemExit(f"fit_scale_benchmark: bad --cells {text!r} (AXESxROWSxPIECES,"
                         f" axes in {sorted(ROBOTS)})")
    return cells


def _cpu() -> float:
    """CPU seconds of this process and of its finished children (the axis processes)."""
    return sum(getattr(resource.getrusage(w), f) for w in
               (resource.RUSAGE_SELF, resource.RUSAGE_CHILDREN)
               for f in ("ru_utime", "ru_stime"))


def _child(conn, axes, rows, pieces, overrides):
    from pwmp.models.core.calibration import calibrate_model
    from pwmp.models.fit import merging
    from pwmp.models.fit.fitting import FitConfig, fit_model
    from pwmp.models.sim.zoo import robot

    try:
        name, motion = ROBOTS[axes]
        bot = robot(name)
        rec = bot.simulate(pieces, rows / pieces / bot.rate_hz, 11, motion=motion)[0]
        overrides = dict(overrides or {})
        kinematics = overrides.pop("kinematics", False)
        calibrate = calibrate_model if overrides.pop("calibrate", False) else None
        if "screen_terms" in overrides:  # the baseline: the fitter as it was
            screen_terms = overrides.pop("screen_terms")
            own = merging.SegmentMergingFitter.__init__

            def init(self, *a, **k):
                own(self, *a, **(k | {"screen_terms": screen_terms}))
            merging.SegmentMergingFitter.__init__ = init
        terms = []
        build = merging.SegmentDesign.build.__func__

        def spy(cls, *a, **k):  # records the number of columns the fit chose among
            d = build(cls, *a, **k)
            terms.append(int(d.terms.size))
            return d
        merging.SegmentDesign.build = classmethod(spy)
        t0, c0 = time.perf_counter(), _cpu()
        cfg = FitConfig(**overrides)
        model = fit_model(rec, with_kinematics(cfg, bot) if kinematics else cfg,
                          calibrate=calibrate)
        out = {"wall_s": time.perf_counter() - t0, "cpu_s": _cpu() - c0,
               "rows": int(rec.n_samples), "library_terms": model.library.n_terms,
               "screened_terms": terms[0] if terms else None,
               "n_m": [a.n_models for a in model.axes],
               "n_coeffs": int(sum(a.n_coeffs for a in model.axes))}
    except Exception as exc:  # reported by the parent
        out = {"error": f"{type(exc).__name__}: {exc}"}
    own, kids = (resource.getrusage(w).ru_maxrss / 2 ** 20
                 for w in (resource.RUSAGE_SELF, resource.RUSAGE_CHILDREN))
    out["peak_rss_gb"], out["axis_process_rss_gb"] = own, kids
    conn.send(out)
    conn.close()


QUALITY_MOTION = {"ur5-1": "pick-place", "panda-1": "mixed"}


def _quality_child(conn, name, screen_terms):
    import numpy as np

    from pwmp.models.fit import merging
    from pwmp.models.fit.evaluate import evaluate
    from pwmp.models.fit.fitting import FitConfig, fit_model
    from pwmp.models.sim.simulate import simulate
    from pwmp.models.sim.zoo import robot

    try:
        if name == "builtin":
            train, test = simulate(20, 30.0, seed=1), simulate(10, 30.0, seed=2)
        else:
            bot, motion = robot(name), QUALITY_MOTION.get(name)
            dur = float(np.clip(1500 / bot.rate_hz, 6, 30))
            train = bot.simulate(6, dur, 11, motion=motion)[0]
            test = bot.simulate(3, dur, 12, motion=motion)[0]
        if screen_terms is not None:
            own = merging.SegmentMergingFitter.__init__

            def init(self, *a, **k):
                own(self, *a, **(k | {"screen_terms": screen_terms}))
            merging.SegmentMergingFitter.__init__ = init
        t0 = time.perf_counter()
        model = fit_model(train, FitConfig())
        wall = time.perf_counter() - t0
        ev = evaluate(model, test)["axes"]
        keys = sorted(ev, key=int)
        out = {"robot": name, "wall_s": wall, "n_m": [a.n_models for a in model.axes],
               "m95": [ev[k]["percentiles"]["95"] for k in keys],
               "sensitivity": [ev[k]["sensitivity"] for k in keys]}
    except Exception as exc:
        out = {"robot": name, "error": f"{type(exc).__name__}: {exc}"}
    conn.send(out)
    conn.close()


def forked(target, *args) -> dict:
    """``target(conn, *args)`` in a forked child: what it sends (or ``error``)."""
    ctx = mp.get_context("fork")
    a, b = ctx.Pipe(duplex=False)
    p = ctx.Process(target=target, args=(b,) + args)
    p.start()
    b.close()
    try:
        res = a.recv()
    except EOFError:
        res = {"error": f"fit process died (exit {p.exitcode})"}
    p.join()
    return res


def quality(names, tag):
    rows, out = [], []
    for name in names:
        for label, screen in (("whole library", 0), ("screened", None)):
            log(f"quality: {name}, {label}")
            r = forked(_quality_child, name, screen) | {"fit": label}
            log(f"  {r}")
            out.append(r)
            if "error" in r:
                rows.append([name, label, "-", r["error"], "-", "-"])
                continue
            rows.append([name, label, "/".join(map(str, r["n_m"])),
                         " ".join(f"{v:.3f}" for v in r["m95"]),
                         " ".join(f"{v:.2f}" for v in r["sensitivity"]),
                         round(r["wall_s"], 1)])
    text = table(["robot", "fit", "n_m", "held-out M95 per axis", "sensitivity per axis",
                  "wall s"], rows)
    print(text)
    OUT.mkdir(parents=True, exist_ok=True)
    (OUT / f"fit_scale_quality{tag}.md").write_text("```\n" + text + "\n```\n")
    save_json(f"fit_scale_quality{tag}.json", {"machine": machine(), "runs": out})


def run_cell(axes, rows, pieces, overrides=None) -> dict:
    """One fit in a forked child: its measurements (or ``error``)."""
    res = forked(_child, axes, rows, pieces, overrides)
    res.update(axes=axes, pieces=pieces, robot=ROBOTS[axes][0],
               target_rows=rows, load=os.getloadavg()[0])
    return res


def verdict(r) -> str:
    if "error" in r or r["axes"] not in TARGETS or r["target_rows"] != TARGET_ROWS:
        return ""
    wall, rss = TARGETS[r["axes"]]
    ok = r["wall_s"] <= wall and r["peak_rss_gb"] <= rss
    return f"{'PASS' if ok else 'FAIL'} (≤{wall:g} s, ≤{rss:g} GB)"


def report(cells, base) -> tuple[list, list]:
    head = ["axes", "robot", "fit", "rows", "pieces", "terms", "screened", "wall s", "CPU s",
            "RSS GB", "axis RSS GB", "wall / base", "CPU / base", "load", "n_m", "target"]
    rows = []
    for r in cells:
        if "error" in r:
            rows.append([r["axes"], r["robot"], r.get("fit", r.get("baseline")),
                         r["target_rows"], r["pieces"]] + ["-"] * 10 + [r["error"]])
            continue
        b = base.get(r["axes"])
        ok = b is not None and "error" not in b
        ratio = r["wall_s"] / b["wall_s"] if ok else math.nan
        cratio = r["cpu_s"] / b["cpu_s"] if ok else math.nan
        rows.append([r["axes"], r["robot"], r.get("fit", r.get("baseline")), r["rows"],
                     r["pieces"], r["library_terms"],
                     r["screened_terms"], round(r["wall_s"], 1), round(r["cpu_s"], 1),
                     round(r["peak_rss_gb"], 2), round(r["axis_process_rss_gb"], 2),
                     round(ratio, 3), round(cratio, 3), round(r["load"], 1),
                     "/".join(map(str, r["n_m"])), verdict(r)])
    return head, rows


def plot(cells, path):
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(1, 2, figsize=(10, 4))
    for axes in sorted({r["axes"] for r in cells}):
        pts = sorted((r["rows"], r["wall_s"], r["peak_rss_gb"]) for r in cells
                     if r["axes"] == axes and "error" not in r
                     and r.get("fit", "default") == "default"
                     and r["pieces"] == r["target_rows"] // 2500)
        if pts:
            n, w, m = zip(*pts)
            ax[0].plot(n, w, "o-", label=f"{axes} axes")
            ax[1].plot(n, m, "o-", label=f"{axes} axes")
    for a, lab in zip(ax, ("fit wall time (s)", "peak RSS (GB)")):
        a.set_xlabel("training rows")
        a.set_ylabel(lab)
        a.grid(alpha=0.3)
        a.legend()
    fig.suptitle("fit_model(FitConfig()) cost (benchmarks/fit_scale_benchmark.py)")
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    log(f"wrote {path}")


def main():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--quick", action="store_true", help="small grid (smoke run)")
    p.add_argument("--tag", default="", help="suffix of the output files")
    p.add_argument("--quality", default="", metavar="ROBOTS",
                   help="held-out M95 / sensitivity, whole library vs screened, on "
                   "these robots (comma list, 'builtin' = built-in SCARA) instead")
    p.add_argument("--cells", default="", metavar="AxRxP,...",
                   help="run these cells (axes x rows x pieces) instead of the grid's")
    p.add_argument("--first-design", action="store_true",
                   help="also run every cell with FitConfig(reuse_design=True)")
    p.add_argument("--variants-only", action="store_true",
                   help="run only the --first-design/--kinematics/--no-load-friction/"
                   "--clustered/--warmup variants")
    p.add_argument("--clustered", action="store_true",
                   help="also each arm cell with the URDF in mode clustered")
    p.add_argument("--no-load-friction", action="store_true",
                   help="also each arm cell with the URDF and FitConfig(load_friction="
                   "False), the default before load friction")
    p.add_argument("--warmup", action="store_true",
                   help="also each arm cell with the URDF and its calibration, as pwmp "
                   "fit runs it, with and without FitConfig(warmup_tracking=...)")
    p.add_argument("--kinematics", action="store_true",
                   help="also run every arm cell with the rigid-body library on the "
                   "arm's URDF (FitConfig(library='rigid_body', urdf=...))")
    args = p.parse_args()
    if args.quality:
        quality(args.quality.split(","), args.tag)
        return
    cells, baselines = grid(args.quick)
    if args.cells:  # the grid's baselines of the axis counts these cells have
        cells = parse_cells(args.cells)
        baselines = [b for b in baselines if b[0] in {c[0] for c in cells}]
    plain = list(cells)
    if args.first_design:
        cells += [c + ("first design",) for c in plain]
    if args.kinematics:   # arms only: the SCARAs have no URDF
        cells += [c + ("kinematics",) for c in plain if c[0] != 4]
    if args.clustered:
        cells += [c + ("kinematics clustered",) for c in plain if c[0] != 4]
    if args.no_load_friction:
        cells += [c + ("kinematics no load friction",) for c in plain if c[0] != 4]
    if args.warmup:   # calibrated, as pwmp fit: the warm-up is decided on η's rows
        cells += [c + (v,) for c in plain if c[0] != 4
                  for v in ("kinematics calibrated", "kinematics calibrated no warm-up")]
    if args.variants_only:   # the variants of the cells, not the cells themselves
        cells = [c for c in cells if len(c) > 3]
    base = {}
    for axes, rows, pieces, name in baselines:
        log(f"baseline ({name}): {axes} axes, {rows} rows, {pieces} pieces")
        base[axes] = run_cell(axes, rows, pieces, BASELINES[name]) | {"baseline": name}
        log(f"  {base[axes]}")
    results = []
    for axes, rows, pieces, *variant in cells:
        log(f"cell: {axes} axes, {rows} rows, {pieces} pieces {variant}")
        name = variant[0] if variant else "default"
        results.append(run_cell(axes, rows, pieces, BASELINES[name]) | {"fit": name})
        log(f"  {results[-1]}")
    head, rows = report(results, base)
    bhead, brows = report(list(base.values()), base)
    names = "; ".join(f"{a} axes: {b['baseline']} ({BASELINES[b['baseline']]})"
                      for a, b in base.items())
    text = (f"fit cost, default FitConfig() (wall / base: against the baseline fit "
            f"of the same axis count in this process)\n\n{table(head, rows)}\n\n"
            f"baselines ({names})\n\n{table(bhead, brows)}\n")
    print(text)
    OUT.mkdir(parents=True, exist_ok=True)
    md = OUT / f"fit_scale_benchmark{args.tag}.md"
    md.write_text("```\n" + text + "```\n")
    log(f"wrote {md}")
    save_json(f"fit_scale_benchmark{args.tag}.json",
              {"machine": machine(), "quick": args.quick, "cells": results,
               "baselines": list(base.values())})
    plot(results, OUT / f"fit_scale_benchmark{args.tag}.png")


if __name__ == "__main__":
    main()
