"""What would the fitted model gain if it knew the drive's warm-up or its load friction?
(issue 12)

    python benchmarks/what_if_benchmark.py [--robots ur5-1,panda-1,panda-3,ur5-5,panda-2]
        [--tag T]

Per DEVELOPMENT arm (the zoo's fit recording and fit, ``zoo_dev_fit``: the defaults
without the load-friction term, what the library alone leaves), the model is fitted again on torques with a part of the simulator's exact torque
removed, and scored on the first chunk of the zoo's healthy false-alarm recordings
(20 trajectories) with the same part removed:

- **warm known**: the change of the friction with the drive's warmth h (the torque at
  the trajectory's h against h = 0), a context that drifts over a shift;
- **load known**: the load-dependent Coulomb term μ_l·|τ_r|·tanh(q̇/ε) (the torque
  against the same with μ_l = 0);
- **both known**.

Reported per axis: the RMS over windows of the moving mean M of eq. (1) (|e| / y_scale
of the default model, T = ``CalibrationConfig().window``, no noise scale) over the
oracle's on the unchanged torques (the exact dynamics on the same features, min over
the trajectory's contexts). A ratio near 1 says that what remains of the gap is that
part. Output: benchmarks/out/what_if{tag}.md and .json.
"""

from __future__ import annotations

import time
from dataclasses import replace

import numpy as np
from _common import log
from pwmp.models.core.calibration import calibrate_model
from pwmp.models.core.polyset import min_candidate
from pwmp.models.core.records import CalibrationConfig
from pwmp.models.fit.fitting import fit_model
from pwmp.models.sim.oracle import OracleModel
from residual_budget_benchmark import _exact_parts
from zoo_dev_fit import (development_fit, diagnostic_main, false_alarm_chunk, moving_mean,
                         ratio_table)

CASES = ("default", "warm known", "load known", "both known")


def known_parts(bot, rec, truth) -> dict:
    """{case: the torque part removed from every row of ``rec``} (N·m)."""
    load, warm = np.zeros_like(rec.tau), np.zeros_like(rec.tau)
    for k in rec.trajectory_ids():
        sel = np.flatnonzero(truth.trajectory == k)
        load[sel], warm[sel] = _exact_parts(bot, truth, sel, float(truth.warmth[k]))
    return {"default": 0.0, "warm known": warm, "load known": load,
            "both known": load + warm}


def run_robot(name, motion, args):
    t0 = time.perf_counter()
    bot, rec, truth, model, cfg = development_fit(name, motion, args.cache)
    cfg = replace(cfg, derivative_auto=False, half_width=model.features.half_width)
    T = CalibrationConfig().resolved(model.features.dt).window
    scale = np.array([a.y_scale for a in model.axes])
    frec, ftruth = false_alarm_chunk(bot, motion, 0, args.cache)
    fit_parts, test_parts = known_parts(bot, rec, truth), known_parts(bot, frec, ftruth)
    oracle = []
    for k in frec.trajectory_ids():
        sub = frec.select_trajectories([k])
        X, valid = model.features.transform(sub)
        o = OracleModel(model.features, scale, robot=bot,
                        payloads=bot.contexts(ftruth, k)).residuals(
            X[valid], model.features.torque(sub)[valid])
        oracle.append(moving_mean(o, T))
    rms_oracle = np.sqrt(np.mean(np.vstack(oracle) ** 2, axis=0))
    ratio = {}
    for case in CASES:
        m = model if case == "default" else fit_model(
            replace(rec, tau=rec.tau - fit_parts[case]), cfg, calibrate=calibrate_model)
        test = replace(frec, tau=frec.tau - test_parts[case])
        M = []
        for k in test.trajectory_ids():
            sub = test.select_trajectories([k])
            X, valid = m.features.transform(sub)
            e = np.column_stack([min_candidate(c) for c in m.candidate_errors(
                X[valid], m.features.torque(sub)[valid])])
            M.append(moving_mean(e * np.array([a.y_scale for a in m.axes]) / scale, T))
        ratio[case] = (np.sqrt(np.mean(np.vstack(M) ** 2, axis=0)) / rms_oracle).tolist()
        log(f"== {name} {case}: fitted / oracle {np.round(ratio[case], 2).tolist()}")
    return {"robot": name, "rate_hz": bot.rate_hz, "n_tools": int(bot.n_tools),
            "ratio": ratio, "oracle_rms_M": rms_oracle.tolist(),
            "wall_s": time.perf_counter() - t0}


def report(results, cmd):
    lines = [f"`{cmd}`", "",
             "RMS over windows of M (eq. 1) of the default model refitted with a part of "
             "the simulator's torque removed, over the oracle's, per axis (mean over the "
             "axes in brackets), on 20 healthy trajectories.", "",
             *ratio_table(results, "robot (Hz, tools)", "ratio", CASES)]
    return "\n".join(lines) + "\n"


def main():
    diagnostic_main(__doc__, "what_if_benchmark.py", "what_if",
                    "ur5-1,panda-1,panda-3,ur5-5,panda-2", run_robot, report)


if __name__ == "__main__":
    main()
