"""What makes the fitted model's healthy residual larger than the oracle's? (issue 12)

    python benchmarks/residual_budget_benchmark.py [--robots ur5-1,panda-1,panda-3,ur5-5,panda-2]
        [--tag T]

On the development arms the fitted model (defaults, the arm's URDF) detects half of the
paper's faults where the oracle at the same false-alarm rate detects 80 % (docs/zoo.md):
its healthy M is several times the oracle's. Per DEVELOPMENT arm (never a held-out one;
the zoo's fit recording and default fit, ``zoo_dev_fit``), on the first chunk of the
zoo's healthy false-alarm recordings (20 trajectories), the RMS over windows of the
moving mean M of eq. (1) (T = ``CalibrationConfig().window``; |·| / y_scale per axis,
no noise scale) of:

- **fitted**: e of the model (eq. 5 / the payload range), on its features;
- **oracle**: the exact dynamics on the same features, min over the trajectory's contexts;
- **load friction**: the part of the exact torque that the load-dependent Coulomb term
  μ_l·|τ_r| adds (the simulator's torque against the same with μ_l = 0, on the exact
  motion): a term the rigid-body library's friction dictionary, a function of q̇ alone,
  cannot represent;
- **warm-up**: the change of the friction with the drive's warmth h (the torque at the
  trajectory's h against h = 0), which the model sees only as a hidden context.

- **fitted, load-corrected**: the fitted model's signed residual minus μ_a·|y_a|·
  tanh(q̇_a/ε) (ε = ``EPS`` rad/s, not the simulator's), μ_a the least-squares slope
  of that residual on the term over the polynomial-fit rows (one pass, no refit): a
  lower bound of what a friction term in |τ| would gain.

- **fitted, tool known** (arms with two tools): one model per tool, each fitted like
  the default on the fit rows of its tool (the default's stencil), each row scored by
  the model of the tool it ran with (in the default's y_scale units): what knowing
  the tool would gain. It is compared with the default on the rows both cover
  (**fitted, rows of tool known**; the share left out per axis is in the JSON).

The model absorbs part of a term into its other columns, so the size of a term is not
what it leaves: per axis, the share of the variance of the fitted model's signed
residual (y − P_0 − m̂·(P_1 − P_0), the payload range's) that a least-squares fit on
each term explains (R², on the rows), is reported beside it. Output:
benchmarks/out/residual_budget{tag}.md and .json.
"""

from __future__ import annotations

import time
from dataclasses import replace

import numpy as np
from _common import log
from pwmp.models.core.polyset import min_candidate
from pwmp.models.core.records import CalibrationConfig
from pwmp.models.core.calibration import calibrate_model
from pwmp.models.core.recording import Recording
from pwmp.models.fit.fitting import fit_model, training_matrix
from pwmp.models.sim.oracle import OracleModel
from zoo_dev_fit import development_fit, false_alarm_chunk, moving_mean, diagnostic_main
from zoo_episodes import calibration_split

PARTS = ("fitted", "oracle", "load friction", "warm-up", "fitted, load-corrected",
         "fitted, tool known", "fitted, rows of tool known")
#: smooth sign scale (rad/s) of the load-friction correction
EPS = 0.01
TERMS = ("load friction", "warm-up", "both")


def signed_residual(model, X, tau):
    """y − P_0 − m̂·(P_1 − P_0) per axis (n, A) of a one-direction payload-range model
    (every P_j offset by its load-friction term when it has one):
    :meth:`PwmpModel.signed_residuals`; its |·| is ``model.candidate_errors``."""
    if model.payload.n_directions != 1:
        raise SystemExit("residual_budget_benchmark: the signed residual is written for "
                         "one payload direction")
    return model.signed_residuals(X, tau)


def explained(r, terms):
    """R² of the least-squares fit of ``r`` (n,) on the columns ``terms`` (n, k) and a
    constant."""
    A = np.column_stack([np.ones(r.size), terms])
    coef, *_ = np.linalg.lstsq(A, r, rcond=None)
    tot = np.sum((r - r.mean()) ** 2)
    return float(1.0 - np.sum((r - A @ coef) ** 2) / tot) if tot > 0 else float("nan")


