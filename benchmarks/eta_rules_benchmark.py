"""Rules for η compared on the zoo's DEVELOPMENT robots (issue 12, thresholds).

    python benchmarks/eta_rules_benchmark.py [--robots scara-1,scara-2] [--folds 4]
        [--fit-trajectories 8] [--rows-per-trajectory 1500] [--fa-hours 1] [--tag T]

Per robot: one default fit on all fit trajectories, the out-of-fold candidate errors
of every trajectory (``pwmp.models.fit.crossfit.out_of_fold``, K folds), then each rule
of :data:`RULES` calibrates η on them (``calibrate_model(..., candidates=...)``); the
oracle (``pwmp.models.sim.oracle``, exact dynamics) is calibrated by the same code and
rule on the same trajectories. The row ``holdout eq2`` is the previous default (fit on
3/4 of the trajectories, eq. 2 on every 4th). Each is scored by the zoo benchmark's
code: the paper's faults (eqs. 30-32) and λ_r 5 % in fault episodes (detection rate of
the excited ones), alarm onsets per hour on long healthy recordings, and the share of
out-of-fold calibration instants with M ≥ η. DEVELOPMENT robots only (the zoo protocol).
Output: benchmarks/out/eta_rules{tag}.json and .md; progress on stderr.
"""

from __future__ import annotations

import argparse
import copy
import math
import sys
import time

import numpy as np
from _common import log, save_json
from pwmp.models.core.calibration import CalibrationConfig, calibrate_model
from pwmp.models.fit import autotune as at
from pwmp.models.fit.crossfit import out_of_fold
from pwmp.models.fit.fitting import FitConfig, fit_model, training_matrix
from pwmp.models.sim.zoo import robot
from zoo_benchmark import TRUTHS, episodes, false_alarm_hours
from zoo_robots import DEVELOPMENT, SEEDS
from zoo_scoring import Scored, calibrate, oracle_factory, usable

#: name -> CalibrationConfig overrides
RULES = {
    "eq2 FA .01 r 2": {"method": "eq2", "fa": 0.01, "r": 2},
    "q .999": {"method": "quantile", "quantile": 0.999, "margin": 1.0},
    "q .999 x1.5": {"method": "quantile", "quantile": 0.999, "margin": 1.5},
    "trajmax x1": {"method": "trajmax", "quantile": 1.0, "margin": 1.0},
    "trajmax x1.25": {"method": "trajmax", "quantile": 1.0, "margin": 1.25},
    "trajmax x1.5": {"method": "trajmax", "quantile": 1.0, "margin": 1.5},
}
GRID = {"relative": (0.05, 0.10), "friction": (0.10,), "bias": (0.12,)}
PAPER = dict(at.PAPER_FAULTS)


def parse():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--robots", default="scara-1,scara-2")
    p.add_argument("--folds", type=int, default=CalibrationConfig.folds)
    p.add_argument("--fit-trajectories", type=int, default=8)
    p.add_argument("--rows-per-trajectory", type=int, default=1500)
    p.add_argument("--fa-hours", type=float, default=1.0)
    p.add_argument("--tag", default="")
    return p.parse_args()


def rates(ep, name):
    """Detection rate of the excited episodes: paper faults pooled, and λ_r 5 %."""
    paper = [v for (n, kind, size, _, _), v in ep.items()
             if n == name and PAPER.get(kind) == size and v[0]]
    small = [v for (n, kind, size, _, _), v in ep.items()
             if n == name and kind == "relative" and size == 0.05 and v[0]]

    def r(vs):
        return sum(1 for v in vs if v[1]) / len(vs) if vs else math.nan
    return r(paper), r(small), len(paper)


