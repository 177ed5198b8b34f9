"""``pwmp replay DATA``: publish a recording (CSV or MCAP) on a robot's input keys."""

from __future__ import annotations

import signal
import sys
import threading

from pwmp.cli._zenoh import add_wait_argument, add_zenoh_arguments, open_session
from pwmp.cli._args import positive_int


def _speed(text: str) -> float:
    import argparse

    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    if not v >= 0:
        raise argparse.ArgumentTypeError(f"must be >= 0, got {v}")
    return v


def add_arguments(parser) -> None:
    parser.add_argument("data", metavar="DATA",
                        help="CSV(.gz) recording, or an MCAP written by `pwmp record`")
    g = parser.add_argument_group("replay")
    g.add_argument("--robot", "-r", default=None,
                   help="robot name (default r1 for CSV; the recorded one for MCAP)")
    g.add_argument("--prefix", default=None, help="key prefix (default robots)")
    g.add_argument("--speed", type=_speed, default=1.0,
                   help="real time x SPEED; 0 = as fast as possible (default 1)")
    g.add_argument("--loop", action="store_true",
                   help="repeat until interrupted (times, seq and segment keep "
                        "increasing)")
    g.add_argument("--batch", type=positive_int, default=1,
                   help="samples per message (CSV; default 1)")
    g.add_argument("--combined", action="store_true",
                   help="publish joint_samples instead of joint_states + joint_torques")
    add_wait_argument(g, what="the router, then for a subscriber on each key")
    add_zenoh_arguments(parser)


def run(args) -> int:
    from pwmp.agent.replay import Replayer, source_passes

    passes, kind = source_passes(args.data, loop=args.loop, batch=args.batch,
                                 combined=args.combined)
    robot = args.robot or ("r1" if kind == "csv" else None)
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    with open_session(args, "replay") as session:
        replayer = Replayer(session, robot, args.prefix, speed=args.speed,
                            wait_subscribers=args.wait, stop=stop)
        print(f"pwmp replay: {args.data} -> {replayer.prefix or 'robots'}/"
              f"{robot or '<recorded>'}/... at x{args.speed:g}", file=sys.stderr,
              flush=True)
        stats = replayer.run(passes)
    print(stats.summary())
    return 0
