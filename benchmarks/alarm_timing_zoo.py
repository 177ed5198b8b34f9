"""Alarm timing on the zoo's DEVELOPMENT robots: chattering beside detection and delay.

    cd benchmarks && python alarm_timing_zoo.py [--robots scara-1,scara-2]
        [--off 0,1,2,3] [--clear 0.8,0.95] [--on 0] [--fa-hours 0.5] [--tag T]
        [--rescore TAGS]

Per robot (``zoo_robots.DEVELOPMENT`` only; a held-out name is refused): the fit with
today's defaults (``fit_model(rec, FitConfig(), calibrate=calibrate_model)``, cached
under ``benchmarks/out/``) and the oracle (exact dynamics, calibrated on the fit's
calibration trajectories as in ``zoo_benchmark.py``). For every (on_delay, off_delay,
clear_ratio) of the grid, the zoo's own fault episodes (``zoo_episodes.episodes``: the
paper's faults of eqs. 30-32 and λ_r 5 %, every axis, middle third of each trajectory,
detected = an onset of the faulty axis in [fault start, fault end + 2 s)) and alarm
onsets on healthy data (``zoo_scoring.healthy_onsets``), all with those
:class:`~pwmp.models.core.alarms.AlarmParams`. Output: ``benchmarks/out/
alarm_timing_zoo{tag}.{json,txt}``, with the joint choice of the defaults
(:func:`joint_choice`, on ``alarm_timing.json`` of ``alarm_timing_benchmark.py`` and
these rows). See docs/alarm_timing.md.
"""

from __future__ import annotations

import argparse
import math
import time

import numpy as np
from _common import OUT, log, machine, save_json, table
from detection_common import median
from zoo_benchmark import TRUTHS, simulated
from zoo_episodes import PAPER, calibration_split, chattering, episodes
from zoo_robots import DEVELOPMENT, SEEDS
from zoo_scoring import Scored, calibrate, healthy_onsets, oracle_factory, usable

from pwmp.models.core.alarms import AlarmParams
from pwmp.models.core.calibration import calibrate_model
from pwmp.models.core.modelfile import load_model, save_model
from pwmp.models.core.records import CalibrationConfig
from pwmp.models.fit import autotune as at
from pwmp.models.fit.fitting import FitConfig, fit_model
from pwmp.models.sim.zoo import robot

#: the paper's faults and λ_r 5 %, as alarm_timing_benchmark.FAULTS
GRID = {"relative": (0.05, PAPER["relative"]), "friction": (PAPER["friction"],),
        "bias": (PAPER["bias"],)}


def parse():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--robots", default="scara-1,scara-2",
                   help="DEVELOPMENT robots only (benchmarks/zoo_robots.py)")
    p.add_argument("--on", default="0")
    p.add_argument("--off", default="0,1,2,3")
    p.add_argument("--clear", default="0.8,0.95")
    p.add_argument("--fit-trajectories", type=int, default=8)
    p.add_argument("--episode-trajectories", type=int, default=4)
    p.add_argument("--rows-per-trajectory", type=int, default=3000)
    p.add_argument("--fa-hours", type=float, default=0.5)
    p.add_argument("--tag", default="")
    p.add_argument("--rescore", default=None, metavar="TAGS",
                   help="no run: the rows of alarm_timing_zoo{T}.json for each tag T of "
                   "this comma list ('' for no tag), table and joint choice again, "
                   "written under --tag")
    args = p.parse_args()
    dev = {n for n, _ in DEVELOPMENT}
    bad = [r for r in args.robots.split(",") if r not in dev]
    if bad:
        p.error(f"not DEVELOPMENT robots (benchmarks/zoo_robots.py): {', '.join(bad)}")
    return args


def floats(text):
    return tuple(float(x) for x in text.split(",") if x)


def cached_fit(bot, rec, n_fit, rows):
    path = OUT / f"alarm_timing_zoo_{bot.name}_{n_fit}x{rows}.pwmp"
    if path.exists():
        model = load_model(path)
        if model.metadata.get("bench_fit_config") == repr(FitConfig()):
            return model
    model = fit_model(rec, FitConfig(), calibrate=calibrate_model)
    model.metadata["bench_fit_config"] = repr(FitConfig())
    save_model(model, path)
    return load_model(path)