def run_robot(name, motion, args):
    bot = robot(name)
    dur = float(np.clip(args.rows_per_trajectory / bot.rate_hz, 6.0, 30.0))
    log(f"== {name}: {bot.n_axes} axes, {bot.rate_hz:g} Hz, "
        f"{args.fit_trajectories} x {dur:g} s fit")
    sim = {}
    for role, n in (("fit", args.fit_trajectories), ("episodes", 3)):
        sim[role] = bot.simulate(n, dur, SEEDS[role], motion=motion)
        TRUTHS[sim[role][0].source] = sim[role][1]
    fit_rec = sim["fit"][0]
    cfg = FitConfig()
    t0 = time.perf_counter()
    model = fit_model(fit_rec, cfg)
    t_fit = time.perf_counter() - t0
    X, tau, traj = training_matrix(fit_rec, model.features)
    t0 = time.perf_counter()
    cands = out_of_fold(model, fit_rec, X, tau, traj, cfg, args.folds, fit_model)
    t_cv = time.perf_counter() - t0
    log(f"  fit {t_fit:.1f} s, {args.folds} fold fits {t_cv:.1f} s; "
        f"fold n_m {model.metadata['calibration_data']['fold_n_m']}")
    scale = [a.y_scale for a in model.axes]
    oracle = oracle_factory(bot, TRUTHS, model.features, scale)
    models, cals, oof_fa = [], {}, {}
    for rule, over in RULES.items():
        ccfg = CalibrationConfig(**over)
        m = copy.deepcopy(model)
        calibrate_model(m, X, tau, traj, ccfg, candidates=cands)
        models.append(Scored(rule, m))
        cals[rule] = usable([a.calibration for a in m.axes])
        oof_fa[rule] = [a.calibration.train_false_alarm_rate for a in m.axes]
        o = Scored(f"oracle {rule}", None, oracle)
        models.append(o)
        cals[o.name] = calibrate(o, fit_rec, ccfg)
    ids = fit_rec.trajectory_ids()
    old = fit_model(fit_rec, FitConfig(calibration={"folds": 0}),
                    calibrate=calibrate_model)
    models.append(Scored("holdout eq2", old))
    cals["holdout eq2"] = usable([a.calibration for a in old.axes])
    o = Scored("oracle holdout eq2", None, oracle)
    models.append(o)
    cals[o.name] = calibrate(o, fit_rec.select_trajectories(ids[3::4]))
    ep = episodes(models, cals, sim["episodes"][0], GRID, at.Excitation(fit_rec))
    fa = false_alarm_hours(bot, motion, models, cals, args.fa_hours, dur, model)
    rows = []
    for s in models:
        if s.name.startswith("oracle"):
            continue
        p, sm, n = rates(ep, s.name)
        po, smo, _ = rates(ep, f"oracle {s.name}")
        rows.append({"robot": name, "rule": s.name, "paper": p, "rel5": sm, "n_ep": n,
                     "fa_per_h": fa[s.name]["per_hour"],
                     "fa_onsets": fa[s.name]["onsets"], "hours": fa[s.name]["hours"],
                     "oracle_paper": po, "oracle_rel5": smo,
                     "oracle_fa_per_h": fa[f"oracle {s.name}"]["per_hour"],
                     "oof_fa": oof_fa.get(s.name),
                     "eta": [c.eta_value for c in cals[s.name]]})
    for r in sim.values():
        TRUTHS.pop(r[0].source, None)
    return rows, {"robot": name, "fit_s": t_fit, "folds_s": t_cv}


def table(rows):
    head = ("| robot | rule | paper faults detected | λ_r 5 % | FA/h | oracle: paper | "
            "oracle λ_r 5 % | oracle FA/h | out-of-fold share M ≥ η (per axis) |")
    out = [head, "|" + "---|" * 9]
    for r in rows:
        oof = ("-" if r["oof_fa"] is None else
               " ".join("-" if v is None else f"{v:.4f}" for v in r["oof_fa"]))
        out.append(f"| {r['robot']} | {r['rule']} | {r['paper']:.2f} ({r['n_ep']}) | "
                   f"{r['rel5']:.2f} | {r['fa_per_h']:.1f} | {r['oracle_paper']:.2f} | "
                   f"{r['oracle_rel5']:.2f} | {r['oracle_fa_per_h']:.1f} | {oof} |")
    return "\n".join(out)


def development_robots(text: str, prog: str) -> list[tuple[str, str | None]]:
    """(name, motion) of the comma list ``text``; exits naming any robot that is not a
    DEVELOPMENT one (the zoo protocol: nothing is chosen on held-out robots)."""
    dev = dict(DEVELOPMENT)
    names = [n for n in text.split(",") if n]
    bad = [n for n in names if n not in dev]
    if bad:
        sys.exit(f"{prog}: {bad} are not DEVELOPMENT robots")
    return [(n, dev[n]) for n in names]


def main():
    args = parse()
    rows, costs = [], []
    for n, motion in development_robots(args.robots, "eta_rules_benchmark"):
        r, c = run_robot(n, motion, args)
        rows += r
        costs.append(c)
        print(table(r), flush=True)
    text = (f"`python benchmarks/eta_rules_benchmark.py {' '.join(sys.argv[1:])}`\n\n"
            + table(rows) + "\n\n" + "\n".join(
                f"{c['robot']}: fit {c['fit_s']:.1f} s, fold fits {c['folds_s']:.1f} s"
                for c in costs) + "\n")
    from _common import OUT
    OUT.mkdir(exist_ok=True)
    (OUT / f"eta_rules{args.tag}.md").write_text(text)
    save_json(f"eta_rules{args.tag}.json", {"argv": sys.argv[1:], "rows": rows,
                                            "costs": costs})
    print(text)


if __name__ == "__main__":
    main()
