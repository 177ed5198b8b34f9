"""Detection benchmark: Table 6 / Figs. 10-11, fault episodes, false alarms, a peer.

    python benchmarks/detection_benchmark.py [--quick] [--th 0.3 --degree 3
        --library monomial --mode grown] [--fa 0.01 --r 2 --window 500]

Models, all scored by the same code (``pwmp.models.core.calibration.calibrate_axis`` per metric,
``pwmp.models.core.detector.Detector``, ``pwmp.models.core.metrics``): the fitted model
(``fit_model(simulate(20, 30 s, seed=1), FitConfig(th, degree, library, mode),
calibrate=calibrate_model)``), the oracle (``pwmp.models.sim.oracle.OracleModel``: exact inverse
dynamics, one candidate per hidden payload, the fitted model's y_scale) and a peer
(per-axis HistGradientBoostingRegressor τ̂_a(x), one candidate).

Data (simulated SCARA, 30 s trajectories, 250 Hz): calibration simulate(seed=3),
false alarms simulate(seed=4), fault episodes simulate(seed=5), Table 6 simulate(seed=2).
Never the same set twice. See docs/detection_benchmark.md for every definition.

--quick: small data, th of the command line only, for smoke-testing (< 3 min).
"""

from __future__ import annotations

import argparse
import math
import time
from collections import defaultdict
from dataclasses import replace

import numpy as np
from _common import OUT, SCHUNK, log, machine, save_json, table
from detection_common import RegressorPeer, median, pct, sec

from pwmp.models.core.detector import AlarmParams
from pwmp.models.core.pipeline import detect_recording
from pwmp.models.fit import autotune as at
from pwmp.models.core.calibration import CalibrationConfig, calibrate_axis_or_error, calibrate_model
from pwmp.cli.plot import render
from pwmp.models.sim.faults import inject_fault, velocity
from pwmp.models.fit.fitting import MODES, FitConfig, ProgressPrinter, fit_model
from pwmp.models.sim.oracle import OracleModel
from pwmp.models.sim.simulate import simulate

METRICS = ("mean", "count", "cusum", "switching")
GRID = {"relative": (0.02, 0.03, 0.05, 0.10, 0.20, 0.30),
        "friction": (0.02, 0.05, 0.10, 0.20),
        "bias": (0.02, 0.05, 0.10, 0.12, 0.20)}
PAPER = dict(at.PAPER_FAULTS)
PAPER_ETA = {(2, 0.1, 1): 0.016, (3, 0.1, 1): 0.015, (2, 0.3, 1): 0.071,
             (3, 0.3, 1): 0.066, (2, 0.1, 2): 0.010, (3, 0.1, 2): 0.009,
             (2, 0.3, 2): 0.035, (3, 0.3, 2): 0.033}
DELAY_FLOOR = 0.1  # s, floor of the oracle's delay in the 2x target
NOT_MONITORED = "not monitored"  # an axis without polynomial: no η, no alarm
SPAN = (1 / 3, 2 / 3)   # fault over the middle 10 s of a 30 s trajectory


def parse():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--quick", action="store_true")
    p.add_argument("--schunk-th", type=str, default="",
                   help="th for the Schunk fits: one value or one per axis, e.g. "
                   "1.5,0.6,0.3,0.6,1.5,3 (default: --th)")
    p.add_argument("--only-schunk", action="store_true",
                   help="skip the simulator part (Table 6, episodes, false alarms)")
    p.add_argument("--no-noise-scale", action="store_true",
                   help="calibrate on e itself, not on e/σ(x) (pwmp.models.core.noise)")
    p.add_argument("--th", type=float, default=FitConfig.th)
    p.add_argument("--degree", type=int, default=FitConfig.degree)
    p.add_argument("--library", default=FitConfig.library,
                   choices=("monomial", "manipulator"))
    p.add_argument("--mode", default=FitConfig.mode, choices=MODES)
    p.add_argument("--fa", type=float, default=CalibrationConfig.fa)
    p.add_argument("--r", type=int, default=CalibrationConfig.r)
    p.add_argument("--window", type=int, default=CalibrationConfig.window)
    p.add_argument("--schunk-window", type=int, default=100)
    p.add_argument("--on-delay", type=float, default=0.0)
    p.add_argument("--metrics", default=",".join(METRICS))
    p.add_argument("--n-episode-traj", type=int, help="episode trajectories (seed 5)")
    p.add_argument("--n-fa-traj", type=int, help="false-alarm trajectories (seed 4)")
    p.add_argument("--no-schunk", action="store_true")
    p.add_argument("--no-table6", action="store_true")
    p.add_argument("--tag", default="", help="suffix of the output files")
    return p.parse_args()