def _exact_parts(bot, truth, sel, h):
    """(load friction, warm-up) torques of the rows ``sel`` on the exact motion."""
    q, qd, qdd = truth.q[sel], truth.qd[sel], truth.qdd[sel]
    pay, tool = truth.payload_kg[sel], truth.tool[sel]
    tau_r = np.empty_like(q)
    for p, t in set(zip(pay.tolist(), tool.tolist())):
        s = (pay == p) & (tool == t)
        tau_r[s] = bot.dynamics.rigid_torque(q[s], qd[s], qdd[s], p, int(t))
    ef = bot.effects
    full = ef.joint_torque(tau_r, qd, qdd, h)
    load = full - replace(ef, load=np.zeros_like(ef.load)).joint_torque(tau_r, qd, qdd, h)
    warm = full - ef.joint_torque(tau_r, qd, qdd, 0.0)
    return load, warm


def load_term(model, X, tau):
    """|y_a|·tanh(q̇_a / EPS) per axis (n, A): the column of a friction growing with |τ|."""
    n = model.n_axes
    y = np.column_stack([tau[:, a.axis - 1] / a.y_scale for a in model.axes])
    qd = np.column_stack([X[:, n + a.axis - 1] for a in model.axes])
    return np.abs(y) * np.tanh(qd / EPS)


def load_slopes(model, rec, cfg):
    """μ_a: the least-squares slope of the signed residual on :func:`load_term` over the
    polynomial-fit rows (with a constant)."""
    fit_ids, _ = calibration_split(rec.trajectory_ids(), cfg)
    X, tau, _ = training_matrix(rec.select_trajectories(fit_ids), model.features)
    r, L = signed_residual(model, X, tau), load_term(model, X, tau)
    ok = np.isfinite(r).all(axis=1)
    out = []
    for a in range(r.shape[1]):
        A = np.column_stack([np.ones(ok.sum()), L[ok, a]])
        out.append(float(np.linalg.lstsq(A, r[ok, a], rcond=None)[0][1]))
    return np.array(out)


def rows_of_tool(rec, truth, tool):
    """The rows of ``rec`` that ran with ``tool``, each contiguous run its own trajectory
    (derivatives never cross a tool change)."""
    keep = truth.tool == tool
    run = np.cumsum(np.r_[1, (np.diff(rec.trajectory) != 0)
                          | (np.diff(keep.astype(int)) != 0)])
    return Recording(t=rec.t[keep], q=rec.q[keep], tau=rec.tau[keep],
                     trajectory=run[keep], qd=None if rec.qd is None else rec.qd[keep],
                     source=f"{rec.source}|tool {tool}")


def per_tool_models(model, rec, truth, cfg):
    """{tool: model fitted on that tool's rows} for a fit recording with two tools or
    more; None with one."""
    tools = sorted(set(truth.tool.tolist()))
    if len(tools) < 2:
        return None
    cfg = replace(cfg, derivative_auto=False, half_width=model.features.half_width)
    return {t: fit_model(rows_of_tool(rec, truth, t), cfg, calibrate=calibrate_model)
            for t in tools}


def tool_known_errors(model, per_tool, X, tau, tools):
    """e of each row by the model of its tool, in ``model``'s y_scale units."""
    out = np.full((X.shape[0], model.n_axes), np.nan)
    base = np.array([a.y_scale for a in model.axes])
    for t, m in per_tool.items():
        s = tools == t
        if s.any():
            e = np.column_stack([min_candidate(c) for c in m.candidate_errors(X[s], tau[s])])
            out[s] = e * np.array([a.y_scale for a in m.axes]) / base
    return out


