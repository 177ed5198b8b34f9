"""``pwmp simulate OUT.csv[.gz]``: the built-in SCARA robot to a recording."""

from __future__ import annotations

import sys
import time

from pwmp.cli._args import positive_float, positive_int


def add_arguments(parser) -> None:
    parser.add_argument("out", metavar="OUT", help="output CSV (gzipped if it ends .gz)")
    parser.add_argument("--trajectories", type=positive_int, default=20, metavar="N",
                        help="number of trajectories (default 20)")
    parser.add_argument("--seed", type=int, default=0, metavar="S",
                        help="random seed; same seed, same file (default 0)")
    parser.add_argument("--duration", type=positive_float, default=30.0, metavar="SEC",
                        help="seconds per trajectory (default 30)")
    parser.add_argument("--rate", type=positive_float, default=250.0, metavar="HZ",
                        help="sampling rate (default 250)")


def run(args) -> int:
    import numpy as np

    from pwmp.models.core.recording import save_recording
    from pwmp.models.sim.simulate import simulate_with_truth

    print(f"pwmp simulate: {args.trajectories} trajectories x {args.duration:g} s at "
          f"{args.rate:g} Hz (seed {args.seed}) ...", file=sys.stderr)
    t0 = time.perf_counter()
    rec, truth = simulate_with_truth(args.trajectories, args.duration, args.seed,
                                     args.rate)
    path = save_recording(rec, args.out)
    elapsed = time.perf_counter() - t0
    loads = ", ".join(f"{p:g} kg x{int(c)}" for p, c in
                      zip(*np.unique(truth.payload_kg, return_counts=True)))
    print(f"wrote {path}: {rec.n_samples} rows, {args.trajectories} trajectories, "
          f"{rec.n_axes} axes, {args.rate:g} Hz; hidden payloads {loads} "
          f"({elapsed:.1f} s)")
    return 0
