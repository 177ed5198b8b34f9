"""``pwmp calibrate MODEL DATA -o OUT``: η re-set on a commissioning run, no refit.

DATA is healthy operation of the robot where it works (an hour or a shift: the
motions, payloads and warm-up it really has). Per axis it prints η before and after,
the alarm intervals the detector raises on DATA at each, and the share of instants
with M ≥ η; the polynomials, the domain and the warm-up stay as fitted, σ(x) too
unless ``--noise-scale`` (:func:`pwmp.models.fit.commission.commission`). A rule option
left out keeps each axis' own rule (the one it was fitted with).
"""

from __future__ import annotations

import sys
import time
from dataclasses import replace
from pathlib import Path

from pwmp.cli._args import add_recording_arguments, load_data
from pwmp.cli._eta_args import (add_eta_rule_arguments, describe_commissioning,
                                eta_rule_given, save_and_print)


def add_arguments(parser) -> None:
    parser.add_argument("model", metavar="MODEL", help="model file (from `pwmp fit`)")
    parser.add_argument("data", metavar="DATA",
                        help="healthy recording of the robot where it works (CSV[.gz], "
                        "rosbag2, MCAP, vendor log), same axes and rate")
    parser.add_argument("-o", "--output", required=True, metavar="OUT",
                        help="model file to write (may be MODEL itself)")
    parser.add_argument("--noise-scale", action="store_true",
                        help="learn the noise scale σ(x) again too, on the first half of "
                        "DATA's trajectories, and η on the rest (default: σ(x) as "
                        "fitted, η on every row)")
    add_recording_arguments(parser)
    add_eta_rule_arguments(parser.add_argument_group(
        "rule of η (eqs. 1-2)", "an option left out keeps each axis' own rule (the "
        "one it was fitted with); the options given replace it on every axis"), own=True)


def format_commissioning(record: dict) -> str:
    """Per axis: η before and after, and the alarm intervals on the run at each; a
    warning per axis whose η was kept, and when the new η rests on few windows."""
    from pwmp.models.core.calibration import NOISE_MIN_WINDOWS

    head = f"{'axis':>4} {'η before':>10} {'η after':>10} {'alarms before':>14} " \
           f"{'alarms after':>13}"
    lines = [head, "-" * len(head)]
    for i, (b, a) in enumerate(zip(record["eta_before"], record["eta_after"])):
        if b is None:
            lines.append(f"{i + 1:>4} {'-':>10} {'-':>10} {'not monitored':>14}")
            continue
        lines.append(f"{i + 1:>4} {b:>10.4g} {a:>10.4g} {record['alarms_before'][i]:>14} "
                     f"{record['alarms_after'][i]:>13}")
    if record.get("noise_scale"):
        lines.append("(σ(x) learned again: η after is in the new σ's units, not "
                     "comparable with η before; the alarm counts are)")
    for axis, why in record["kept"].items():
        lines.append(f"warning: axis {axis}: η kept as fitted: {why}")
    if record["min_windows"] < NOISE_MIN_WINDOWS:
        lines.append(f"warning: η rests on {record['min_windows']} complete metric "
                     f"windows (fewer than {NOISE_MIN_WINDOWS}): record a longer healthy "
                     "run (an hour or a shift)")
    return "\n".join(lines)


def run(args) -> int:
    from pwmp.models.core.errors import PwmpError
    from pwmp.models.core.modelfile import load_model
    from pwmp.models.core.records import CalibrationConfig
    from pwmp.models.fit.commission import commission

    out = Path(args.output)
    if not out.parent.is_dir():
        raise PwmpError(f"cannot write {out}: directory {out.parent} does not exist")
    given = eta_rule_given(args)   # a bad combination fails before anything is read
    model = load_model(args.model)
    print(f"pwmp calibrate: model {model.model_id}, {model.n_axes} axes; reading "
          f"{args.data} ...", file=sys.stderr)
    rec = load_data(args, n_axes=model.n_axes, dt=model.features.dt)
    cfg = None
    if given:   # the given options over the model's stored rule
        stored = model.metadata.get("fit_config", {}).get("calibration", {})
        try:
            cfg = replace(CalibrationConfig.from_dict(stored), **given)
        except PwmpError as exc:
            raise PwmpError(f"the model's calibration config: {exc}") from None
    t0 = time.perf_counter()
    print(f"pwmp calibrate: {rec.n_samples} rows, {rec.trajectory_ids().size} "
          "trajectories; detecting at the fit's η, re-setting η, detecting again ...",
          file=sys.stderr)
    record = commission(model, rec, cfg, noise=args.noise_scale)
    save_and_print(model, out, t0, describe_commissioning(record),
                   format_commissioning(record))
    return 0
