"""``pwmp import IN OUT.csv[.gz]``: a rosbag2 folder, an MCAP with ROS 2 messages or a
vendor CSV/parquet log to the project's CSV layout, so every other verb reads it."""

from __future__ import annotations

import sys

from pwmp.cli._args import add_recording_arguments, load_data


def add_arguments(parser) -> None:
    parser.add_argument("data", metavar="IN",
                        help="rosbag2 folder, .mcap, .db3, or a CSV/parquet log "
                             "(--map)")
    parser.add_argument("out", metavar="OUT",
                        help="CSV to write (gzip-compressed when it ends in .gz)")
    add_recording_arguments(parser)


def run(args) -> int:
    from pwmp.models.core.errors import RecordingError
    from pwmp.models.core.recording import median_dt, save_recording

    print(f"pwmp import: reading {args.data} ...", file=sys.stderr)
    rec = load_data(args)
    path = save_recording(rec, args.out)
    n_traj = len(rec.segments())
    try:
        step = f", step {median_dt(rec):.6g} s"
    except RecordingError:          # no trajectory of two samples: no step
        step = ""
    print(f"{path}: {rec.n_samples} samples, {rec.n_axes} axes, {n_traj} "
          f"trajector{'y' if n_traj == 1 else 'ies'}{step}"
          + (", velocities" if rec.qd is not None else ""))
    return 0