def fit_cfg(args, th=None, kinds=""):
    kinds = kinds if args.library == "manipulator" else ""
    return FitConfig(th=args.th if th is None else th, degree=args.degree,
                     library=args.library, mode=args.mode, axis_kinds=kinds, seed=0,
                     calibration={"noise_scale": False} if args.no_noise_scale else {})


def fit(rec, cfg, label, calibrate=calibrate_model):
    t0 = time.perf_counter()
    model = fit_model(rec, cfg, progress=ProgressPrinter(list(range(1, rec.n_axes + 1))),
                      calibrate=calibrate)
    th = cfg.th if isinstance(cfg.th, (list, tuple)) else f"{cfg.th:g}"
    log(f"fitted {label}: th {th} degree {cfg.degree} {cfg.library} {cfg.fit_mode}: "
        f"n_m {[a.n_models for a in model.axes]}, {time.perf_counter() - t0:.1f} s")
    return model


def peer_for(model, rec, quick):
    """HGB peer on the trajectories the model's polynomials were fitted on."""
    ids = rec.trajectory_ids()
    n_cal = max(1, round(FitConfig.calibration_holdout * ids.size)) \
        if ids.size >= 4 else 0
    train = rec.select_trajectories(ids[:ids.size - n_cal])
    t0 = time.perf_counter()
    peer = RegressorPeer(model.features, [a.y_scale for a in model.axes]).fit(
        train, max_iter=60 if quick else 200, max_rows=15000 if quick else 40000)
    log(f"fitted peer HGB on {train.trajectory_ids().size} trajectories "
        f"({time.perf_counter() - t0:.1f} s)")
    return peer


# ------------------------------------------------------------------ episodes
def episodes(models, cals, ep_rec, metrics, excitation, params, span, allowance_s):
    """Every (trajectory, axis, kind, size) episode through each model and metric."""
    dirs = at.fault_directions(ep_rec, list(GRID))
    qd = velocity(ep_rec)
    out = []
    excited_log = {}
    for name, model in models.items():
        t0 = time.perf_counter()
        allowance = round(allowance_s / model.features.dt)
        unmonitored = unmonitored_axes(model)
        for tr in at.trajectories(model, ep_rec):
            L = tr.rows.size
            s, e = int(span[0] * L), int(span[1] * L)
            Mh = {m: at.healthy_metric(cals[name][m], tr) for m in metrics}
            for axis in range(1, model.n_axes + 1):
                for kind, sizes in GRID.items():
                    key = (tr.traj_id, axis, kind)
                    if key not in excited_log:
                        excited_log[key] = excitation(
                            kind, axis, tr.tau[s:e, axis - 1], qd[tr.rows[s:e], axis - 1])
                    if not excited_log[key] or axis in unmonitored:
                        # detected None: the axis is not monitored (no polynomial)
                        det = None if axis in unmonitored else False
                        for size in sizes:
                            for m in metrics:
                                out.append((name, m, kind, size, axis, tr.traj_id,
                                            excited_log[key], det, math.nan, None, None,
                                            False))
                        continue
                    d = dirs[(kind, axis)][tr.rows]
                    for size in sizes:
                        tau_f = tr.tau[:, axis - 1].copy()
                        tau_f[s:e] += size * d[s:e]
                        for m in metrics:
                            r = at.run_episode(model, cals[name][m], *Mh[m], tr, axis,
                                               tau_f, s, e, allowance, params, chunk=125)
                            out.append((name, m, kind, size, axis, tr.traj_id, True,
                                        r.detected, r.delay, r.first_axis, r.localised,
                                        r.cross))
        log(f"episodes {name}: {time.perf_counter() - t0:.1f} s")
    return out


def unmonitored_axes(model) -> list[int]:
    """Axes without polynomial (n_m = 0): no η, the detector does not watch them."""
    return [a.axis for a in model.axes if a.n_models == 0]


