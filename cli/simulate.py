"""``pwmp simulate OUT.csv[.gz] [--robot NAME]``: a zoo robot (the built-in SCARA by
default) to a recording; ``--list-robots`` names the zoo."""

from __future__ import annotations

import sys
import time

from pwmp.cli._args import positive_float, positive_int


def add_arguments(parser) -> None:
    parser.add_argument("out", metavar="OUT", nargs="?",
                        help="output CSV (gzipped if it ends .gz)")
    parser.add_argument("--trajectories", type=positive_int, default=20, metavar="N",
                        help="number of trajectories (default 20)")
    parser.add_argument("--seed", type=int, default=0, metavar="S",
                        help="random seed; same seed, same file (default 0)")
    parser.add_argument("--duration", type=positive_float, default=30.0, metavar="SEC",
                        help="seconds per trajectory (default 30)")
    parser.add_argument("--rate", type=positive_float, default=None, metavar="HZ",
                        help="sampling rate of the built-in scara (default 250); a zoo "
                        "robot has its own")
    parser.add_argument("--robot", default="scara", metavar="NAME",
                        help="zoo robot: scara (default), scara-N, ur3-N, ur5-N, ur10-N, "
                        "panda-N, xarm7-N (N: robot seed); see docs/zoo.md")
    parser.add_argument("--motion", default=None, metavar="STYLE",
                        help="arms: pick-place, ptp, mixed, excitation or a comma list "
                        "(default: the robot's own)")
    parser.add_argument("--list-robots", action="store_true",
                        help="print the zoo's robot names and exit")


def run(args) -> int:
    import numpy as np

    from pwmp.models.core.errors import PwmpError
    from pwmp.models.core.recording import save_recording
    from pwmp.models.sim.simulate import simulate_with_truth
    from pwmp.models.sim.zoo import list_robots, robot

    if args.list_robots:
        print("\n".join(list_robots()))
        return 0
    if args.out is None:
        raise PwmpError("OUT is required (or --list-robots)")
    t0 = time.perf_counter()
    if args.robot == "scara":
        if args.motion not in (None, "ptp"):
            raise PwmpError("the built-in scara runs random point-to-point moves only")
        rate = 250.0 if args.rate is None else args.rate
        print(f"pwmp simulate: {args.trajectories} trajectories x {args.duration:g} s at "
              f"{rate:g} Hz (seed {args.seed}) ...", file=sys.stderr)
        rec, truth = simulate_with_truth(args.trajectories, args.duration, args.seed, rate)
        payload = truth.payload_kg
    else:
        if args.rate is not None:
            raise PwmpError(f"--rate: robot {args.robot} has its own sample rate")
        bot = robot(args.robot)
        rate = bot.rate_hz
        print(f"pwmp simulate: {args.robot}, {args.trajectories} trajectories x "
              f"{args.duration:g} s at {rate:g} Hz (seed {args.seed}) ...", file=sys.stderr)
        rec, truth = bot.simulate(args.trajectories, args.duration, args.seed,
                                  motion=args.motion)
        payload = np.array([truth.payload_kg[rec.trajectory == k].max()
                            for k in rec.trajectory_ids()])
    path = save_recording(rec, args.out)
    elapsed = time.perf_counter() - t0
    loads = ", ".join(f"{p:g} kg x{int(c)}" for p, c in
                      zip(*np.unique(np.round(payload, 2), return_counts=True)))
    print(f"wrote {path}: {rec.n_samples} rows, {args.trajectories} trajectories, "
          f"{rec.n_axes} axes, {rate:g} Hz; hidden payloads {loads} "
          f"({elapsed:.1f} s)")
    return 0
