"""``pwmp detect MODEL DATA [--json]``: alarm intervals and localisation of a recording.

Axes without polynomial (n_m = 0) are not monitored: named in the text, listed in the
JSON's ``unmonitored``, ``out_of_domain`` null. An axis out of its training domain is
not monitored while it lasts (:mod:`pwmp.models.core.domain`): the text gives each
axis' share of rows out of domain and of time not monitored, and a ``WARNING`` line
when most rows of an axis are out of its domain; the exit code is then 1 (the alarm
count says nothing about that axis), also with ``--json``."""

from __future__ import annotations

import json
import sys

from pwmp.cli._args import (add_alarm_arguments, add_recording_arguments, alarm_params,
                            load_data)

#: exit code when most rows of a monitored axis are out of its training domain
EXIT_MOSTLY_OUT = 1


def add_arguments(parser):
    parser.add_argument("model", help="model file written by `pwmp fit`")
    parser.add_argument("data", help="recording (CSV or CSV.gz)")
    add_recording_arguments(parser)
    parser.add_argument("--json", action="store_true", help="print the JSON report")
    add_alarm_arguments(parser)


def with_seconds(report: dict, dt: float) -> dict:
    """Beside each interval's ``start``/``end`` rows (0-based, inclusive), its
    ``start_s``/``end_s`` on the concatenated timeline t = row · dt, and ``dt``."""
    report["dt"] = float(dt)
    for a in report["alarms"]:
        a["start_s"], a["end_s"] = a["start"] * float(dt), a["end"] * float(dt)
    return report


def _pct(v) -> str:
    return "-" if v is None else f"{100 * v:.1f} %"


def mostly_out_line(report: dict) -> str | None:
    """The loud line when most rows of an axis are out of its training domain."""
    axes = report["mostly_out_of_domain"]
    if not axes:
        return None
    share = report["out_of_domain_share"]
    what = ", ".join(f"axis {a} ({_pct(share[str(a)])})" for a in axes)
    return (f"WARNING: most rows out of the training domain on {what}: these axes were "
            "not monitored there, so no alarm on them means nothing; record the "
            "motions of this recording in the training data and refit")


def run(args) -> int:
    from pwmp.models.core.pipeline import detect_recording
    from pwmp.models.core.modelfile import load_model

    model = load_model(args.model)
    rec = load_data(args, n_axes=model.n_axes, dt=model.features.dt)
    params = alarm_params(args)
    report, *_ = detect_recording(model, rec, params)
    with_seconds(report, model.features.dt)
    loud = mostly_out_line(report)
    code = EXIT_MOSTLY_OUT if loud else 0
    if args.json:
        print(json.dumps(report))
        if loud:
            print(f"pwmp detect: {loud}", file=sys.stderr)
        return code
    print(f"{report['rows']} rows, model {report['model_id']}, "
          f"{len(report['alarms'])} alarm interval(s)")
    if loud:
        print(loud)
    left_out = set(report["not_fitted"])
    if set(report["unmonitored"]) - left_out:
        print("not monitored (no polynomial): " + ", ".join(
            f"axis {a}" for a in report["unmonitored"] if a not in left_out))
    if left_out:
        print("not monitored (not in the model, fitted with --axes): "
              + ", ".join(f"axis {a}" for a in sorted(left_out)))
    print(f"{'axis':>4} {'start row':>9} {'end row':>9} {'start s':>9} {'end s':>9} "
          f"{'peak M/η':>9} {'localised':>9}")
    for a in report["alarms"]:
        loc = "-" if a["localised_axis"] is None else a["localised_axis"]
        loc = f"{loc}+" if a.get("several") else loc  # several axes moved at once
        print(f"{a['axis']:>4} {a['start']:>9} {a['end']:>9} {a['start_s']:>9.3f} "
              f"{a['end_s']:>9.3f} {a['peak_ratio']:>9.2f} {loc:>9}")
    if report["alarms"]:
        print(f"(rows: 0-based sample index, end row inclusive; s: t = row x "
              f"{report['dt']:g} s on the recording's concatenated timeline, the time "
              "the agent reports when the file is replayed)")
    if any(a.get("several") for a in report["alarms"]):
        print("+: several axes moved at once (a contact or a common cause?)")
    ood = ", ".join(f"axis {k}: {'-' if v is None else v}"
                    for k, v in report["out_of_domain"].items())
    print(f"out of domain: {ood}")
    nm = ", ".join(f"axis {k}: {_pct(v)}"
                   for k, v in report["not_monitored_share"].items())
    print(f"time not monitored (out of domain): {nm}")
    return code
