"""``pwmp replay DATA``: publish a recording (CSV or MCAP) on a robot's input keys."""

from __future__ import annotations

import sys
import threading

from pwmp.cli._args import add_recording_arguments, non_negative_float, positive_int
from pwmp.cli._signals import stop_on_signals
from pwmp.cli._zenoh import add_wait_argument, add_zenoh_arguments, open_session


def add_arguments(parser) -> None:
    parser.add_argument("data", metavar="DATA",
                        help="CSV(.gz) recording, or an MCAP written by `pwmp record`; "
                             "a rosbag2 folder, or any MCAP/log with --topic/--map")
    add_recording_arguments(parser)
    g = parser.add_argument_group("replay")
    g.add_argument("--robot", "-r", default=None,
                   help="robot name (default r1 for CSV; the recorded one for MCAP)")
    g.add_argument("--prefix", default=None, help="key prefix (default robots)")
    g.add_argument("--speed", type=non_negative_float, default=1.0,
                   help="real time x SPEED; 0 = as fast as possible (default 1)")
    g.add_argument("--loop", action="store_true",
                   help="repeat until interrupted (times, seq and segment keep "
                        "increasing)")
    g.add_argument("--batch", type=positive_int, default=1,
                   help="samples per message (CSV; default 1)")
    g.add_argument("--combined", action="store_true",
                   help="publish joint_samples instead of joint_states + joint_torques")
    add_wait_argument(g, what="the router, then for a subscriber on each key")
    g.add_argument("--no-check", dest="check", action="store_false",
                   help="do not compare what was sent with the agent's status counts "
                   "(default: compare; a shortfall exits 1)")
    add_zenoh_arguments(parser)


def run(args) -> int:
    from pwmp.agent.replay import Replayer, source_passes
    from pwmp.cli._args import load_data
    from pwmp.models.io.bag import is_bag

    # an MCAP without --topic is one `pwmp record` wrote: replayed as recorded
    foreign = any((args.topic, args.column_map, args.joints, args.resample)) or (
        is_bag(args.data) and not args.data.endswith(".mcap"))
    passes, kind = source_passes(args.data, loop=args.loop, batch=args.batch,
                                 combined=args.combined,
                                 recording=load_data(args) if foreign else None)
    robot = args.robot or ("r1" if kind == "csv" else None)
    stop = threading.Event()
    stop_on_signals(stop)
    with open_session(args, "replay") as session:
        replayer = Replayer(session, robot, args.prefix, speed=args.speed,
                            wait_subscribers=args.wait, stop=stop,
                            check_timeout=5.0 if args.check else None)
        pace = "as fast as zenoh accepts" if args.speed == 0 else f"at x{args.speed:g}"
        print(f"pwmp replay: {args.data} -> {replayer.prefix or 'robots'}/"
              f"{robot or '<recorded>'}/... {pace}", file=sys.stderr, flush=True)
        stats = replayer.run(passes)
        deliveries = replayer.verify(timeout=max(args.wait, 1.0)) if args.check else []
    print(stats.summary())
    return _report(deliveries)


def _report(deliveries) -> int:
    """One line per robot on stdout; a loss, or nothing processed, is exit 1."""
    lost = unused = 0
    for d in deliveries:
        print(d.summary())
        lost += d.lost
        if d.counts is not None and d.samples and d.counts.processed == 0:
            unused += 1
            print(f"pwmp replay: {d.base}: the agent processed none of the "
                  f"{d.samples} samples", file=sys.stderr)
        if d.counts is None:
            print(f"pwmp replay: {d.base}: not checked, no agent answered its status",
                  file=sys.stderr)
        elif d.counts.rejected or d.counts.dropped:
            print(f"pwmp replay: {d.base}: the agent refused part of it (rejected, "
                  "dropped above); see its status and docs/wire.md", file=sys.stderr)
    if lost:
        print(f"pwmp replay: {lost} message(s) never reached the agent (counted in its "
              "status samples.in); see the lines above", file=sys.stderr)
        return 1
    return 1 if unused else 0