def fitted_and_oracle(bot, fit_rec, n_fit, rows):
    """(fitted model, [Scored fitted, Scored oracle], their calibrations): the fit of
    :func:`cached_fit`, the oracle calibrated on the fit's calibration trajectories (as
    ``zoo_benchmark.py``); the truths of ``fit_rec`` must be in ``TRUTHS``."""
    fitted = cached_fit(bot, fit_rec, n_fit, rows)
    _, cal_ids = calibration_split(fit_rec.trajectory_ids())
    scale = [a.y_scale for a in fitted.axes]
    models = [Scored("fitted", fitted),
              Scored("oracle", None, oracle_factory(bot, TRUTHS, fitted.features, scale))]
    cals = {"fitted": usable([a.calibration for a in fitted.axes]),
            "oracle": calibrate(models[1], fit_rec.select_trajectories(cal_ids),
                                CalibrationConfig.from_dict(FitConfig().calibration))}
    return fitted, models, cals


def setting_row(robot_name, name, params, ep, fa):
    """The figures of one model and setting: paper faults and λ_r 5 % together."""
    exc = [v for (n, *_), v in ep.items() if n == name and v[0]]
    det = [v for v in exc if v[1]]
    ch = chattering(exc)
    return {"robot": robot_name, "model": name, "on_delay": params.on_delay,
            "off_delay": params.off_delay, "clear_ratio": params.clear_ratio,
            "episodes": len(exc), "detected": len(det),
            "detection_rate": len(det) / len(exc) if exc else math.nan,
            "median_delay": median([v[2] for v in det]),
            **{mine: ch[theirs] for mine, theirs in CHATTER.items()},
            "fa_onsets": fa["onsets"], "fa_per_hour": fa["per_hour"]}


#: the built-in benchmark's names of zoo_episodes.chattering's figures
CHATTER = {"onsets_mean": "onsets_per_episode", "one_onset": "one_onset_share",
           "onsets_max": "onsets_max", "onsets_per_min": "onsets_per_minute"}


HEAD = ["robot", "model", "on s", "off s", "clear", "det %", "det n", "delay s",
        "onsets/ep", "max", "1 onset %", "onsets/min", "FA/h"]


def cells(r):
    return [r["robot"], r["model"], f"{r['on_delay']:g}", f"{r['off_delay']:g}",
            f"{r['clear_ratio']:g}", f"{100 * r['detection_rate']:.1f}",
            f"{r['detected']}/{r['episodes']}", f"{r['median_delay']:.2f}",
            f"{r['onsets_mean']:.2f}", r["onsets_max"],
            f"{100 * r['one_onset']:.0f}", f"{r['onsets_per_min']:.2f}", f"{r['fa_per_hour']:.1f}"]


def run_robot(name, grid, args):
    bot, motion = robot(name), dict(DEVELOPMENT)[name]
    dur = float(np.clip(args.rows_per_trajectory / bot.rate_hz, 6.0, 30.0))
    cache = OUT / "zoo_cache"
    sim = {role: simulated(bot, n, dur, SEEDS[role], motion, cache=cache)
           for role, n in (("fit", args.fit_trajectories),
                           ("episodes", args.episode_trajectories))}
    for rec, truth in sim.values():
        TRUTHS[rec.source] = truth
    fit_rec, ep_rec = sim["fit"][0], sim["episodes"][0]
    t0 = time.perf_counter()
    fitted, models, cals = fitted_and_oracle(bot, fit_rec, args.fit_trajectories,
                                             args.rows_per_trajectory)
    log(f"== {name}: {bot.rate_hz:g} Hz, {dur:g} s trajectories, fit "
        f"{time.perf_counter() - t0:.0f} s")
    n_fa = max(1, math.ceil(args.fa_hours * 3600.0 / dur))
    fa_rec, fa_truth = simulated(bot, n_fa, dur, SEEDS["false_alarms"] * 1000,
                                 motion, None, cache)
    TRUTHS[fa_rec.source] = fa_truth
    excitation = at.Excitation(fit_rec)
    rows = []
    for p in grid:
        t1 = time.perf_counter()
        ep = episodes(models, cals, ep_rec, GRID, excitation, params=p)
        for s in models:
            h = healthy_onsets(s, cals[s.name], fa_rec, p)
            hours = h["rows"] * fitted.features.dt / 3600.0
            fa = {"onsets": int(h["onsets"].sum()),
                  "per_hour": h["onsets"].sum() / hours if hours else math.nan}
            rows.append(setting_row(name, s.name, p, ep, fa))
            log("  " + " ".join(map(str, cells(rows[-1]))))
        log(f"  setting done in {time.perf_counter() - t1:.0f} s")
    for rec, _ in [*sim.values(), (fa_rec, None)]:
        TRUTHS.pop(rec.source, None)
    return rows, {"rate_hz": bot.rate_hz, "trajectory_s": dur,
                  "fa_hours": n_fa * dur / 3600.0}


