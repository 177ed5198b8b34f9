"""Why an off-delay seemed to cost detection on the zoo: the episode layout, episode by
episode (a diagnostic of docs/alarm_timing.md, development robots only).

    cd benchmarks && python zoo_layout_probe.py [--robot scara-2] [--rows 1500]

For the fitted model and the oracle of a development robot (6 fit trajectories, 3
episode trajectories of ``rows`` rows, ``zoo_robots.SEEDS``), each of the paper's faults
on each axis is run through ``autotune.run_episode`` with off-delay 0 s / clear 0.8 and
off-delay 3 s / clear 0.95, in two layouts: the fault on every row of the trajectory
(the zoo's layout before the fix) and on its window ``[L/3, 2L/3)`` only
(``zoo_episodes.faulty_tau``). Printed: per layout, the episodes whose verdict the
off-delay changes, with the faulty axis' condition at the fault start and whether its
healthy ρ reached 1 before it. Output: ``benchmarks/out/zoo_layout_probe.txt``.
"""

from __future__ import annotations

import argparse

import numpy as np
from _common import OUT, log
from alarm_timing_zoo import fitted_and_oracle
from zoo_benchmark import TRUTHS, simulated
from zoo_episodes import ALLOWANCE_S, PAPER, faulty_tau
from zoo_robots import DEVELOPMENT, SEEDS

from pwmp.models.core.alarms import AlarmParams
from pwmp.models.core.detector import Detector
from pwmp.models.fit import autotune as at
from pwmp.models.sim.faults import velocity
from pwmp.models.sim.zoo import robot

SETTINGS = {"off 0 s, clear 0.8": AlarmParams(off_delay=0.0, clear_ratio=0.8),
            "off 3 s, clear 0.95": AlarmParams(off_delay=3.0, clear_ratio=0.95)}


def condition_at(cals, M, ind, t, start, axis, params):
    """Condition of ``axis`` after the rows before ``start`` (the replayed M)."""
    replay = [None if c.unmonitored is not None else at.ReplayMetric(M[:, j], ind[:, j])
              for j, c in enumerate(cals)]
    det = Detector(len(cals), replay, at.etas(cals), params)
    det.update(t[:start], [np.empty((start, 0))] * len(cals))
    return det.states[axis - 1].condition.value


def main():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--robot", default="scara-2")
    p.add_argument("--rows", type=int, default=1500)
    args = p.parse_args()
    motions = dict(DEVELOPMENT)
    if args.robot not in motions:
        p.error(f"{args.robot}: not a DEVELOPMENT robot")
    bot = robot(args.robot)
    dur = float(np.clip(args.rows / bot.rate_hz, 6.0, 30.0))
    sims = [simulated(bot, n, dur, SEEDS[role], motions[args.robot],
                      cache=OUT / "zoo_cache") for role, n in (("fit", 6), ("episodes", 3))]
    for rec, truth in sims:
        TRUTHS[rec.source] = truth
    (fit_rec, _), (ep_rec, _) = sims
    _, models, cals = fitted_and_oracle(bot, fit_rec, 6, args.rows)
    dirs = at.fault_directions(ep_rec, list(PAPER))
    qd = velocity(ep_rec)
    exc = at.Excitation(fit_rec)
    lines = [f"{args.robot}: {bot.rate_hz:g} Hz, {dur:g} s episode trajectories, the "
             f"fault on [L/3, 2L/3); detected = onset of the faulty axis in [fault start, "
             f"fault end + {ALLOWANCE_S:g} s)"]
    for layout in ("every row", "window"):
        changed, n = [], 0
        for s in models:
            c = cals[s.name]
            for k in ep_rec.trajectory_ids():
                m, tr = s.view(ep_rec, k)
                L = tr.rows.size
                a0, a1 = L // 3, 2 * L // 3
                g = np.flatnonzero(ep_rec.trajectory == k)[tr.rows]
                Mh, indh = at.healthy_metric(c, tr)
                for axis in range(1, m.n_axes + 1):
                    for kind, size in PAPER.items():
                        if not (c[axis - 1].calibrated and exc(
                                kind, axis, tr.tau[a0:a1, axis - 1], qd[g[a0:a1], axis - 1])):
                            continue
                        d = dirs[(kind, axis)][g]
                        tau_f = (tr.tau[:, axis - 1] + size * d if layout == "every row"
                                 else faulty_tau(tr.tau[:, axis - 1], d, size, a0, a1))
                        res = [at.run_episode(m, c, Mh, indh, tr, axis, tau_f, a0, a1,
                                              round(ALLOWANCE_S / m.features.dt),
                                              params=prm, chunk=125)
                               for prm in SETTINGS.values()]
                        n += 1
                        if res[0].detected == res[1].detected:
                            continue
                        pre = bool(np.any(Mh[:a0, axis - 1] >= at.etas(c)[axis - 1]))
                        cond = condition_at(c, Mh, indh, tr.t, a0, axis,
                                            SETTINGS["off 3 s, clear 0.95"])
                        changed.append(
                            f"  {s.name} trajectory {k} axis {axis} {kind} {size:g}: "
                            + ", ".join(f"{name}: {'detected %.2f s' % r.delay if r.detected else 'missed'}"
                                        for name, r in zip(SETTINGS, res))
                            + f"; healthy condition at fault start {cond}, healthy "
                            f"rho >= 1 before it: {pre}")
        lines += ["", f"layout: fault on {layout}: {len(changed)} of {n} episodes change "
                  "verdict with the off-delay", *changed]
    text = "\n".join(lines)
    print(text)
    (OUT / "zoo_layout_probe.txt").write_text(text + "\n")
    log(f"wrote {OUT / 'zoo_layout_probe.txt'}")


if __name__ == "__main__":
    main()
