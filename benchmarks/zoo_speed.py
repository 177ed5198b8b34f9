"""Speed of the zoo benchmark's non-fit parts: the false-alarm onset count and the
simulation cache, ratios to the baseline in the same process (RSS beside time).

    python benchmarks/zoo_speed.py [--robot scara-1] [--trajectories 10]

Rows: the healthy onsets of the oracle on one chunk through the ``Detector`` (the
baseline, as before), by the vectorised hysteresis (``zoo_scoring.hysteresis_onsets``),
and both with the matched-FA scan of ``ETA_FACTORS`` (one Detector per factor against
one vectorised pass per factor); a simulation against a cache hit. Output: stdout and
benchmarks/out/zoo_speed.json.

    python benchmarks/zoo_speed.py --fa-robot ur5-1 [--chunk 20] [--tag T]

The false-alarm pass of the full protocol, one chunk of ``--chunk`` trajectories of the
protocol's length (6000 rows, 6-30 s): the baseline (one ``rnea`` call per row, each
model through its own per-trajectory view: the pass before issue 11's full run) against
the fast path (batched RNEA, one feature build per chunk for every model:
``zoo_scoring.healthy_onsets_all``), wall and CPU seconds, the counts compared, the
fast path's scoring per model alone, and the projection to ``--fa-hours`` (10) of
healthy data. The fitted model is literal Algorithm 1 on 4 trajectories (a large
model: the most terms to evaluate). Output: benchmarks/out/zoo_speed_fa{tag}.json.
"""

from __future__ import annotations

import argparse
import resource
import tempfile
import time

import numpy as np
from _common import machine, save_json, table
from pwmp.models.core.features import FeatureSpec
from pwmp.models.sim.zoo import robot
from zoo_benchmark import simulated
from zoo_scoring import (
    ETA_FACTORS,
    Scored,
    calibrate,
    healthy_onsets,
    healthy_onsets_all,
    oracle_factory,
    usable,
)


def _rss_gb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2**20


def timed(fn):
    t0 = time.perf_counter()
    out = fn()
    return out, time.perf_counter() - t0


def timed_cpu(fn):
    """(result, wall s, CPU s of this process)."""
    c0, t0 = time.process_time(), time.perf_counter()
    out = fn()
    return out, time.perf_counter() - t0, time.process_time() - c0


def fa_pass(args):
    """The false-alarm chunk of the full protocol, baseline against fast path."""
    import argparse as ap
    import math

    import zoo_benchmark as zb
    from detection_common import RegressorPeer
    from pwmp.models.core.calibration import calibrate_model
    from pwmp.models.fit.fitting import FitConfig, fit_model

    bot = robot(args.fa_robot)
    dur = zb.sizes(ap.Namespace(rows_per_trajectory=None, quick=False,
                                fit_trajectories=None))[3](bot.rate_hz)
    fit_rec, fit_truth = bot.simulate(4, dur, 11)
    truths = {fit_rec.source: fit_truth}
    model, t_fit, _ = timed_cpu(lambda: fit_model(fit_rec, FitConfig(mode="literal"),
                                                  calibrate=calibrate_model))
    scale = [a.y_scale for a in model.axes]
    peer = RegressorPeer(model.features, scale).fit(fit_rec, max_iter=200,
                                                    max_rows=40000)
    models = [Scored("fitted", model), Scored("hgb", peer)] + [
        Scored(o, None, oracle_factory(bot, truths, model.features, scale,
                                       exact=o == "oracle-x"))
        for o in ("oracle", "oracle-x")]
    cals = {"fitted": usable([a.calibration for a in model.axes])}
    cal_rec = fit_rec.select_trajectories([fit_rec.trajectory_ids()[-1]])
    for s in models[1:]:
        cals[s.name] = calibrate(s, cal_rec)
    scan = {"oracle", "oracle-x"}
    dyn = getattr(bot, "dynamics", None)
    seed = zb.SEEDS["false_alarms"] * 1000
    shift = 0.0 if hasattr(bot, "effects") else None

    def simulate(batched):
        if hasattr(dyn, "batched"):
            dyn.batched = batched
        return bot.simulate(args.chunk, dur, seed, shift_start_s=shift)

    def score(batched, fast, only=None):
        if hasattr(dyn, "batched"):
            dyn.batched = batched
        use = [s for s in models if only is None or s.name == only]
        if fast:
            return healthy_onsets_all(use, cals, rec, scan=scan)
        return {s.name: healthy_onsets(s, cals[s.name], rec,
                                       factors=ETA_FACTORS if s.name in scan else None)
                for s in use}

    (rec0, _), *sim_old = timed_cpu(lambda: simulate(False))
    (rec, truth), *sim_new = timed_cpu(lambda: simulate(True))
    truths[rec.source] = truth
    old, *sc_old = timed_cpu(lambda: score(False, False))
    new, *sc_new = timed_cpu(lambda: score(True, True))
    same = bool(np.array_equal(rec0.tau, rec.tau) and all(
        np.array_equal(old[n]["onsets"], new[n]["onsets"])
        and np.array_equal(old[n]["onsets_at"], new[n]["onsets_at"]) for n in old))
    per_model = {s.name: timed_cpu(lambda s=s: score(True, True, s.name))[1:]
                 for s in models}
    n_chunks = math.ceil(args.fa_hours * 3600.0 / dur / args.chunk)
    rows = []
    for label, (w, c), ref in (
            ("simulation, rnea per row (baseline)", sim_old, sim_old),
            ("simulation, batched rnea", sim_new, sim_old),
            ("scoring, each model alone (baseline)", sc_old, sc_old),
            ("scoring, one feature build, batched", sc_new, sc_old),
            *((f"  of which {n} alone", v, sc_old) for n, v in per_model.items()),
            ("chunk, baseline", np.add(sim_old, sc_old), np.add(sim_old, sc_old)),
            ("chunk, fast path", np.add(sim_new, sc_new), np.add(sim_old, sc_old))):
        rows.append([label, f"{w:.2f}", f"{c:.2f}", f"{c / ref[1]:.3f}",
                     f"{c * n_chunks / 60:.1f}"])
    text = table(["part (one chunk)", "wall s", "CPU s", "CPU ratio",
                  f"CPU min for {args.fa_hours:g} h"], rows)
    text += (f"\n{bot.name}: chunk of {args.chunk} x {dur:g} s ({rec.n_samples} rows, "
             f"{n_chunks} chunks for {args.fa_hours:g} h); fitted = literal, "
             f"{model_size(model)} coeffs, fit {t_fit:.0f} s; peak RSS {_rss_gb():.2f} GB; "
             f"torques and counts identical: {same}")
    print(text)
    save_json(f"zoo_speed_fa{args.tag}.json", {
        "meta": machine(), "robot": bot.name, "rows": rows, "same": same,
        "chunk_rows": rec.n_samples, "n_chunks": n_chunks, "fa_hours": args.fa_hours})