def summarise(rows):
    """(model, metric, kind, size, axis) -> counts, rate, median delay, localisation;
    ``monitored`` False (rate NaN: not a miss) for an axis without polynomial."""
    g = defaultdict(list)
    for r in rows:
        g[r[:5]].append(r)
    out = {}
    for key, rs in g.items():
        exc = [r for r in rs if r[6]]
        det = [r for r in exc if r[7]]
        loc = [r for r in exc if r[9] is not None]
        mon = all(r[7] is not None for r in rs)
        out[key] = {"n": len(rs), "excited": len(exc), "detected": len(det),
                    "monitored": mon,
                    "rate": len(det) / len(exc) if exc and mon else math.nan,
                    "median_delay": median([r[8] for r in det]),
                    "loc_n": len(loc),
                    "loc_ok": sum(1 for r in loc if r[10] == key[4]),
                    "cross": sum(1 for r in exc if r[11])}
    return out


def smallest_detected(summ, model, metric, kind, axis, level=0.9):
    for size in GRID[kind]:
        s = summ.get((model, metric, kind, size, axis))
        if s and s["excited"] and s["rate"] >= level:
            return size
    return None


def episode_tables(summ, names, metrics, n_axes):
    lines = []
    for m in metrics:
        head = ["kind", "size", "axis", "exc"]
        for n in names:
            head += [f"{n} det%", f"{n} delay", f"{n} loc%"]
        rows = []
        for kind, sizes in GRID.items():
            for size in sizes:
                for axis in range(1, n_axes + 1):
                    first = summ.get((names[0], m, kind, size, axis))
                    if first is None:
                        continue
                    row = [kind, f"{size:g}", axis, first["excited"]]
                    for n in names:
                        s = summ[(n, m, kind, size, axis)]
                        if not s["monitored"]:
                            row += [NOT_MONITORED, "-", "-"]
                            continue
                        row += [pct(s["rate"]), sec(s["median_delay"]),
                                pct(s["loc_ok"] / s["loc_n"]) if s["loc_n"] else "-"]
                    rows.append(row)
        lines.append(f"\n-- episodes, metric {m}: detection rate % of excited episodes, "
                     "median delay s, correct localisation % (first alarm in window); "
                     f"'{NOT_MONITORED}': the model has no polynomial on that axis")
        lines.append(table(head, rows))
    return "\n".join(lines)


def smallest_table(summ, names, metrics, n_axes):
    head = ["kind", "axis"] + [f"{n}/{m}" for n in names for m in metrics]
    rows = []
    for kind in GRID:
        for axis in range(1, n_axes + 1):
            row = [kind, axis]
            for n in names:
                for m in metrics:
                    s = summ.get((n, m, kind, GRID[kind][0], axis))
                    if s and not s["monitored"]:
                        row.append(NOT_MONITORED)
                        continue
                    v = smallest_detected(summ, n, m, kind, axis)
                    row.append("none" if v is None else f"{v:g}")
            rows.append(row)
    return table(head, rows)


def fa_table(fa, names, metrics):
    head = ["model", "metric", "onsets", "hours", "FA/h", "per axis", "M>=eta inst"]
    rows = []
    for n in names:
        for m in metrics:
            f = fa[n][m]
            rows.append([n, m, f["onsets"], f"{f['hours']:.3f}", f"{f['per_hour']:.2f}",
                         ",".join(map(str, f["onsets_per_axis"])),
                         f"{f['instants_rate']:.2e}"])
    return table(head, rows)


