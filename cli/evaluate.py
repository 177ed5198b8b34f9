"""``pwmp evaluate MODEL DATA``: precision of a model on a recording (Tables 1, 2, 5).

Per axis: the normalised residual percentiles M_q of eq. (22), the trivial
percentiles of eq. (6), the M95 of two baselines on the same rows (the zero predictor
and a single least-squares fit of the library, ``baselines`` in the JSON; see
docs/modelling.md), MAE/MSE and the sensitivity to a 10 % torque error (eq. 30).
``--json`` prints the report of :func:`pwmp.models.fit.evaluate.evaluate`,
``{"axes": {"1": {...}, ...}}``, as strict JSON (a non-finite number, such as the
trivial percentile of a single polynomial, becomes ``null``).
"""

from __future__ import annotations

import json
import math
import sys

from pwmp.cli._args import add_recording_arguments, load_data


def add_arguments(parser) -> None:
    parser.add_argument("model", metavar="MODEL", help="model file (from `pwmp fit`)")
    parser.add_argument("data", metavar="DATA",
                        help="recording to evaluate on (CSV[.gz]), same axes")
    add_recording_arguments(parser)
    parser.add_argument("--json", action="store_true",
                        help="print the report as JSON instead of a table")


def strict_json(obj):
    """Replace NaN and ±inf by None so that any JSON parser reads the output."""
    if isinstance(obj, dict):
        return {k: strict_json(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [strict_json(v) for v in obj]
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    return obj


def mostly_out_line(report: dict) -> str | None:
    """A warning when most rows of an axis are out of its training domain (their
    scores rest on the few rows left: ``coverage`` is the share in domain)."""
    from pwmp.models.core.domain import mostly_out

    out = [(k, 1.0 - ax["coverage"]) for k, ax in report["axes"].items()
           if ax.get("n_samples") and ax.get("n_models", 1)
           and mostly_out(1.0 - ax["coverage"])]
    if not out:
        return None
    what = ", ".join(f"axis {k} ({100 * s:.1f} %)" for k, s in out)
    return (f"WARNING: most rows out of the training domain on {what}: the scores of "
            "these axes rest on the rows left")


def run(args) -> int:
    from pwmp.models.fit.evaluate import evaluate, format_table
    from pwmp.models.core.modelfile import load_model

    print(f"pwmp evaluate: loading {args.model} ...", file=sys.stderr)
    model = load_model(args.model)
    print(f"pwmp evaluate: model {model.model_id}, {model.n_axes} axes; reading "
          f"{args.data} ...", file=sys.stderr)
    rec = load_data(args, n_axes=model.n_axes, dt=model.features.dt)
    report = evaluate(model, rec)
    line = mostly_out_line(report)
    if line:
        print(f"pwmp evaluate: {line}", file=sys.stderr)
    if args.json:
        print(json.dumps(strict_json(report), indent=2, allow_nan=False))
    else:
        print(format_table(report))
    return 0
