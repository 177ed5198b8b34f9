"""Where a rigid-body fit loses against the exact dynamics: the contexts, or the library?

    python benchmarks/contexts_benchmark.py [--robot ur5-1] [--motion pick-place] [--tag T]

On a DEVELOPMENT arm (``benchmarks/zoo_robots.py``), its covering fit recording
(16 trajectories of 6 000 rows, seed 11, ``zoo_robots.fit_contexts``) and 4 held-out
healthy trajectories (seed 12), per axis, held-out M95 of eq. (22) of:

- ``merged``: ``fit_model`` with the rigid-body library in mode ``"merged"``;
- ``clustered``: the same in mode ``"clustered"`` (the default with a URDF), with the
  held-out sensitivity to a 10 % torque error;
- ``one LS``: one least-squares polynomial on the library's terms of the axis, all
  rows (no context);
- ``LS per context``: one least squares per true (payload, tool) context of the fit
  rows, the residual the minimum over them (eq. 5 with the hidden contexts known);
- ``oracle``: the simulator's exact inverse dynamics of each row's true context on the
  fitted model's features (the zoo benchmark's "oracle").

Where ``LS per context`` is close to the oracle, the library holds the dynamics and
what a fit misses is the contexts. Writes ``benchmarks/out/contexts{tag}.{md,json}``.
"""

from __future__ import annotations

import argparse
import dataclasses
import warnings

import numpy as np
from _common import OUT, log, machine, save_json, table
from zoo_robots import DEVELOPMENT, SEEDS, fit_contexts, with_kinematics

N_FIT, N_ROWS, N_TEST = 16, 6000, 4


def _m95(e, y):
    from pwmp.models.fit.algorithm import reference_scale

    return float(np.percentile(e, 95)) / reference_scale(y)


def _inputs(model, rec, truth):
    X, valid = model.features.transform(rec)
    ctx = np.stack([truth.payload_kg, truth.tool, truth.warmth[truth.trajectory]], 1)
    return X[valid], model.features.torque(rec)[valid], ctx[valid]


def _oracle_residual(bot, X, tau, ctx):
    """|τ − ID(x, context of the row)|: the arm's inverse dynamics takes a context per
    row (payload, tool, warmth)."""
    n = bot.n_axes
    return np.abs(tau - bot.inverse_dynamics(
        X[:, :n], X[:, n:2 * n], X[:, 2 * n:],
        (ctx[:, 0], ctx[:, 1].astype(np.int64), ctx[:, 2])))


def main():
    from pwmp.models.fit.evaluate import evaluate
    from pwmp.models.fit.fitting import FitConfig, fit_model
    from pwmp.models.sim.zoo import robot

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--robot", default="ur5-1", help="a DEVELOPMENT arm (default ur5-1)")
    ap.add_argument("--motion", default=None, help="motion style (default: the list's)")
    ap.add_argument("--tag", default="")
    args = ap.parse_args()
    motions = dict(DEVELOPMENT)
    if args.robot not in motions or args.robot.startswith("scara"):
        raise SystemExit(f"contexts_benchmark: {args.robot!r} is not a development arm")
    bot = robot(args.robot)
    motion = args.motion or motions[args.robot]
    dur = float(np.clip(N_ROWS / bot.rate_hz, 6, 30))
    fit, tf = bot.simulate(N_FIT, dur, SEEDS["fit"], motion=motion,
                           contexts=fit_contexts(bot, N_FIT))
    test, tt = bot.simulate(N_TEST, dur, SEEDS["test"], motion=motion)
    models, walls = {}, {}
    for mode in ("merged", "clustered"):
        log(f"{args.robot}: fit {N_FIT} x {dur:g} s, mode {mode}")
        cfg = dataclasses.replace(with_kinematics(FitConfig(), bot), mode=mode)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")   # thin-data warnings
            models[mode] = fit_model(fit, cfg)
        walls[mode] = models[mode].metadata["fit_wall_seconds"]
    model = models["clustered"]
    lib = model.library
    Xf, yf, cf = _inputs(model, fit, tf)
    Xt, yt, ct = _inputs(model, test, tt)
    Xfn, Xtn = model.normalise(Xf), model.normalise(Xt)
    keys = sorted({tuple(r) for r in cf[:, :2].tolist()})
    gf = np.array([keys.index(tuple(r)) for r in cf[:, :2].tolist()])
    eo = _oracle_residual(bot, Xt, yt, ct)
    ev = {m: evaluate(models[m], test, baselines=False)["axes"] for m in models}
    rows, out = [], []
    for a in range(bot.n_axes):
        terms = lib.axis_terms(a + 1)
        Pf, Pt = lib.evaluate(Xfn, terms), lib.evaluate(Xtn, terms)
        y = yf[:, a]

        def ls(sel, Pf=Pf, y=y):
            return np.linalg.lstsq(Pf[sel], y[sel], rcond=None)[0]
        e_one = np.abs(yt[:, a] - Pt @ ls(np.ones(y.size, bool)))
        e_ctx = np.min([np.abs(yt[:, a] - Pt @ ls(gf == g)) for g in range(len(keys))],
                       axis=0)
        r = {"axis": a + 1, "terms": int(terms.size),
             "n_m": {m: models[m].axes[a].n_models for m in models},
             "merged": ev["merged"][str(a + 1)]["percentiles"]["95"],
             "clustered": ev["clustered"][str(a + 1)]["percentiles"]["95"],
             "sensitivity": {m: ev[m][str(a + 1)]["sensitivity"] for m in models},
             "one_ls": _m95(e_one, yt[:, a]), "ls_per_context": _m95(e_ctx, yt[:, a]),
             "oracle": _m95(eo[:, a], yt[:, a])}
        out.append(r)
        rows.append([a + 1, r["terms"], f"{r['n_m']['merged']}/{r['n_m']['clustered']}",
                     *(f"{r[k]:.3f}" for k in ("merged", "clustered", "one_ls",
                                               "ls_per_context", "oracle")),
                     f"{r['sensitivity']['merged']:.2f}/{r['sensitivity']['clustered']:.2f}"])
    text = (f"{args.robot} ({motion}), fit {N_FIT} x {dur:g} s with contexts "
            f"{keys} (payload kg, tool); held-out M95 (eq. 22) on {N_TEST} trajectories; "
            f"fit wall s merged {walls['merged']:.1f}, clustered {walls['clustered']:.1f}\n\n"
            + table(["axis", "terms", "n_m m/c", "merged", "clustered", "one LS",
                     "LS per context", "oracle", "sens m/c"], rows) + "\n")
    print(text)
    OUT.mkdir(parents=True, exist_ok=True)
    (OUT / f"contexts{args.tag}.md").write_text("```\n" + text + "```\n")
    save_json(f"contexts{args.tag}.json",
              {"machine": machine(), "robot": args.robot, "motion": motion,
               "contexts": [list(k) for k in keys], "fit_wall_s": walls, "axes": out})


if __name__ == "__main__":
    main()