def targets(summ, fa, names, metrics, n_axes, oracle="oracle"):
    """PASS/FAIL of the five targets per (model, metric)."""
    res = {}
    for n in names:
        for m in metrics:
            t = {}
            worst_rate, worst_delay = 1.0, 0.0
            for kind, size in PAPER.items():
                for axis in range(1, n_axes + 1):
                    s = summ.get((n, m, kind, size, axis))
                    if not s or not s["excited"] or not s["monitored"]:
                        continue
                    worst_rate = min(worst_rate, s["rate"])
                    worst_delay = max(worst_delay, s["median_delay"]
                                      if np.isfinite(s["median_delay"]) else math.inf)
            t["paper faults >=95% & delay<=2s"] = (
                worst_rate >= 0.95 and worst_delay <= 2.0,
                f"worst {100 * worst_rate:.0f}%, {worst_delay:.2f} s")
            wr, wd = 1.0, 0.0
            for axis in range(1, n_axes + 1):
                s = summ.get((n, m, "relative", 0.05, axis))
                if s and s["excited"] and s["monitored"]:
                    wr = min(wr, s["rate"])
                    wd = max(wd, s["median_delay"] if np.isfinite(s["median_delay"])
                             else math.inf)
            t["relative 5% >=90% & delay<=5s"] = (wr >= 0.9 and wd <= 5.0,
                                                  f"worst {100 * wr:.0f}%, {wd:.2f} s")
            f = fa[n][m]
            t["<=1 FA per 10 h"] = (f["per_hour"] <= 0.1,
                                    f"{f['onsets']} in {f['hours']:.2f} h")
            ln = sum(s["loc_n"] for k, s in summ.items() if k[0] == n and k[1] == m)
            lo = sum(s["loc_ok"] for k, s in summ.items() if k[0] == n and k[1] == m)
            t[">=98% localisation"] = (None if ln == 0 else lo / ln >= 0.98,
                                       f"{lo}/{ln}" + (f" = {100 * lo / ln:.1f}%"
                                                       if ln else ""))
            if n != oracle and oracle in names:
                ratios = []
                for kind, size in PAPER.items():
                    for axis in range(1, n_axes + 1):
                        s = summ.get((n, m, kind, size, axis))
                        o = summ.get((oracle, m, kind, size, axis))
                        if not s or not s["excited"] or not s["monitored"] \
                                or not np.isfinite(o["median_delay"]):
                            continue
                        dm = s["median_delay"]
                        # floor the oracle's delay at DELAY_FLOOR: 2 x 0 s is no target
                        ratios.append(dm / max(o["median_delay"], DELAY_FLOOR)
                                      if np.isfinite(dm) else math.inf)
                worst = max(ratios, default=math.nan)
                t["delay <= 2x oracle"] = (bool(worst <= 2.0), f"worst ratio {worst:.2f}")
            res[(n, m)] = t
    return res


def targets_table(res):
    head = ["model", "metric", "target", "result", "value"]
    rows = [[n, m, name, "n/a" if ok is None else "PASS" if ok else "FAIL", val]
            for (n, m), t in res.items() for name, (ok, val) in t.items()]
    return table(head, rows)


def rate_plot(summ, names, metrics, n_axes, path, title):
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(len(metrics), len(GRID), figsize=(13, 2.6 * len(metrics)),
                           squeeze=False)
    styles = {"fitted": "-", "oracle": "--", "hgb": ":"}
    for i, m in enumerate(metrics):
        for j, (kind, sizes) in enumerate(GRID.items()):
            a = ax[i, j]
            for axis in range(1, n_axes + 1):
                for n in names:
                    r = [summ[(n, m, kind, s, axis)]["rate"] for s in sizes]
                    a.plot(sizes, [100 * x if np.isfinite(x) else np.nan for x in r],
                           styles.get(n, "-"), color=f"C{axis - 1}", marker=".",
                           label=f"{n} axis {axis}" if (i, j) == (0, 0) else None)
            a.set_ylim(-3, 103)
            a.set_title(f"{m}: {kind}", fontsize=9)
            a.set_xlabel("fault size λ")
            a.set_ylabel("detected %")
    fig.legend(loc="lower center", ncol=max(1, len(names)) * 2, fontsize=7)
    fig.suptitle(title, fontsize=10)
    fig.tight_layout(rect=(0, 0.06, 1, 0.97))
    fig.savefig(path, dpi=100)
    plt.close(fig)
    log(f"wrote {path}")


