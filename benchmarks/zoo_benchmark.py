"""Zoo benchmark: today's defaults judged on robots nobody tuned on (issue 11).

    python benchmarks/zoo_benchmark.py [--quick] [--split development|held-out|both]
        [--robots NAME,...] [--fa-hours 10] [--no-schunk] [--tag T]

Per robot of ``benchmarks/zoo_robots.py``: fit with the defaults
(``fit_model(rec, FitConfig(), calibrate=calibrate_model)``, in a forked child: wall
time and peak RSS), literal Algorithm 1 (``FitConfig(mode="literal")``), the explicit
regressor peer (``detection_common.RegressorPeer``, HGB per axis) and the oracle (exact
dynamics, min over the hidden contexts present in each trajectory). All four are
scored by the same code (``zoo_scoring``) on separate recordings: held-out M95 (eq. 22)
beside the zero predictor's, sensitivity (``pwmp.models.fit.evaluate``), fault episodes
of eqs. (30)-(32) (detection rate, median delay, localisation, chattering), alarm onsets
per hour on long healthy recordings. A fault is *detectable* when the oracle detects it.
Output: benchmarks/out/zoo{tag}.json, zoo{tag}.md, zoo_rates{tag}.png; progress on
stderr. See docs/zoo.md.
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from collections import defaultdict
from dataclasses import replace

import numpy as np
from _common import OUT, SCHUNK, log, machine, save_json, table
from detection_common import RegressorPeer, median
from zoo_report import write_report
from zoo_robots import DEVELOPMENT, HELD_OUT, SEEDS
from zoo_scoring import (
    Scored,
    calibrate,
    count_onsets,
    healthy_onsets,
    measured,
    oracle_factory,
    usable,
)

from pwmp.models.core.calibration import calibrate_model
from pwmp.models.core.modelfile import dumps, loads
from pwmp.models.fit import autotune as at
from pwmp.models.fit.evaluate import axis_scores, evaluate
from pwmp.models.fit.fitting import FitConfig, fit_model
from pwmp.models.sim.faults import velocity
from pwmp.models.sim.zoo import robot

FULL_GRID = {"relative": (0.02, 0.03, 0.05, 0.10), "friction": (0.10,), "bias": (0.12,)}
PAPER = dict(at.PAPER_FAULTS)
ALLOWANCE_S = 2.0


def parse():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--quick", action="store_true",
                   help="development smoke run: scara-1 and ur5-1, small data")
    p.add_argument("--split", default="both", choices=("development", "held-out", "both"))
    p.add_argument("--robots", default="", help="only these robots (comma list)")
    p.add_argument("--fa-hours", type=float, default=None,
                   help="healthy hours per robot for false alarms (default 10; quick 0.25)")
    p.add_argument("--fa-max-rows", type=int, default=None,
                   help="cap the healthy false-alarm rows per robot (hours = rows/rate)")
    p.add_argument("--fit-trajectories", type=int, default=None,
                   help="fit trajectories per robot (default 16; quick 6)")
    p.add_argument("--rows-per-trajectory", type=int, default=None,
                   help="trajectory length in rows, clipped to 6-30 s (default 6000; "
                   "quick 1500)")
    p.add_argument("--merge", default="",
                   help="comma list of tags: combine their JSON into one report, no run")
    p.add_argument("--schunk", default=str(SCHUNK), metavar="PATH",
                   help="the real recording (default ../shared/data/schunk_lwa4p.csv.gz "
                   "beside the repository); skipped when absent")
    p.add_argument("--no-schunk", action="store_true")
    p.add_argument("--tag", default="")
    return p.parse_args()


def sizes(args):
    """(fit trajectories, test, episodes, seconds per trajectory at rate)."""
    rows = args.rows_per_trajectory or (1500 if args.quick else 6000)

    def dur(rate):
        return float(np.clip(rows / rate, 6.0, 30.0))
    n_fit = args.fit_trajectories or (6 if args.quick else 16)
    return (n_fit, 2, 3, dur) if args.quick else (n_fit, 3, 4, dur)


def _fit(rec, cfg):
    return dumps(fit_model(rec, cfg, calibrate=calibrate_model))[0]


def fit_measured(rec, cfg, label):
    data, err, wall, rss = measured(_fit, rec, cfg)
    if err:
        log(f"  {label}: fit failed: {err}")
        return None, {"error": err, "fit_wall_s": wall, "peak_rss_gb": rss / 2**30}
    model = loads(data)
    info = {"fit_wall_s": wall, "peak_rss_gb": rss / 2**30,
            "n_m": [a.n_models for a in model.axes],
            "n_coeffs": int(sum(a.n_coeffs for a in model.axes))}
    log(f"  {label}: n_m {info['n_m']}, {info['n_coeffs']} coeffs, {wall:.1f} s, "
        f"{info['peak_rss_gb']:.2f} GB")
    return model, info


def precision(scored: Scored, rec):
    """Per axis M95 (eq. 22) and sensitivity (10 % relative error) on healthy ``rec``."""
    if scored.oracle_of is None:
        ev = evaluate(scored.model, rec)["axes"]
        return ([ev[str(k)]["percentiles"]["95"] for k in sorted(map(int, ev))],
                [ev[str(k)]["sensitivity"] for k in sorted(map(int, ev))])
    es, efs, ys = [], [], []
    for k in rec.trajectory_ids():
        m, tr = scored.view(rec, k, with_pred=False)
        es.append(m.residuals(tr.X, tr.tau))
        efs.append(m.residuals(tr.X, tr.tau * 1.1))
        ys.append(tr.tau / np.array([a.y_scale for a in m.axes]))
    e, ef, y = (np.vstack(v) for v in (es, efs, ys))
    m95 = [axis_scores(e[:, a], y[:, a], 1)["percentiles"]["95"] for a in range(y.shape[1])]
    sens = [float(np.mean(ef[:, a]) / np.mean(e[:, a])) if np.mean(e[:, a]) > 0
            else math.inf for a in range(y.shape[1])]
    return m95, sens


def zero_m95(model, rec):
    from pwmp.models.fit.evaluate import model_inputs

    _, tau, _ = model_inputs(model, rec)
    y = tau / np.array([a.y_scale for a in model.axes])
    return [axis_scores(np.abs(y[:, a]), y[:, a], 1)["percentiles"]["95"]
            for a in range(y.shape[1])]


def episodes(models, cals, ep_rec, grid, excitation):
    """(model, kind, size, axis, traj) -> (excited, detected, delay, localised ok,
    onsets in the window or None)."""
    dirs = at.fault_directions(ep_rec, list(grid))
    qd = velocity(ep_rec)
    starts = {k: int(np.flatnonzero(ep_rec.trajectory == k)[0])
              for k in ep_rec.trajectory_ids()}
    out = {}
    for s in models:
        t0 = time.perf_counter()
        c = cals[s.name]
        for k in ep_rec.trajectory_ids():
            m, tr = s.view(ep_rec, k)
            if tr is None:
                continue
            L = tr.rows.size
            a0, a1 = L // 3, 2 * L // 3
            allowance = round(ALLOWANCE_S / m.features.dt)
            Mh, indh = at.healthy_metric(c, tr)
            g = starts[k] + tr.rows
            for axis in range(1, m.n_axes + 1):
                for kind, szs in grid.items():
                    exc = excitation(kind, axis, tr.tau[a0:a1, axis - 1],
                                     qd[g[a0:a1], axis - 1])
                    for size in szs:
                        key = (s.name, kind, size, axis, int(k))
                        if not exc or not c[axis - 1].calibrated:
                            out[key] = (exc, None if exc else False, math.nan, None, None)
                            continue
                        tau_f = tr.tau[:, axis - 1] + size * dirs[(kind, axis)][g]
                        r = at.run_episode(m, c, Mh, indh, tr, axis, tau_f, a0, a1,
                                           allowance, chunk=125)
                        ons = (count_onsets(s, c, ep_rec, k, axis, tau_f, tr.rows,
                                            tr.t[a0], tr.t[a1 - 1])
                               if PAPER.get(kind) == size else None)
                        out[key] = (True, r.detected, r.delay,
                                    None if r.localised is None else r.localised == axis,
                                    ons)
        log(f"  episodes {s.name}: {time.perf_counter() - t0:.1f} s")
    return out


def summarise_episodes(ep, names, oracle="oracle"):
    """(model, kind, size) -> excited, detected, detectable, rate, rel. rate, delay,
    localisation, chattering; ``detected`` None (unmonitored) counts as missed."""
    g = defaultdict(list)
    for (n, kind, size, axis, k), v in ep.items():
        g[(n, kind, size)].append(((axis, k), v))
    out = {}
    for (n, kind, size), items in g.items():
        o = {key: v for key, v in (g.get((oracle, kind, size)) or [])}
        exc = [(key, v) for key, v in items if v[0]]
        det = [v for _, v in exc if v[1]]
        dtb = [(key, v) for key, v in exc if key in o and o[key][1]]
        out[(n, kind, size)] = {
            "excited": len(exc), "detected": len(det),
            "rate": len(det) / len(exc) if exc else math.nan,
            "detectable": len(dtb) if o else None,
            "rel_rate": (sum(1 for _, v in dtb if v[1]) / len(dtb)) if dtb else math.nan,
            "median_delay": median([v[2] for v in det]),
            "loc_ok": sum(1 for v in det if v[3]), "loc_n": sum(1 for v in det
                                                               if v[3] is not None),
            "onsets_per_episode": (float(np.mean([v[4] for v in det if v[4] is not None]))
                                   if any(v[4] is not None for v in det) else math.nan)}
    return out


def false_alarm_hours(bot, motion, models, cals, hours, dur, fit_model_):
    """Alarm onsets per hour of each model on ``hours`` of healthy data (chunks)."""
    n_traj = max(1, math.ceil(hours * 3600.0 / dur))
    chunk = 20
    tot = {s.name: np.zeros(fit_model_.n_axes, dtype=int) for s in models}
    rows = dict.fromkeys(tot, 0)
    t0 = time.perf_counter()
    for c0 in range(0, n_traj, chunk):
        n = min(chunk, n_traj - c0)
        rec, truth = bot.simulate(n, dur, SEEDS["false_alarms"] * 1000 + c0 // chunk,
                                  motion=motion, **({"shift_start_s": c0 * dur}
                                                    if hasattr(bot, "effects") else {}))
        TRUTHS[rec.source] = truth
        for s in models:
            r = healthy_onsets(s, cals[s.name], rec)
            tot[s.name] += r["onsets"]
            rows[s.name] += r["rows"]
        TRUTHS.pop(rec.source)
        if (c0 // chunk) % 10 == 0:
            log(f"  false alarms: {c0 + n}/{n_traj} trajectories "
                f"({time.perf_counter() - t0:.0f} s)")
    dt = fit_model_.features.dt
    return {n: {"onsets": int(v.sum()), "per_axis": v.tolist(),
                "hours": rows[n] * dt / 3600.0,
                "per_hour": v.sum() / (rows[n] * dt / 3600.0) if rows[n] else math.nan}
            for n, v in tot.items()}


TRUTHS: dict = {}


def run_robot(name, motion, split, args):
    n_fit, n_test, n_ep, dur_of = sizes(args)
    bot = robot(name)
    dur = dur_of(bot.rate_hz)
    log(f"== {name} ({split}): {bot.n_axes} axes, {bot.rate_hz:g} Hz, motion "
        f"{motion or getattr(bot, 'default_motion', 'ptp')}, {n_fit} x {dur:g} s fit")
    sim = {}
    for role, n in (("fit", n_fit), ("test", n_test), ("episodes", n_ep)):
        sim[role] = bot.simulate(n, dur, SEEDS[role], motion=motion)
        TRUTHS[sim[role][0].source] = sim[role][1]
    fit_rec = sim["fit"][0]
    res = {"robot": name, "split": split, "n_axes": bot.n_axes, "rate_hz": bot.rate_hz,
           "motion": motion, "trajectory_s": dur, "fit_rows": fit_rec.n_samples}
    fitted, res["fitted"] = fit_measured(fit_rec, FitConfig(), f"{name} defaults")
    literal, res["literal"] = fit_measured(fit_rec, FitConfig(mode="literal"),
                                           f"{name} literal")
    if fitted is None:
        return res
    ids = fit_rec.trajectory_ids()
    cal_ids = ids[3::4]
    cal_rec = fit_rec.select_trajectories(cal_ids)
    scale = [a.y_scale for a in fitted.axes]
    t0 = time.perf_counter()
    peer = RegressorPeer(fitted.features, scale).fit(
        fit_rec.select_trajectories(np.setdiff1d(ids, cal_ids)),
        max_iter=60 if args.quick else 200, max_rows=15000 if args.quick else 40000)
    res["peer"] = {"fit_wall_s": time.perf_counter() - t0}
    models = [Scored("fitted", fitted)]
    if literal is not None:
        models.append(Scored("literal", literal))
    models += [Scored("hgb", peer),
               Scored("oracle", None, oracle_factory(bot, TRUTHS, fitted.features, scale))]
    cals = {s.name: usable([a.calibration for a in s.model.axes])
            for s in models if s.name in ("fitted", "literal")}
    for s in models[-2:]:
        cals[s.name] = calibrate(s, cal_rec)
    test_rec = sim["test"][0]
    res["zero_m95"] = zero_m95(fitted, test_rec)
    for s in models:
        m95, sens = precision(s, test_rec)
        res.setdefault(s.name, {}).update(m95=m95, sensitivity=sens)
    grid = FULL_GRID
    ep = episodes(models, cals, sim["episodes"][0], grid, at.Excitation(fit_rec))
    res["episodes"] = {f"{n}|{k}|{s:g}": v for (n, k, s), v in
                       summarise_episodes(ep, [s.name for s in models]).items()}
    hours = args.fa_hours if args.fa_hours is not None else (0.25 if args.quick else 10.0)
    if args.fa_max_rows:
        hours = min(hours, args.fa_max_rows / bot.rate_hz / 3600.0)
    res["false_alarms"] = false_alarm_hours(bot, motion, models, cals, hours, dur, fitted)
    for r in sim.values():
        TRUTHS.pop(r[0].source, None)
    return res


# ------------------------------------------------------------------ Schunk (real case)
def run_schunk(args):
    from pathlib import Path

    from pwmp.models.core.recording import load_recording

    if not Path(args.schunk).exists():
        log(f"note: {args.schunk} not found; skipping the Schunk part")
        return None
    rec = load_recording(args.schunk)
    ids = rec.trajectory_ids()
    train, test = rec.select_trajectories(ids[:20]), rec.select_trajectories(ids[20:])
    log(f"== schunk (real, held-out): {train.n_samples} fit rows, {test.n_samples} test")
    res = {"robot": "schunk-lwa4p", "split": "held-out", "n_axes": train.n_axes,
           "fit_rows": train.n_samples, "rate_hz": 1.0 / float(np.median(np.diff(train.t)))}
    fitted, res["fitted"] = fit_measured(train, FitConfig(), "schunk defaults")
    literal, res["literal"] = fit_measured(train, FitConfig(mode="literal"),
                                           "schunk literal")
    if fitted is None:
        return res
    models = [Scored("fitted", fitted)] + ([Scored("literal", literal)] if literal else [])
    cals = {s.name: usable([a.calibration for a in s.model.axes]) for s in models}
    res["zero_m95"] = zero_m95(fitted, test)
    for s in models:
        m95, sens = precision(s, test)
        res[s.name].update(m95=m95, sensitivity=sens)
    ep = episodes(models, cals, test, FULL_GRID, at.Excitation(train))
    res["episodes"] = {f"{n}|{k}|{s:g}": v for (n, k, s), v in
                       summarise_episodes(ep, [s.name for s in models]).items()}
    res["false_alarms"] = {}
    for s in models:
        r = healthy_onsets(s, cals[s.name], test)
        h = r["rows"] * fitted.features.dt / 3600.0
        res["false_alarms"][s.name] = {"onsets": int(r["onsets"].sum()), "hours": h,
                                       "per_axis": r["onsets"].tolist(),
                                       "per_hour": r["onsets"].sum() / h if h else math.nan}
    return res


# ------------------------------------------------------------------ report



def merge(tags, out_tag):
    import json

    results, metas = [], []
    for t in tags:
        d = json.loads((OUT / f"zoo{t}.json").read_text())
        results += d["robots"]
        metas.append(d["meta"])
    order = {"development": 0, "held-out": 1}
    results.sort(key=lambda r: order[r["split"]])
    meta = dict(metas[0], merged=tags, wall_s=sum(m["wall_s"] for m in metas),
                argv=["--merge", ",".join(tags), "--tag", out_tag],
                runs=[m.get("argv") for m in metas])
    print(write_report(results, meta, out_tag))
    save_json(f"zoo{out_tag}.json", {"meta": meta, "robots": results})


def main():
    args = parse()
    if args.merge:
        return merge(args.merge.split(","), args.tag)
    t0 = time.perf_counter()
    lists = []
    if args.split in ("development", "both"):
        lists += [(n, m, "development") for n, m in DEVELOPMENT]
    if args.split in ("held-out", "both"):
        lists += [(n, m, "held-out") for n, m in HELD_OUT]
    only = [r for r in args.robots.split(",") if r]
    if only:
        lists = [x for x in lists if x[0] in only]
    if args.quick and not only:  # for developing: two development robots, no held-out
        lists = [x for x in lists if x[0] in ("scara-1", "ur5-1")]
    results = []
    for name, motion, split in lists:
        r0 = time.perf_counter()
        results.append(run_robot(name, motion, split, args))
        results[-1]["wall_s"] = time.perf_counter() - r0
        log(f"   {name} done in {results[-1]['wall_s']:.0f} s")
        save_json(f"zoo{args.tag}.partial.json", {"robots": results})
    if not args.no_schunk and args.split in ("held-out", "both") and \
            ("schunk" in only if only else not args.quick):
        r0 = time.perf_counter()
        s = run_schunk(args)
        if s is not None:
            s["wall_s"] = time.perf_counter() - r0
            results.append(s)
    meta = {"machine": machine(), "quick": args.quick, "split": args.split,
            "fa_hours": args.fa_hours, "argv": sys.argv[1:], "wall_s": time.perf_counter() - t0,
            "fit_config": vars(FitConfig()), "grid": FULL_GRID,
            "schunk": args.schunk}
    text = write_report(results, meta, args.tag)
    print(text)
    save_json(f"zoo{args.tag}.json", {"meta": meta, "robots": results})


if __name__ == "__main__":
    main()
