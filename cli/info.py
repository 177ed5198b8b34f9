"""``pwmp info MODEL``: what a model file holds, readable (or ``--json``).

Model id, schema and pwmp versions, the feature spec (eq. 7), the library (eqs. 8–9),
per axis the number of polynomials n_m, non-zero coefficients, th, the torque scale
and the fit time, η of eq. (2) when calibrated (an axis without polynomial is "not
monitored"), and the training-data reference.
"""

from __future__ import annotations

import json
import sys

from pwmp.cli.evaluate import strict_json
from pwmp.cli._eta_args import describe_commissioning
from pwmp.models.fit.payload_range import describe_tools
from pwmp.models.fit.warmup import describe_warmup, warmup_summary


def add_arguments(parser) -> None:
    parser.add_argument("model", metavar="MODEL", help="model file (from `pwmp fit`)")
    parser.add_argument("--json", action="store_true",
                        help="print the summary as JSON instead of text")


def _schema_of(path) -> int | None:
    """Schema version written in the outer map (the file is known to be valid)."""
    import msgpack

    with open(path, "rb") as fh:
        outer = msgpack.unpackb(fh.read(), raw=False, strict_map_key=False)
    return outer.get("schema")


def describe(model, schema=None) -> dict:
    """Plain-data summary of a :class:`~pwmp.models.core.model.PwmpModel`."""
    from pwmp.models.core.calibration import monitored
    from pwmp.models.core.records import fitted_th
    from pwmp.models.fit.coverage import coverage_warning

    meta = model.metadata or {}
    cfg = meta.get("fit_config", {}) or {}
    spec = model.features
    lib = model.library
    library = {"kind": lib.kind, "degree": lib.degree, "n_terms": lib.n_terms,
               "n_base_features": len(lib.base_names_)}
    if hasattr(lib, "axis_kinds"):
        library["axis_kinds"] = "".join(lib.axis_kinds)
        library["friction_eps"] = lib.friction_eps
    axes = []
    for a in model.axes:
        axes.append({
            "axis": a.axis, "n_models": a.n_models, "n_coeffs": a.n_coeffs,
            "monitored": monitored(a),
            "th": fitted_th(model, a.axis), "y_scale": a.y_scale, "y_ref": a.y_ref,
            "fit_seconds": a.fit.fit_seconds, "n_iter": a.fit.n_iter,
            "n_train": a.fit.n_train, "remaining": a.fit.remaining,
            "explained_share": a.fit.explained_share,
            "coverage_target": a.fit.coverage_target,
            "th_steps": [list(t) for t in a.fit.th_steps],
            "n_models_fitted": a.fit.n_models_fitted,
            "coverage_warning": (coverage_warning(a.axis, a.fit,
                                                  fitted_th(model, a.axis))
                                 if a.n_models else None),
            "domains": a.polyset.domains is not None,
            "calibration": a.calibration.to_dict() or None,
        })
    return {
        "model_id": model.model_id,
        "schema": schema,
        "pwmp_version": meta.get("pwmp_version"),
        "python": meta.get("python"),
        "created_unix": meta.get("created_unix"),
        "n_axes": model.n_axes,
        "features": {"derivative": spec.method, "half_width": spec.half_width,
                     "polyorder": spec.polyorder, "lag_samples": spec.lag,
                     "lag_seconds": spec.lag * spec.dt, "window_s": spec.window_s,
                     "tau_filter": spec.tau_filter, "dt": spec.dt,
                     "use_measured_qd": spec.use_measured_qd,
                     "n_features": spec.n_features},
        "library": library,
        "fit": {k: cfg.get(k) for k in ("solver", "mode", "seed", "n_min", "max_iter")
                if k in cfg}
               | ({"context_terms": cfg["context_terms"]}
                  if cfg.get("mode") == "clustered" and cfg.get("context_terms") else {})
               | ({"wall_seconds": meta["fit_wall_seconds"]}
                                if "fit_wall_seconds" in meta else {}),
        "axes": axes,
        "training": meta.get("training"),
        "calibration_data": meta.get("calibration_data"),
        "commissioning": meta.get("commissioning"),
        "payload": None if model.payload is None else model.payload.to_dict(),
        "load_friction": (None if model.load_friction is None
                          else model.load_friction.to_dict()),
        "warmup": warmup_summary(meta),
        "tools": (describe_tools(meta["payload_fit"])
                  if "tools_asked" in meta.get("payload_fit", {}) else None),
        "data_warnings": list(meta.get("data_warnings", [])),
    }


def _fmt(value, spec="") -> str:
    if value is None:
        return "-"
    if isinstance(value, float) and spec:
        return format(value, spec)
    return str(value)


def _calibration_text(cal, monitored: bool = True) -> str:
    """One line for an axis' calibration (the map of
    :class:`~pwmp.models.core.records.AxisCalibration`): η, its rule and the metric."""
    if not monitored:
        return "not monitored: no polynomial (no residual, no η)"
    if not cal or "eta" not in cal or "metric" not in cal:
        return ("not calibrated" + (f": {cal['error']}" if cal and "error" in cal
                                    else ""))
    eta, metric = cal["eta"], cal["metric"]
    rule = eta["method"]
    if rule == "eq2":
        rule = f"eq. (2), FA {_fmt(eta['fa'], 'g')}, r {_fmt(eta['r'])}"
    elif rule == "rate" and isinstance(eta.get("tail"), dict):
        t = eta["tail"]
        rule = (f"rate {_fmt(eta['fa'], 'g')} alarms/h, tail ξ {_fmt(t.get('xi'), '.3g')} "
                f"over {_fmt(t.get('clusters'), '.0f')} clusters in "
                f"{_fmt(t.get('hours'), '.2f')} h")
    parts = [f"η {_fmt(eta['eta'], '.4g')} ({rule})",
             f"metric {metric['name']} window {_fmt(metric['window'])}"]
    fa = cal.get("train_false_alarm_rate")
    if fa is not None:
        parts.append(f"train FA {fa:.3g}")
    return "; ".join(parts)