# ------------------------------------------------------------------ Table 6
def table6(args, models_by_th, oracle, cal, n6, window, params, tag):
    """η of eq. (2) per (r, th, axis); Figs. 10-11 with three faults on axes 1, 2."""
    test = simulate(n6, 30.0, seed=2)
    S = test.n_samples * models_by_th[next(iter(models_by_th))].features.dt
    half = min(20.0, S / 12)
    centres = (S / 6, S / 2, 5 * S / 6)
    faults = list(zip(PAPER.items(), centres))
    etas, cross, figs = [], [], []
    entries = [(f"th={th:g}", th, m) for th, m in models_by_th.items()]
    entries.append(("oracle", None, oracle))
    for label, th, model in entries:
        X, valid = model.features.transform(cal)
        cands = model.detection_errors(X[valid], cal.tau[valid])
        traj = cal.trajectory[valid]
        by_r = {}
        for r in (2, 3):
            cc = CalibrationConfig(metric="mean", window=window, fa=args.fa, r=r)
            by_r[r] = [calibrate_axis_or_error(c, traj, cc) for c in cands]
            for axis in (1, 2):
                etas.append({"model": label, "th": th, "r": r, "axis": axis,
                             "eta": (None if by_r[r][axis - 1].eta is None
                                     else by_r[r][axis - 1].eta.eta),
                             "paper": PAPER_ETA.get((r, th, axis))})
        for a, c in zip(model.axes, by_r[2]):
            a.calibration = c
        unmon = unmonitored_axes(model)
        for faxis in (1, 2):
            rec = test
            for (kind, size), c in faults:
                rec = inject_fault(rec, kind, faxis, size, c - half, c + half)
            report, M, ratio, rows = detect_recording(model, rec, params)
            dt = model.features.dt
            for (kind, size), c in faults:
                r0, r1 = math.ceil((c - half) / dt), math.ceil((c + half) / dt)
                r1a = r1 + window
                sel = (rows >= r0) & (rows < r1a)
                on = [iv for iv in report["alarms"] if iv["axis"] == faxis
                      and r0 <= iv["start"] < r1a]
                others = [k for k in range(model.n_axes) if k != faxis - 1]
                other_alarm = sorted({iv["axis"] for iv in report["alarms"]
                                      if iv["axis"] != faxis and iv["start"] < r1a
                                      and iv["end"] >= r0})
                cross.append({
                    "model": label, "faulty_axis": faxis, "kind": kind, "size": size,
                    "detected": None if faxis in unmon else bool(on),  # None: not watched
                    "delay": (on[0]["start"] - r0) * dt if on else math.nan,
                    "max_ratio_faulty": nan_max(ratio[sel, faxis - 1]),
                    "max_ratio_others": nan_max(ratio[sel][:, others]),
                    "other_axes_alarmed": other_alarm,
                    "localised": on[0]["localised_axis"] if on else None})
            png = OUT / f"detection_fig{9 + faxis}_{label.replace('=', '')}{tag}.png"
            eta_txt = ", ".join(f"η{k}={e:.3g}" if np.isfinite(e) else f"η{k} -"
                                for k, e in enumerate(at.etas(by_r[2]), 1))
            render(model, rec, report, M, rows, png,
                   title=f"Fig. {9 + faxis} analogue: faults (30)-(32) on axis {faxis}, "
                         f"{label}, mean T={window}, r=2 FA={args.fa:g}: {eta_txt}")
            figs.append(str(png))
            log(f"wrote {png}")
    return etas, cross, figs, {"n_trajectories": n6, "half_width_s": half,
                               "centres_s": centres}


def nan_max(x) -> float:
    """``np.nanmax`` without its warning: NaN when every value is NaN (an unmonitored
    axis' ρ)."""
    x = np.asarray(x, dtype=float)
    x = x[~np.isnan(x)]
    return float(x.max()) if x.size else math.nan


def table6_text(etas, cross):
    rows = []
    keyed = {(e["model"], e["r"], e["axis"]): e for e in etas}
    for th in sorted({e["th"] for e in etas if e["th"] is not None}):
        for axis in (1, 2):
            for r in (2, 3):
                e = keyed[(f"th={th:g}", r, axis)]
                o = keyed[("oracle", r, axis)]
                paper = e["paper"]
                fitted = NOT_MONITORED if e["eta"] is None else f"{e['eta']:.4f}"
                rows.append([r, f"{th:g}", axis, fitted, f"{o['eta']:.4f}",
                             "-" if paper is None else f"{paper:.3f}"])
    t1 = table(["r", "th", "axis", "eta fitted", "eta oracle", "eta paper"], rows)
    rows = [[c["model"], c["faulty_axis"], c["kind"], f"{c['size']:g}",
             NOT_MONITORED if c["detected"] is None else "yes" if c["detected"] else "no",
             sec(c["delay"]),
             f"{c['max_ratio_faulty']:.2f}", f"{c['max_ratio_others']:.2f}",
             ",".join(map(str, c["other_axes_alarmed"])) or "-",
             c["localised"] if c["localised"] is not None else "-"] for c in cross]
    t2 = table(["model", "faulty", "kind", "size", "detected", "delay s",
                "max M/eta faulty", "max M/eta others", "others alarmed", "localised"],
               rows)
    return t1, t2


