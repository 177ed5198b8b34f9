"""``pwmp record OUT.mcap --robot R``: record a robot's input and output keys."""

from __future__ import annotations

import sys
import threading

from pwmp.cli._zenoh import add_wait_argument, add_zenoh_arguments, open_session
from pwmp.cli._args import joint_names, positive_float
from pwmp.cli._signals import stop_on_signals, wait_stop


def add_arguments(parser) -> None:
    parser.add_argument("out", metavar="OUT.mcap", help="MCAP file to write")
    g = parser.add_argument_group("record")
    g.add_argument("--robot", "-r", required=True, help="robot name")
    g.add_argument("--prefix", default="robots", help="key prefix (default robots)")
    g.add_argument("--duration", type=positive_float, metavar="S",
                   help="stop after S seconds (default: until SIGINT/SIGTERM)")
    g.add_argument("--json", action="store_true",
                   help="store msgpack payloads as JSON (Foxglove decodes JSON)")
    g.add_argument("--ros2", action="store_true",
                   help="write a ROS 2 MCAP: joint keys as sensor_msgs/JointState, "
                        "alarms and localisation as diagnostic_msgs/DiagnosticArray")
    g.add_argument("--joints", type=joint_names, default=None, metavar="A,B,…",
                   help="joint names of the JointState messages (default axis1..axisN)")
    add_wait_argument(g)
    add_zenoh_arguments(parser)


def run(args) -> int:
    from pwmp.agent.record import Recorder

    stop = threading.Event()
    stop_on_signals(stop)
    # the file first: a missing folder is bad input (exit 2) before any network wait
    rec = Recorder(args.out, args.robot, args.prefix, transcode_json=args.json,
                   ros2=args.ros2, joints=args.joints).open()
    with rec:  # stops the writer and closes the file also when the session fails
        with open_session(args, "record") as session:
            rec.attach(session)
            print(f"pwmp record: {rec.key} -> {args.out}"
                  + (f" for {args.duration:g} s" if args.duration else ""),
                  file=sys.stderr, flush=True)
            print("pwmp-record: ready", file=sys.stderr, flush=True)
            wait_stop(stop, args.duration)
            rec.stop()  # undeclared while the session is still open
    print(rec.stats.summary(args.out))
    return 0