def format_info(info: dict) -> str:
    f, lib = info["features"], info["library"]
    lines = [
        f"model      {info['model_id']}",
        (f"schema     {_fmt(info['schema'])}    pwmp {_fmt(info['pwmp_version'])}"
         f"    python {_fmt(info['python'])}"),
        (f"features   x = (q, q̇, q̈) of {info['n_axes']} axes, {f['n_features']} "
         f"columns; derivative {f['derivative']} (half width {f['half_width']} "
         f"samples = window {f['window_s'] * 1e3:.1f} ms, polyorder {f['polyorder']}), "
         f"lag {f['lag_samples']} samples = "
         f"{f['lag_seconds'] * 1e3:.1f} ms, dt {f['dt']:.6g} s, measured q̇ "
         f"{'used' if f['use_measured_qd'] else 'not used'}, τ "
         f"{'smoothed by the same window' if f['tau_filter'] else 'raw'}"),
        f"library    {lib['kind']}, degree {lib['degree']}, {lib['n_terms']} terms over "
        f"{lib['n_base_features']} base features"
        + (f", axis kinds {lib['axis_kinds']}" if "axis_kinds" in lib else ""),
    ]
    fit = info["fit"]
    if fit:
        lines.append("fit        " + ", ".join(
            f"{k} {_fmt(v, '.1f') if k == 'wall_seconds' else _fmt(v)}"
            for k, v in fit.items()))
    tr = info.get("training")
    if tr:
        lines.append(f"training   {tr.get('source')} (digest {tr.get('digest')}, "
                     f"{tr.get('n_samples')} samples, {tr.get('n_trajectories')} "
                     "trajectories)")
    else:
        lines.append("training   no reference stored")
    cal = info.get("calibration_data")
    lines.append(f"η from     {cal['n_trajectories']} held-out trajectories, "
                 f"{cal['n_samples']} samples" if cal else
                 "η from     the training rows (no held-out trajectories)")
    comm = info.get("commissioning")
    if comm:   # pwmp calibrate re-set η since
        lines.append(f"η since    {describe_commissioning(comm)}")
    pay = info.get("payload")
    if pay and pay.get("tools"):   # a pair of polynomials per tool, one tool per sample
        ranges = [(pay["lo"], pay["hi"]), *pay["tools"]]
        lines.append(f"payload    {len(ranges)} tools, each sample picking one and its "
                     "mass (from every axis; P_2k and P_2k+1 per axis): "
                     + ", ".join(f"tool {k} {lo:.2f} .. {hi:.2f} kg"
                                 for k, (lo, hi) in enumerate(ranges)))
    elif pay:
        lines.append(f"payload    a continuous range {pay['lo']:.2f} .. {pay['hi']:.2f} kg "
                     "beyond the lightest trained (one mass per sample, from every axis; "
                     "P_0 and P_1 per axis)")
        if pay.get("second"):   # one (mass, coordinate) per sample, P_2 as well
            s_lo, s_hi = pay["second"]
            lines.append(f"           and a second direction of the last link, "
                         f"{s_lo:.2f} .. {s_hi:.2f} (0 .. 1 spans the trained ones; "
                         "P_2 per axis)")
    if info.get("tools"):   # asked: kept, or why one tool stays
        lines.append(f"tools      {info['tools']}")
    load = info.get("load_friction")
    if load:   # mu_a per joint, 0 where the bound or no fit holds it
        lines.append("friction   load-dependent, mu*|P_0|*tanh(qd/"
                     f"{load['eps']:g}) with mu = "
                     + " ".join(f"{v:.3f}" for v in load["mu"]))
    warm = info.get("warmup")
    if warm:   # tracked, or why not
        lines.append(f"warm-up    {describe_warmup(warm)}")
    head = (f"{'axis':>4} {'n_m':>5} {'#coeffs':>8} {'th':>5} {'expl %':>7} "
            f"{'y_scale':>10} {'y_ref':>7} {'fit s':>7}  calibration")
    lines += ["", head, "-" * len(head)]
    for a in info["axes"]:
        share = a.get("explained_share")
        lines.append(
            f"{a['axis']:>4} {a['n_models']:>5} {a['n_coeffs']:>8} "
            f"{_fmt(a['th'], 'g'):>5} "
            f"{_fmt(None if share is None else 100 * share, '.1f'):>7} "
            f"{a['y_scale']:>10.4g} {a['y_ref']:>7.4f} "
            f"{_fmt(a['fit_seconds'], '.2f'):>7}  {_calibration_text(a['calibration'], a.get('monitored', True))}")
    for a in info["axes"]:
        if a.get("th_steps"):
            lines.append(
                f"note: axis {a['axis']}: coverage rule raised th: " + ", ".join(
                    f"{t:g} explains {_fmt(None if s is None else 100 * s, '.1f')} %"
                    for t, s in a["th_steps"]))
    lines += [f"WARNING: {a['coverage_warning']}" for a in info["axes"]
              if a.get("coverage_warning")]
    lines += [f"warning: {w}" for w in info["data_warnings"]]
    return "\n".join(lines)


def run(args) -> int:
    from pwmp.models.core.modelfile import load_model

    print(f"pwmp info: loading {args.model} ...", file=sys.stderr)
    model = load_model(args.model)
    info = describe(model, _schema_of(args.model))
    if args.json:
        print(json.dumps(strict_json(info), indent=2, allow_nan=False))
    else:
        print(format_info(info))
    return 0
