"""``pwmp detect MODEL DATA [--json]``: alarm intervals and localisation of a recording.

Axes without polynomial (n_m = 0) are not monitored: named in the text, listed in the
JSON's ``unmonitored``, ``out_of_domain`` null."""

from __future__ import annotations

import json

from pwmp.cli._args import add_alarm_arguments, add_recording_arguments, load_data


def add_arguments(parser):
    parser.add_argument("model", help="model file written by `pwmp fit`")
    parser.add_argument("data", help="recording (CSV or CSV.gz)")
    add_recording_arguments(parser)
    parser.add_argument("--json", action="store_true", help="print the JSON report")
    add_alarm_arguments(parser)


def run(args) -> int:
    from pwmp.models.core.detector import AlarmParams
    from pwmp.models.core.pipeline import detect_recording
    from pwmp.models.core.modelfile import load_model

    model = load_model(args.model)
    rec = load_data(args, n_axes=model.n_axes)
    params = AlarmParams(on_delay=args.on_delay, off_delay=args.off_delay,
                         clear_ratio=args.clear_ratio)
    report, *_ = detect_recording(model, rec, params)
    if args.json:
        print(json.dumps(report))
        return 0
    print(f"{report['rows']} rows, model {report['model_id']}, "
          f"{len(report['alarms'])} alarm interval(s)")
    if report["unmonitored"]:
        print("not monitored (no polynomial): "
              + ", ".join(f"axis {a}" for a in report["unmonitored"]))
    print(f"{'axis':>4} {'start':>8} {'end':>8} {'peak M/η':>9} {'localised':>9}")
    for a in report["alarms"]:
        loc = "-" if a["localised_axis"] is None else a["localised_axis"]
        loc = f"{loc}+" if a.get("several") else loc  # several axes moved at once
        print(f"{a['axis']:>4} {a['start']:>8} {a['end']:>8} {a['peak_ratio']:>9.2f} "
              f"{loc:>9}")
    if any(a.get("several") for a in report["alarms"]):
        print("+: several axes moved at once (a contact or a common cause?)")
    ood = ", ".join(f"axis {k}: {'-' if v is None else v}"
                    for k, v in report["out_of_domain"].items())
    print(f"out of domain: {ood}")
    return 0
