"""Speed of the zoo benchmark's non-fit parts: the false-alarm onset count and the
simulation cache, ratios to the baseline in the same process (RSS beside time).

    python benchmarks/zoo_speed.py [--robot scara-1] [--trajectories 10]

Rows: the healthy onsets of the oracle on one chunk through the ``Detector`` (the
baseline, as before), by the vectorised hysteresis (``zoo_scoring.hysteresis_onsets``),
and both with the matched-FA scan of ``ETA_FACTORS`` (one Detector per factor against
one vectorised pass per factor); a simulation against a cache hit. Output: stdout and
benchmarks/out/zoo_speed.json.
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
from zoo_scoring import ETA_FACTORS, Scored, calibrate, healthy_onsets, oracle_factory


def _rss_gb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2**20


def timed(fn):
    t0 = time.perf_counter()
    out = fn()
    return out, time.perf_counter() - t0


def main():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--robot", default="scara-1")
    p.add_argument("--trajectories", type=int, default=10)
    args = p.parse_args()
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
