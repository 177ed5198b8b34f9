"""``pwmp record OUT.mcap --robot R``: record a robot's input and output keys."""

from __future__ import annotations

import signal
import sys
import threading

from pwmp.cli._zenoh import add_zenoh_arguments, zenoh_settings
from pwmp.cli._args import positive_float


def add_arguments(parser) -> None:
    parser.add_argument("out", metavar="OUT.mcap", help="MCAP file to write")
    g = parser.add_argument_group("record")
    g.add_argument("--robot", "-r", required=True, help="robot name")
    g.add_argument("--prefix", default="robots", help="key prefix (default robots)")
    g.add_argument("--duration", type=positive_float, metavar="S",
                   help="stop after S seconds (default: until SIGINT/SIGTERM)")
    g.add_argument("--json", action="store_true",
                   help="store msgpack payloads as JSON (Foxglove decodes JSON)")
    add_zenoh_arguments(parser)


def run(args) -> int:
    import zenoh

    from pwmp.agent.record import Recorder
    from pwmp.agent.runtime import build_zenoh_config

    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    with zenoh.open(build_zenoh_config(zenoh_settings(args))) as session:
        rec = Recorder(args.out, args.robot, args.prefix, transcode_json=args.json)
        with rec.start(session):
            print(f"pwmp record: {rec.key} -> {args.out}"
                  + (f" for {args.duration:g} s" if args.duration else ""),
                  file=sys.stderr, flush=True)
            print("pwmp-record: ready", flush=True)
            stop.wait(args.duration)
    print(rec.stats.summary(args.out))
    return 0