# ------------------------------------------------------------------ Schunk
def schunk_block(args, rec, split, tr_ids, cal_ids, te_ids, metrics, cal_cfg, params,
                 quick, tag, say):
    """Fitted model and peer on the Schunk recording, one split of its trajectories."""
    def ranges(v):
        return f"{v.size} ({v[0]}..{v[-1]})" if v.size else "0"

    s_train = rec.select_trajectories(tr_ids)
    s_cal = rec.select_trajectories(cal_ids)
    s_test = rec.select_trajectories(te_ids)
    say(f"\n== Schunk LWA 4P, split '{split}': fit {ranges(tr_ids)}, calibrate "
        f"{ranges(cal_ids)}, test {ranges(te_ids)} trajectories ({s_test.n_samples} "
        f"rows); window T={args.schunk_window} samples; faults over the second half of "
        "each test trajectory (no allowance: the trajectory ends); false alarms on the "
        "same test trajectories without faults; no oracle")
    if split == "interleaved":
        say("   (interleaved: fit id%5 in {0,1}, calibrate id%5 == 2, test id%5 in {3,4})")
    th = [float(v) for v in args.schunk_th.split(",")] if args.schunk_th else [args.th]
    cfg = replace(fit_cfg(args), th=th[0] if len(th) == 1 else th, axis_kinds="",
                  calibration_holdout=0.0, calibration={"window": args.schunk_window})
    # calibrated below by calibrate_metrics; the fit's own η is not needed here
    s_model = fit(s_train, cfg, f"schunk {split}", calibrate=None)
    empty = unmonitored_axes(s_model)
    if len(empty) == s_model.n_axes:
        say(f"fitted n_m {[a.n_models for a in s_model.axes]}: skipped, no axis has a "
            "polynomial (nothing to watch)")
        return {"skipped": True, "n_models": [a.n_models for a in s_model.axes]}
    if empty:
        say(f"   axes {','.join(map(str, empty))} have no polynomial: {NOT_MONITORED} "
            "(no residual, no η); the other axes are evaluated")
    cover = {}
    for name, r in (("calibration", s_cal), ("test", s_test)):
        X, valid = s_model.features.transform(r)
        cover[name] = float(s_model.in_training_domain(s_model.normalise(X[valid])).mean())
    say(f"fitted n_m {[a.n_models for a in s_model.axes]}; rows inside the training "
        f"domain: calibration {100 * cover['calibration']:.1f} %, test "
        f"{100 * cover['test']:.1f} %")
    if min(cover.values()) < 0.05:
        say("   skipped: the calibration or test trajectories lie outside the domain of "
            "the training ones (every sample out of domain: no M, no η)")
        return {"coverage": cover, "skipped": True}
    s_peer = peer_for(s_model, s_train, quick)
    s_cfg = replace(cal_cfg, window=args.schunk_window)
    sch, text = run_block(f"schunk {split}", {"fitted": s_model, "hgb": s_peer}, s_cal,
                          s_test, s_test, metrics, s_cfg, params, (0.5, 1.0), 0.0,
                          at.Excitation(s_cal))
    say(text)
    rate_plot(sch["summary"], sch["names"], metrics, sch["n_axes"],
              OUT / f"detection_rates_schunk_{split}{tag}.png",
              f"detection rate vs size (Schunk, {split} split; fitted -, hgb :)")
    return {"coverage": cover, "skipped": False, **block_json(sch),
            "n_models": [a.n_models for a in s_model.axes]}


