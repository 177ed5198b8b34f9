"""The rule of η (eqs. 1-2) on the command line, and the per-axis table of a model's
calibration: shared by ``pwmp fit`` and ``pwmp calibrate``. Every default lives in
:class:`pwmp.models.core.records.CalibrationConfig`."""

from __future__ import annotations

import time

from pwmp.cli._args import interval, positive_float, positive_int

#: command-line destination -> CalibrationConfig field (only those given are passed)
_RULE_FIELDS = {"fa": "fa", "r": "r", "window": "window", "window_s": "window_s",
                "metric": "metric", "eta_method": "method", "quantile": "quantile",
                "margin": "margin", "rate_per_hour": "rate_per_hour"}


def add_eta_rule_arguments(group, own: bool = False) -> None:
    """The metric M of eq. (1) and the rule for η: an option left out takes the
    CalibrationConfig default (``pwmp fit``) or, ``own``, each axis' own
    (``pwmp calibrate``)."""
    from pwmp.models.core.metrics import METRICS
    from pwmp.models.core.records import ETA_METHODS, CalibrationConfig

    d = CalibrationConfig()

    def default(value) -> str:
        return " (default: each axis' own)" if own else f" (default {value})"
    group.add_argument("--metric", choices=sorted(METRICS),
                       help="windowed metric M of eq. (1)" + default(d.metric))
    group.add_argument("--window", type=positive_int, metavar="T",
                       help="window T of M in samples" + default(d.window))
    group.add_argument("--window-s", type=positive_float, metavar="SECONDS",
                       dest="window_s",
                       help="window T of M in seconds instead, converted at the "
                       "recording's rate (overrides --window)")
    group.add_argument("--eta-method", choices=ETA_METHODS,
                       help="rule for η: eq2 (eq. 2 with --fa, --r), quantile (--margin "
                       "× the --quantile of M), trajmax (--margin × the --quantile of "
                       "the per-trajectory maxima of M) or rate (--rate-per-hour "
                       "healthy alarms per hour, from the tail of M's exceedances: "
                       "an hour or more of healthy data)" + default(d.method))
    group.add_argument("--fa", type=interval(0.0, 1.0, "(]"), metavar="FA",
                       help="false-alarm level FA of eq. (2)" + default(f"{d.fa:g}"))
    group.add_argument("--r", type=positive_int, metavar="R",
                       help="moment order r of eq. (2)" + default(d.r))
    group.add_argument("--quantile", type=interval(0.0, 1.0, "(]"), metavar="Q",
                       help="quantile of the quantile/trajmax rules"
                       + default(f"{d.quantile:g}"))
    group.add_argument("--margin", type=positive_float, metavar="X",
                       help="factor on that quantile" + default(f"{d.margin:g}"))
    group.add_argument("--rate-per-hour", type=positive_float, metavar="R",
                       help="rate rule: healthy alarm onsets per hour on each axis "
                       + default(f"{d.rate_per_hour:g}"))


def eta_rule_given(args) -> dict:
    """CalibrationConfig fields of the rule options given (the others left out); an
    option of the rate rule without ``--eta-method rate`` fails in one line."""
    from pwmp.models.core.errors import PwmpError

    given = {f: getattr(args, k) for k, f in _RULE_FIELDS.items()
             if getattr(args, k, None) is not None}
    if "rate_per_hour" in given and given.get("method") != "rate":
        raise PwmpError("--rate-per-hour applies to --eta-method rate only")
    return given


def describe_commissioning(record: dict) -> str:
    """One line of ``metadata["commissioning"]``
    (:func:`pwmp.models.fit.commission.commission`): the healthy run that re-set η and
    the alarm intervals the detector raised on it at the fit's η and at the new one."""
    sigma = (", σ(x) learned again on its first half" if record.get("noise_scale")
             else "")
    return (f"η re-set on {record['seconds'] / 3600.0:.2f} h of healthy data "
            f"({record['n_trajectories']} trajectories, {record['source']}{sigma}): "
            f"{sum(record['alarms_before'])} alarm interval(s) at the fit's η, "
            f"{sum(record['alarms_after'])} at the new one")


def _where(model) -> str:
    """Which healthy data η of ``model`` was calibrated on."""
    comm = model.metadata.get("commissioning")
    if comm:
        return (f"a commissioning run ({comm['seconds'] / 3600.0:.2f} h, "
                f"{comm['n_trajectories']} trajectories, {comm['source']})")
    meta = model.metadata.get("calibration_data") or {}
    return (f"out-of-fold residuals ({meta['folds']} folds)" if meta.get("folds")
            else "held-out trajectories" if meta else "training rows")


def format_calibration(model) -> str:
    """Per axis: η, its rule, the requested false-alarm level and the share of the
    calibration instants with M ≥ η (out of fold when cross-fitted), and the calibration
    rows no polynomial covered (left out of M)."""
    head = (f"{'axis':>4} {'η':>9} {'rule':>14} {'FA asked':>9} {'FA on cal.':>10} "
            f"{'rows out':>8}")
    noise = model.metadata.get("noise_scale")
    lines = [f"η calibrated on {_where(model)}"
             + (f"; noise scale σ(x) {noise}" if noise else "") + ":", head,
             "-" * len(head)]
    for a in model.axes:
        c = a.calibration
        if not c.calibrated:
            lines.append(f"{a.axis:>4} {'-':>9} {c.unmonitored or c.error or '-'}")
            continue
        e = c.eta
        rule = (f"eq2 r={e.r}" if e.method == "eq2" else "rate"
                if e.method == "rate" else f"{e.method} x{e.margin:g}")
        measured = c.train_false_alarm_rate
        measured = float("nan") if measured is None else measured
        asked = f"{e.fa:g}/h" if e.method == "rate" else f"{e.fa:.4g}"
        lines.append(f"{a.axis:>4} {e.eta:>9.4g} {rule:>14} {asked:>9} "
                     f"{measured:>10.4g} {e.n_out_of_domain:>8}")
    return "\n".join(lines)


def save_and_print(model, out, t0: float, *texts: str) -> None:
    """Write ``model`` to ``out`` (a failure: one line), then print ``texts``, the
    calibration table and the model id with the seconds since ``t0``."""
    from pwmp.models.core.errors import PwmpError
    from pwmp.models.core.modelfile import save_model

    try:
        model_id = save_model(model, out)
    except OSError as exc:
        raise PwmpError(f"cannot write {out}: {exc.strerror or exc}") from None
    for text in texts:
        print(text)
    print(format_calibration(model))
    print(f"model {model_id} written to {out} ({time.perf_counter() - t0:.1f} s)")
