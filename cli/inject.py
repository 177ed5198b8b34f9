"""``pwmp inject IN OUT``: add a torque fault of eqs. (30)-(32) to a recording.

Writes OUT and its sidecar ``OUT.faults.json`` (the faults of IN's sidecar, if any,
followed by this one). ``--start``/``--end`` are seconds on the concatenated
timeline (row k at k·median_dt), see :mod:`pwmp.models.sim.faults`.
"""

from __future__ import annotations

import argparse
import math
import sys

from pwmp.cli._args import add_recording_arguments, load_data, positive_int


def _finite_float(text: str) -> float:
    value = float(text)
    if not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"{text!r} is not a finite number")
    return value


def add_arguments(parser) -> None:
    parser.add_argument("input", metavar="IN",
                        help="input recording (CSV[.gz], or a rosbag2/MCAP/vendor log "
                             "with the recording options below)")
    parser.add_argument("out", metavar="OUT", help="output recording (CSV[.gz])")
    parser.add_argument("--kind", required=True, choices=("relative", "friction", "bias"),
                        help="relative (30), friction (31) or bias (32)")
    parser.add_argument("--axis", required=True, type=positive_int, metavar="A",
                        help="1-based axis")
    parser.add_argument("--size", required=True, type=_finite_float, metavar="LAMBDA",
                        help="λ_r (fraction of τ), λ_f or λ_b (normalised torque)")
    parser.add_argument("--start", required=True, type=_finite_float, metavar="T0",
                        help="start (s, concatenated timeline)")
    parser.add_argument("--end", required=True, type=_finite_float, metavar="T1",
                        help="end (s, concatenated timeline, exclusive)")
    add_recording_arguments(parser)


def run(args) -> int:
    from pwmp.models.sim.faults import (
        describe_fault,
        inject_fault,
        read_fault_sidecar,
        write_fault_sidecar,
    )
    from pwmp.models.core.recording import save_recording

    print(f"pwmp inject: reading {args.input} ...", file=sys.stderr)
    rec = load_data(args, path=args.input)
    spec = describe_fault(rec, args.kind, args.axis, args.size, args.start, args.end)
    out = inject_fault(rec, args.kind, args.axis, args.size, args.start, args.end)
    earlier = read_fault_sidecar(args.input)
    path = save_recording(out, args.out)
    side = write_fault_sidecar(path, [*earlier, spec])
    print(f"wrote {path} and {side}: {spec['kind']} fault {spec['equation']} on axis "
          f"{spec['axis']}, size {spec['size']:g}, rows {spec['start_row']}.."
          f"{spec['end_row'] - 1} ({spec['end_row'] - spec['start_row']} rows)")
    return 0