# ------------------------------------------------------------------ main
def run_block(label, models, cal, fa_rec, ep_rec, metrics, cfg, params, span,
              allowance_s, excitation):
    t0 = time.perf_counter()
    cals = {n: at.calibrate_metrics(m, cal, metrics, cfg) for n, m in models.items()}
    log(f"{label}: calibrated {list(models)} x {list(metrics)} "
        f"({time.perf_counter() - t0:.1f} s)")
    t0 = time.perf_counter()
    fa = {n: at.false_alarms(m, fa_rec, cals[n], params) for n, m in models.items()}
    log(f"{label}: false alarms ({time.perf_counter() - t0:.1f} s)")
    rows = episodes(models, cals, ep_rec, metrics, excitation, params, span, allowance_s)
    summ = summarise(rows)
    names = list(models)
    n_axes = next(iter(models.values())).n_axes
    res = targets(summ, fa, names, metrics, n_axes)
    etas = {n: {m: at.etas(cals[n][m]).tolist() for m in metrics} for n in names}
    unmon = {n: unmonitored_axes(m) for n, m in models.items() if unmonitored_axes(m)}
    text = [f"\n== {label}: false alarms on healthy held-out data (alarm onsets)"]
    if unmon:
        text.append(f"   {NOT_MONITORED} (no polynomial, no η; their faults are not "
                    "counted as misses): " + "; ".join(
                        f"{n} axes {','.join(map(str, ax))}" for n, ax in unmon.items()))
    text += [fa_table(fa, names, metrics),
             episode_tables(summ, names, metrics, n_axes),
             f"\n-- {label}: smallest size detected in >= 90 % of excited episodes",
             smallest_table(summ, names, metrics, n_axes),
             f"\n-- {label}: targets", targets_table(res)]
    return {"summary": summ, "false_alarms": fa, "targets": res, "eta": etas,
            "episodes": rows, "names": names, "n_axes": n_axes,
            "unmonitored": unmon}, "\n".join(text)


def block_json(block: dict) -> dict:
    """The JSON of one evaluated block (simulator or Schunk): episode summary rows,
    false alarms, η and target verdicts."""
    return {
        "summary": [{"model": k[0], "metric": k[1], "kind": k[2], "size": k[3],
                     "axis": k[4], **v} for k, v in block["summary"].items()],
        "false_alarms": block["false_alarms"], "eta": block["eta"],
        "targets": [{"model": k[0], "metric": k[1], "target": t, "pass": ok,
                     "value": val} for k, tt in block["targets"].items()
                    for t, (ok, val) in tt.items()]}