def key(r):
    return (r["on_delay"], r["off_delay"], r["clear_ratio"])


def joint_choice(builtin_rows, zoo_rows):
    """:func:`alarm_timing_benchmark.choose` on the built-in SCARA's rows, a setting
    qualifying only when it also qualifies on every (robot, model) of the zoo against
    that group's TODAY row (the settings of both grids)."""
    from alarm_timing_benchmark import TODAY, choose, qualifies

    groups = {}
    for r in zoo_rows:
        groups.setdefault((r["robot"], r["model"]), {})[key(r)] = r
    today = (TODAY.on_delay, TODAY.off_delay, TODAY.clear_ratio)
    if not groups or any(today not in g for g in groups.values()):
        return None
    base = next(r for r in builtin_rows if key(r) == today)

    def on_the_zoo(r):
        return all(key(r) in g and qualifies(g[key(r)], g[today])
                   for g in groups.values())
    return choose(builtin_rows, base, also=on_the_zoo)


def main():
    args = parse()
    t0 = time.perf_counter()
    grid = [AlarmParams(on_delay=a, off_delay=b, clear_ratio=c)
            for a in floats(args.on) for b in floats(args.off)
            for c in floats(args.clear)]
    rows, meta = [], {}
    if args.rescore is not None:
        import json

        for t in args.rescore.split(","):
            old = json.loads((OUT / f"alarm_timing_zoo{t}.json").read_text())
            rows += old["rows"]
            meta.update(old["robots"])
        for r in rows:   # rows saved under zoo_episodes.chattering's names
            for mine, theirs in CHATTER.items():
                r.setdefault(mine, r.get(theirs))
    else:
        for name in args.robots.split(","):
            r, meta[name] = run_robot(name, grid, args)
            rows += r
    rows.sort(key=lambda r: (r["model"], r["robot"]))
    import json

    builtin = OUT / "alarm_timing.json"
    chosen = (joint_choice(json.loads(builtin.read_text())["rows"], rows)
              if builtin.exists() else None)
    choice = ("no joint choice: run alarm_timing_benchmark.py first"
              if not builtin.exists() else "joint choice: none of the grid qualifies"
              if chosen is None else
              f"joint choice (built-in SCARA {builtin.name} and every robot and model "
              f"above): on_delay {chosen['on_delay']:g} s, off_delay "
              f"{chosen['off_delay']:g} s, clear_ratio {chosen['clear_ratio']:g}")
    text = "\n".join([
        f"alarm timing on the zoo's development robots: {args.fit_trajectories} fit x "
        f"{args.rows_per_trajectory} rows, {args.episode_trajectories} episode "
        f"trajectories, faults " + ", ".join(f"{k} {s:g}" for k, v in GRID.items()
                                            for s in v)
        + "; detected = onset of the faulty axis in [fault start, fault end + 2 s); "
        "onsets counted in that window; FA/h on "
        + ", ".join(f"{n} {m['fa_hours']:.2f} h" for n, m in meta.items()),
        "", table(HEAD, [cells(r) for r in rows]), "", choice,
        f"wall time {time.perf_counter() - t0:.0f} s"])
    print(text, flush=True)
    save_json(f"alarm_timing_zoo{args.tag}.json",
              {"machine": machine(), "args": vars(args), "robots": meta, "rows": rows,
               "chosen": None if chosen is None else dict(zip(
                   ("on_delay", "off_delay", "clear_ratio"), key(chosen))),
               "text": text})
    (OUT / f"alarm_timing_zoo{args.tag}.txt").write_text(text + "\n")


if __name__ == "__main__":
    main()