def run_robot(name, motion, args):
    t0 = time.perf_counter()
    bot, rec, fit_truth, model, cfg = development_fit(name, motion, args.cache)
    if not hasattr(bot, "effects") or model.payload is None:
        raise SystemExit(f"residual_budget_benchmark: {name} is not an arm fitted with a "
                         "payload range")
    T = CalibrationConfig().resolved(model.features.dt).window
    scale = np.array([a.y_scale for a in model.axes])
    n = bot.n_axes
    mu = load_slopes(model, rec, cfg)
    per_tool = per_tool_models(model, rec, fit_truth, cfg)
    frec, truth = false_alarm_chunk(bot, motion, 0, args.cache)
    M = {p: [] for p in PARTS}
    rows = {"r": [], "load friction": [], "warm-up": []}
    out_known, rows_seen = np.zeros(n, dtype=np.int64), 0
    for k in frec.trajectory_ids():
        sub = frec.select_trajectories([k])
        X, valid = model.features.transform(sub)
        X, tau = X[valid], model.features.torque(sub)[valid]
        e = np.column_stack([min_candidate(c) for c in model.candidate_errors(X, tau)])
        r = signed_residual(model, X, tau)
        inside = np.isfinite(e).all(axis=1)
        if not np.allclose(np.abs(r[inside]), e[inside], rtol=1e-9, atol=1e-12):
            raise SystemExit("residual_budget_benchmark: the signed residual does not "
                             "reproduce the model's e")
        oracle = OracleModel(model.features, scale, robot=bot,
                             payloads=bot.contexts(truth, k)).residuals(X, tau)
        sel = np.flatnonzero(truth.trajectory == k)[valid]
        load, warm = _exact_parts(bot, truth, sel, float(truth.warmth[k]))
        corrected = np.abs(r - mu * load_term(model, X, tau))
        corrected[~np.isfinite(e)] = np.nan
        known = (np.full_like(e, np.nan) if per_tool is None else
                 tool_known_errors(model, per_tool, X, tau, truth.tool[sel]))
        both = np.isfinite(known) & np.isfinite(e)   # rows both models cover
        known[~both] = np.nan
        out_known += (~both).sum(axis=0)
        rows_seen += e.shape[0]
        for p, v in zip(PARTS, (e, oracle, np.abs(load) / scale,
                                np.abs(warm) / scale, corrected, known,
                                np.where(both, e, np.nan))):
            M[p].append(moving_mean(v, T))
        for key, v in (("r", r), ("load friction", load / scale), ("warm-up", warm / scale)):
            rows[key].append(v[inside])
    rms = {p: np.sqrt(np.mean(np.vstack(v) ** 2, axis=0)).tolist() for p, v in M.items()}
    if per_tool is None:
        rms["fitted, tool known"] = rms["fitted, rows of tool known"] = None
    R, L, W = (np.vstack(rows[k]) for k in ("r", "load friction", "warm-up"))
    r2 = {"load friction": [explained(R[:, a], L[:, [a]]) for a in range(n)],
          "warm-up": [explained(R[:, a], W[:, [a]]) for a in range(n)],
          "both": [explained(R[:, a], np.column_stack([L[:, a], W[:, a]]))
                   for a in range(n)]}
    log(f"== {name}: fitted {np.round(rms['fitted'], 4).tolist()}, load friction "
        f"{np.round(rms['load friction'], 4).tolist()}")
    return {"robot": name, "rate_hz": bot.rate_hz, "window": T, "rms_M": rms, "r2": r2,
            "load_slopes": mu.tolist(),
            "tool_known_rows_left_out": None if per_tool is None
            else (out_known / rows_seen).tolist(),
            "hours": frec.n_samples * model.features.dt / 3600.0,
            "wall_s": time.perf_counter() - t0}


def report(results, cmd):
    lines = [f"`{cmd}`", "",
             "RMS over windows of the moving mean M (units of y_scale, no noise scale) per "
             "axis, on 20 healthy trajectories; then per axis the load friction, the "
             "load-corrected fit and the tool-known models over the fitted model (the "
             "last on the rows both cover), and the fitted μ of the correction.", "",
             "| robot (Hz, T) | " + " | ".join(PARTS) + " | load / fitted | corrected / fitted "
             "| tool known / fitted | μ per axis |",
             "|---|" + "---|" * (len(PARTS) + 4)]
    for r in results:
        v = {p: np.array(r["rms_M"][p] if r["rms_M"][p] is not None
                         else [np.nan] * len(r["rms_M"]["fitted"])) for p in PARTS}
        lines.append(f"| {r['robot']} ({r['rate_hz']:g}, {r['window']}) | "
                     + " | ".join(" ".join(f"{x:.4f}" for x in v[p]) for p in PARTS)
                     + " | " + " ".join(f"{x:.2f}" for x in v["load friction"] / v["fitted"])
                     + " | " + " ".join(f"{x:.2f}" for x in
                                        v["fitted, load-corrected"] / v["fitted"])
                     + " | " + " ".join(f"{x:.2f}" for x in
                                        v["fitted, tool known"]
                                        / v["fitted, rows of tool known"])
                     + " | " + " ".join(f"{x:.3f}" for x in r["load_slopes"]) + " |")
    lines += ["", "Share of the variance of the fitted model's signed residual explained by "
              "each term (R² per axis, rows in every axis' domain):", "",
              "| robot | " + " | ".join(TERMS) + " |", "|---|" + "---|" * len(TERMS)]
    for r in results:
        lines.append(f"| {r['robot']} | " + " | ".join(
            " ".join(f"{x:.2f}" for x in r["r2"][t]) for t in TERMS) + " |")
    return "\n".join(lines) + "\n"


def main():
    diagnostic_main(__doc__, "residual_budget_benchmark.py", "residual_budget",
                    "ur5-1,panda-1,panda-3,ur5-5,panda-2", run_robot, report)


if __name__ == "__main__":
    main()