def main():
    args = parse()
    metrics = tuple(m for m in args.metrics.split(",") if m)
    quick = args.quick
    tag = ("_quick" if quick else "") + args.tag
    n_train = 12 if quick else 20
    n_cal = 3 if quick else 20
    n_fa = args.n_fa_traj or (4 if quick else 80)
    n_ep = args.n_episode_traj or (2 if quick else 20)
    n6 = 6 if quick else 12
    params = AlarmParams(on_delay=args.on_delay)
    cal_cfg = CalibrationConfig(window=args.window, fa=args.fa, r=args.r)
    t_start = time.perf_counter()
    out_text = []

    def say(s=""):
        print(s, flush=True)
        out_text.append(s)

    results = {"machine": machine(), "args": vars(args)}
    if not args.only_schunk:
        log(f"simulating: train {n_train}, calibration {n_cal}, false-alarm {n_fa}, "
            f"episode {n_ep} trajectories x 30 s")
        train = simulate(n_train, 30.0, seed=1)
        cal = simulate(n_cal, 30.0, seed=3)
        fa_rec = simulate(n_fa, 30.0, seed=4)
        ep_rec = simulate(n_ep, 30.0, seed=5)
        cfg = fit_cfg(args, kinds="RRPR")
        fitted = fit(train, cfg, "main")
        empty = unmonitored_axes(fitted)
        if len(empty) == fitted.n_axes:
            raise SystemExit("detection benchmark: no polynomial on any axis (nothing "
                             "to watch); raise --th or give more training trajectories")
        oracle = OracleModel.from_model(fitted)
        peer = peer_for(fitted, train, quick)
        exc = at.Excitation(cal)
        allowance_s = args.window * fitted.features.dt
        say(f"detection benchmark{' (quick)' if quick else ''}: fitted th {cfg.th:g} "
            f"degree {cfg.degree} {cfg.library} {cfg.fit_mode}, n_m "
            f"{[a.n_models for a in fitted.axes]}, #coeffs "
            f"{[a.n_coeffs for a in fitted.axes]}")
        if empty:
            say(f"   axes {','.join(map(str, empty))} have no polynomial: {NOT_MONITORED} "
                "(no residual, no η); raise --th to watch them")
        say(f"calibration: calibrate_axis per metric on simulate({n_cal}, 30 s, seed=3); "
            f"window T={args.window} samples ({allowance_s:g} s), eq. (2) FA={args.fa:g}, "
            f"r={args.r}; AlarmParams(on_delay={params.on_delay:g}, off_delay="
            f"{params.off_delay:g}, clear_ratio={params.clear_ratio:g})")
        say(f"false alarms: simulate({n_fa}, 30 s, seed=4); episodes: simulate({n_ep}, "
            f"30 s, seed=5), fault on rows [{SPAN[0]:.3f}, {SPAN[1]:.3f}) of each "
            f"trajectory (the middle 10 s), detection = faulty axis goes active in "
            f"[fault start, fault end + {allowance_s:g} s)")
        say(f"excited: {exc.rule.describe()}")

        results = {"machine": machine(), "args": vars(args), "fit_config": vars(cfg),
                   "n_models": {"fitted": [a.n_models for a in fitted.axes]},
                   "excitation": exc.rule.describe(), "grid": GRID}

        # ---- Table 6 / Figs. 10-11
        if not args.no_table6:
            ths = [args.th] if quick else sorted({0.1, 0.3})
            by_th = {}
            for th in ths:
                by_th[th] = fitted if th == args.th else fit(train, fit_cfg(args, th, "RRPR"),
                                                             f"th={th:g}")
            etas, cross, figs, info = table6(args, by_th, OracleModel.from_model(fitted), cal,
                                             n6, args.window, params, tag)
            t1, t2 = table6_text(etas, cross)
            say(f"\n== Table 6: eta of eq. (2), mean metric T={args.window}, FA={args.fa:g}, "
                f"on simulate({n_cal}, 30 s, seed=3) (paper: its own data, T=10000)")
            say(t1)
            say(f"\n== Figs. 10-11: simulate({n6}, 30 s, seed=2), relative {PAPER['relative']}"
                f", friction {PAPER['friction']}, bias {PAPER['bias']} at "
                f"{', '.join(f'{c:.0f}' for c in info['centres_s'])} s +- "
                f"{info['half_width_s']:.0f} s, one fault axis at a time (r=2); max M/eta "
                "over the fault interval + T")
            say(t2)
            results["table6"] = {"eta": etas, "cross_talk": cross, "figures": figs, **info}
            log(f"table 6 done at {time.perf_counter() - t_start:.0f} s")

        # ---- episodes and false alarms (simulator)
        models = {"fitted": fitted, "oracle": oracle, "hgb": peer}
        sim, text = run_block("simulator", models, cal, fa_rec, ep_rec, metrics, cal_cfg,
                              params, SPAN, allowance_s, exc)
        say(text)
        rate_plot(sim["summary"], sim["names"], metrics, sim["n_axes"],
                  OUT / f"detection_rates{tag}.png",
                  "detection rate vs size (simulator; fitted -, oracle --, hgb :)")
        results["simulator"] = {
            **block_json(sim),
            "n_trajectories": {"calibration": n_cal, "false_alarm": n_fa, "episodes": n_ep}}
        log(f"simulator done at {time.perf_counter() - t_start:.0f} s")

    # ---- Schunk
    if args.no_schunk:
        say("\n(Schunk part skipped: --no-schunk)")
    elif not SCHUNK.exists():
        say(f"\nnote: {SCHUNK} not found; Schunk part skipped")
    else:
        from pwmp.models.core.recording import load_recording

        rec = load_recording(SCHUNK)
        ids = rec.trajectory_ids()
        splits = {"requested": (ids[:20], ids[20:40], ids[40:]),
                  "interleaved": (ids[ids % 5 < 2], ids[ids % 5 == 2], ids[ids % 5 > 2])}
        results["schunk"] = {}
        for split, (tr_ids, cal_ids, te_ids) in splits.items():
            if quick:
                te_ids = te_ids[:10]
            res = schunk_block(args, rec, split, tr_ids, cal_ids, te_ids, metrics,
                               cal_cfg, params, quick, tag, say)
            results["schunk"][split] = res
    wall = time.perf_counter() - t_start
    say(f"\nwall time {wall:.0f} s")
    results["wall_seconds"] = wall
    results["text"] = "\n".join(out_text)
    save_json(f"detection_benchmark{tag}.json", results)
    (OUT / f"detection_benchmark{tag}.txt").write_text("\n".join(out_text) + "\n")


if __name__ == "__main__":
    main()
