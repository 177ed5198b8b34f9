"""Localisation with a chattering axis: ρ alone against the change over each axis' baseline.

    python benchmarks/localisation_benchmark.py [--seeds 20] [--rows 20000]

Constructed case (mean metric of window 1, η = 1, so ρ is the candidate error): per seed,
n_axes = 6 axes with healthy ρ ~ U(0.05, 0.3); one axis chatters (bursts of 0.4 s at
ρ ~ U(2, 24), one every 1-5 s) for the whole run; a fault on another axis lifts its ρ to
``fault`` from a random row in the second half, during a burst (the case of issue 12: a 24×
alarm on axis 2 captured the localisation of a fault on axis 6); half of the seeds add a
contact lifting a third axis at the same row (a "several" case). Scored: the localisation
emitted when the faulty axis goes active names it (``ok``), and ``several`` is set exactly
when two axes moved. The rule of ρ alone is :func:`localise` without baseline (``peak``
None) on the same states. Also the detector's thread CPU per sample, one row a call (the
agent's path), with and without the baseline's update (the latter with a no-op stand-in),
interleaved, best of 3. Writes ``benchmarks/out/localisation_benchmark.json``.
"""

from __future__ import annotations

import argparse
import resource
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
from _common import log, machine, save_json, table  # noqa: E402

import numpy as np  # noqa: E402

from pwmp.models.core.alarms import AlarmParams, AxisAlarmState, Condition  # noqa: E402
from pwmp.models.core.detector import Detector  # noqa: E402
from pwmp.models.core.localisation import Localisation, localise  # noqa: E402
from pwmp.models.core.metrics import make_metric  # noqa: E402

N_AXES, DT = 6, 0.004
PARAMS = AlarmParams(on_delay=0.0, off_delay=0.0, clear_ratio=1.0)


def detector() -> Detector:
    return Detector(N_AXES, [make_metric("mean", 1) for _ in range(N_AXES)],
                    np.ones(N_AXES), PARAMS, "bench")


def case(seed: int, rows: int, fault: float):
    rng = np.random.default_rng(seed)
    e = rng.uniform(0.05, 0.3, size=(rows, N_AXES))
    chat, faulty, contact = rng.choice(N_AXES, 3, replace=False)
    starts, s = [], int(rng.integers(50, 500))
    burst = int(0.4 / DT)
    while s < rows - burst:
        e[s:s + burst, chat] = rng.uniform(2.0, 24.0)
        starts.append(s)
        s += burst + int(rng.uniform(1.0, 5.0) / DT)
    late = [b for b in starts if b > rows // 2 and b + burst < rows]
    at = int(late[int(rng.integers(len(late)))] + burst // 2)
    e[at:, faulty] = fault
    both = seed % 2 == 1
    if both:
        e[at:, contact] = fault
    movers = {faulty + 1, contact + 1} if both else {faulty + 1}
    return np.arange(rows) * DT, e, faulty + 1, movers


def score(seed: int, rows: int, fault: float) -> dict:
    """The localisation emitted when the faulty axis goes active, by both rules: ``ok``
    when it names an axis that moved, ``several`` right when it is set iff two did."""
    t, e, faulty, movers = case(seed, rows, fault)
    out = detector().update(t, [e[:, [a]] for a in range(N_AXES)])
    lo = next(ev for ev in out.events
              if isinstance(ev, Localisation) and faulty in ev.active)
    states = [AxisAlarmState(condition=Condition.ACTIVE if a + 1 in lo.active
                             else Condition.NORMAL) for a in range(N_AXES)]
    plain = localise(lo.t, out.ratio[lo.sample].tolist(), states)
    both = len(movers) > 1
    return {"seed": seed, "several_case": both,
            "chattering_in_alarm": len(set(lo.active) - movers) > 0,
            "new_ok": lo.faulty_axis in movers, "new_several_ok": lo.several == both,
            "plain_ok": plain.faulty_axis in movers,
            "plain_several_ok": plain.several == both}


class _NoBaseline:
    def observe1(self, t, r):
        pass

    def observe(self, t, r):
        pass

    def peak(self, t):
        return None


def cpu_per_sample(rows: int, with_baseline: bool) -> float:
    t, e, *_ = case(0, rows, 1.5)
    det = detector()
    if not with_baseline:
        det._baseline = _NoBaseline()
    cols = [e[:, [a]] for a in range(N_AXES)]
    t0 = time.thread_time()
    for i in range(rows):
        det.update(t[i:i + 1], [c[i:i + 1] for c in cols])
    return (time.thread_time() - t0) / rows * 1e6


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seeds", type=int, default=20)
    p.add_argument("--rows", type=int, default=20000)
    p.add_argument("--fault", type=float, default=1.5)
    args = p.parse_args()
    res = [score(s, args.rows, args.fault) for s in range(args.seeds)]
    n = len(res)
    rows = [("ρ alone (before)", sum(r["plain_ok"] for r in res), sum(
        r["plain_several_ok"] for r in res)),
        ("change over own baseline", sum(r["new_ok"] for r in res),
         sum(r["new_several_ok"] for r in res))]
    print(f"{n} constructed cases ({args.rows} rows at {1 / DT:g} Hz, {N_AXES} axes, "
          f"fault ρ {args.fault:g}; chattering axis in alarm at the fault's onset in "
          f"{sum(r['chattering_in_alarm'] for r in res)})")
    print(table(["rule", "faulty axis named", "several right"],
                [(name, f"{a}/{n}", f"{b}/{n}") for name, a, b in rows]))
    k = min(args.rows, 5000)
    cpu = {True: [], False: []}
    for _ in range(3):
        for flag in (False, True):
            cpu[flag].append(cpu_per_sample(k, flag))
    base, new = min(cpu[False]), min(cpu[True])
    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    print(table(["detector, one row a call", "µs/sample", "ratio", "peak RSS MB"],
                [("without baseline", base, 1.0, rss), ("with baseline", new,
                                                        new / base, rss)]))
    save_json("localisation_benchmark.json", {
        "machine": machine(), "args": vars(args), "cases": res,
        "summary": {name: {"named": a, "several": b, "n": n} for name, a, b in rows},
        "cpu_us_per_sample": {"without_baseline": base, "with_baseline": new}})
    log("done")
    return 0


if __name__ == "__main__":
    sys.exit(main())