def model_size(model) -> int:
    return int(sum(a.n_coeffs for a in model.axes))


def main():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--robot", default="scara-1")
    p.add_argument("--trajectories", type=int, default=10)
    p.add_argument("--fa-robot", default="",
                   help="time the full protocol's false-alarm pass on this robot instead")
    p.add_argument("--chunk", type=int, default=20)
    p.add_argument("--fa-hours", type=float, default=10.0)
    p.add_argument("--tag", default="")
    args = p.parse_args()
    if args.fa_robot:
        return fa_pass(args)
    bot = robot(args.robot)
    rows = []
    with tempfile.TemporaryDirectory() as cache:
        (rec, truth), t_sim = timed(lambda: simulated(bot, args.trajectories, 6.0, 7,
                                                      None, cache=cache))
        _, t_hit = timed(lambda: simulated(bot, args.trajectories, 6.0, 7, None,
                                           cache=cache))
    spec = FeatureSpec(n_axes=bot.n_axes, dt=1.0 / bot.rate_hz)
    scale = np.percentile(np.abs(rec.tau), 99, axis=0)
    s = Scored("oracle", None, oracle_factory(bot, {rec.source: truth}, spec, scale))
    cals = calibrate(s, rec.select_trajectories(rec.trajectory_ids()[:2]))
    ids = list(rec.trajectory_ids())
    base, t_det = timed(lambda: healthy_onsets(s, cals, rec, only=ids))
    fast, t_fast = timed(lambda: healthy_onsets(s, cals, rec))
    scan_d, t_scan_d = timed(lambda: healthy_onsets(s, cals, rec, only=ids,
                                                    factors=ETA_FACTORS))
    scan_f, t_scan_f = timed(lambda: healthy_onsets(s, cals, rec, factors=ETA_FACTORS))
    same = bool(np.array_equal(base["onsets"], fast["onsets"])
                and np.array_equal(scan_d["onsets_at"], scan_f["onsets_at"]))
    for label, t, ref in (("onsets, Detector (baseline)", t_det, t_det),
                          ("onsets, vectorised hysteresis", t_fast, t_det),
                          (f"scan of {len(ETA_FACTORS)} eta factors, Detectors", t_scan_d,
                           t_scan_d),
                          (f"scan of {len(ETA_FACTORS)} eta factors, vectorised", t_scan_f,
                           t_scan_d),
                          ("simulation (baseline)", t_sim, t_sim),
                          ("simulation, cache hit", t_hit, t_sim)):
        rows.append([label, f"{t:.2f}", f"{t / ref:.3f}"])
    text = table(["part", "wall s", "ratio"], rows)
    text += (f"\n{args.robot}, {args.trajectories} x 6 s ({rec.n_samples} rows), peak RSS "
             f"{_rss_gb():.2f} GB; counts identical: {same}")
    print(text)
    save_json("zoo_speed.json", {"meta": machine(), "rows": rows, "same": same,
                                 "robot": args.robot, "n_rows": rec.n_samples})


if __name__ == "__main__":
    main()
