"""``pwmp fit DATA -o MODEL``: Algorithm 1 on every axis of a healthy recording.

Only the options given on the command line are passed to
:class:`~pwmp.models.fit.fitting.FitConfig`; every default lives there. Progress goes to stderr,
the per-axis summary and the model id to stdout. η of eq. (2) is calibrated as part of
the fit (:func:`pwmp.models.core.calibration.calibrate_model`).
"""

from __future__ import annotations

import argparse
import sys
import time
import warnings
from pathlib import Path

from pwmp.cli._args import (add_recording_arguments, axes_list, interval, joint_names,
                            load_data, non_negative_float, positive_float, positive_int)
from pwmp.cli._eta_args import add_eta_rule_arguments, eta_rule_given, save_and_print
from pwmp.models.core.warmup import WARMUP_TIME_CONSTANT_S
from pwmp.models.fit.payload_range import MAX_TOOLS, MIN_TOOL_GAIN, describe_tools
from pwmp.models.fit.warmup import WARMUP_MIN_GAIN, describe_warmup

LIBRARIES = ("monomial", "manipulator", "rigid_body")
SOLVERS = ("omp", "lassolarscv", "lassolarsic")
MODES = ("merged", "grown", "literal", "clustered")  # pwmp.models.fit.fitting.MODES (tested equal)
CONTEXT_TERMS = ("all", "payload", "continuous")  # pwmp.models.fit.contexts.CONTEXT_TERMS (tested equal)

#: command-line destination -> FitConfig field (only those the user gave are passed)
_CONFIG_FIELDS = ("th", "degree", "library", "urdf", "urdf_joints", "axis_kinds",
                  "solver", "mode", "axes",
                  "seed", "jobs", "max_iter", "n_min", "merge_ratio", "block_s",
                  "context_terms", "shared_parameters", "payload_directions",
                  "payload_tools", "load_friction", "warmup_tracking", "coverage_target",
                  "derivative_domain_pad")


def _mode_text(cfg) -> str:
    """The mode that will run, with what a context may change in mode clustered."""
    if cfg.fit_mode != "clustered":
        return cfg.fit_mode
    if cfg.fit_context_terms == "continuous":
        return ("clustered, a continuous payload range, "
                + ("one set of inertial parameters" if cfg.shared_parameters
                   else "free coefficients per axis")
                + (", a second direction" if cfg.payload_directions == 2 else "")
                + (f", up to {cfg.payload_tools} tools" if cfg.payload_tools > 1 else "")
                + (", load-dependent friction" if cfg.load_friction else "")
                + (", warm-up tracked" if cfg.warmup_tracking else ""))
    return f"clustered, {cfg.fit_context_terms} contexts"


def _directions_list(text: str) -> list[int]:
    """``--auto-directions``: a comma list of 1 and/or 2."""
    values = _int_list(text)
    if not values or any(k not in (1, 2) for k in values):
        raise argparse.ArgumentTypeError(f"takes 1 and/or 2, got {text!r}")
    return values


def _non_negative_int(text: str) -> int:
    value = int(text)
    if value < 0:
        raise argparse.ArgumentTypeError(f"{text!r} is not a non-negative integer")
    return value


def _urdf(text: str) -> str:
    path = Path(text)
    if not path.is_file():
        raise argparse.ArgumentTypeError(f"{text!r}: no such URDF file")
    return str(path.resolve())


def _axis_kinds(text: str) -> str:
    kinds = text.strip().upper()
    if not kinds or any(k not in "RP" for k in kinds):
        raise argparse.ArgumentTypeError(
            f"{text!r}: give one letter R (rotary) or P (prismatic) per axis")
    return kinds


def _th(text: str):
    """One positive th, or a comma-separated list of one per axis."""
    vals = _float_list(text)
    return vals[0] if len(vals) == 1 else vals


def _list_of(convert, what: str):
    """argparse type: a comma-separated list of values accepted by ``convert``."""
    def parse(text: str) -> tuple:
        parts = [v for v in text.split(",") if v.strip()]
        try:
            vals = tuple(convert(v) for v in parts)
        except argparse.ArgumentTypeError as err:     # a number, but out of range
            raise argparse.ArgumentTypeError(
                str(err) if len(parts) == 1 else f"in {text!r}: {err}") from None
        except ValueError:
            raise argparse.ArgumentTypeError(
                f"{text!r} is not a list of {what}") from None
        if not vals:
            raise argparse.ArgumentTypeError("give at least one value")
        return vals
    return parse


_float_list = _list_of(positive_float, "numbers")
_int_list = _list_of(positive_int, "integers")


def add_arguments(parser) -> None:
    from pwmp.models.fit.fitting import DOMAIN_PAD, FitConfig

    parser.add_argument("data", metavar="DATA", help="healthy recording (CSV[.gz])")
    add_recording_arguments(parser)
    parser.add_argument("-o", "--output", required=True, metavar="MODEL",
                        help="model file to write (msgpack, see `pwmp info`)")
    g = parser.add_argument_group(
        "model", "Algorithm 1 and its parts; an option left out takes the "
        "pwmp.models.fit.fitting.FitConfig default")
    g.add_argument("--th", type=_th, metavar="TH",
                   help="precision threshold th of eq. (22); one number, or one per "
                   "axis (e.g. 0.3,0.3,0.3,0.3,1,1) for axes whose noise floor is "
                   "higher (see 'best rejected M95' in the summary)")
    g.add_argument("--degree", type=positive_int, metavar="D",
                   help="maximum total degree d of the monomials (eq. 9)")
    g.add_argument("--library", choices=LIBRARIES,
                   help="candidate terms: monomials of x (eq. 8), manipulator "
                   "base functions (sin/cos q, q̇, q̈, tanh q̇) or rigid_body (the "
                   "joint-torque regressor of the URDF's kinematics and friction; the "
                   "default when --urdf is given)")
    g.add_argument("--urdf", type=_urdf, metavar="FILE",
                   help="the robot's URDF: its kinematics (masses, tools, payloads "
                   "and friction are learned) for the rigid_body library")
    g.add_argument("--urdf-joints", type=joint_names, metavar="A,B,…",
                   help="the URDF joints that are the recording's axes, in order "
                   "(default: the movable joints from the root)")
    g.add_argument("--axis-kinds", type=_axis_kinds, metavar="KINDS",
                   help="R or P per axis, e.g. RRPR (manipulator library; all R "
                   "when left out)")
    g.add_argument("--solver", choices=SOLVERS, help="sparse solver S of eq. (16)")
    g.add_argument("--mode", choices=MODES,
                   help="merged (polynomials grown by merging whole trajectories "
                   "of one hidden context, pwmp.models.fit.merging), grown (refit on the "
                   "samples explained from time windows), literal (the paper's "
                   "Algorithm 1) or clustered (hidden contexts found on every axis "
                   "at once over short time blocks, pwmp.models.fit.contexts)")
    g.add_argument("--block-s", type=positive_float, metavar="S",
                   help="clustered mode: seconds of a block, the span one context "
                   "label holds")
    g.add_argument("--context-terms", choices=CONTEXT_TERMS,
                   help="clustered mode: what a hidden context may change: all "
                   "(every coefficient of every axis), payload (the last link's "
                   "inertial parameters, shared by all axes, and each joint's friction; "
                   "rigid_body library) or continuous (one payload mass over a "
                   "continuous range, estimated per sample from all axes; rigid_body "
                   "library)")
    g.add_argument("--no-shared-parameters", dest="shared_parameters",
                   action="store_const", const=False,
                   help="continuous payload range: fit each axis' regressor "
                   "coefficients on its own instead of one set of inertial parameters "
                   "for all axes")
    g.add_argument("--payload-directions", type=int, choices=(1, 2), metavar="K",
                   help="continuous payload range: directions of the last link's "
                   "parameters each sample estimates, 1 (a payload mass) or 2 (and a "
                   "tool's second direction)")
    g.add_argument("--payload-tools", type=int, choices=range(1, MAX_TOOLS + 1),
                   metavar="K",
                   help="continuous payload range: tools the robot changes, each with "
                   "its own offset of the last link's parameters and its own payload "
                   "direction; each sample picks one (kept when they remove "
                   f"{MIN_TOOL_GAIN:g} "
                   "of the fit's cost, else one tool; default 1)")
    g.add_argument("--no-load-friction", dest="load_friction", action="store_const",
                   const=False,
                   help="continuous payload range: do not identify the Coulomb friction "
                   "growing with each joint's torque, mu_a*|P_a0(x)|*tanh(qd_a/eps) "
                   "(identified by default with the polynomials, mu_a in [0, 0.1])")
    g.add_argument("--warmup-tracking", action=argparse.BooleanOptionalAction,
                   default=None,
                   help="continuous payload range: fit the direction of the drives' "
                   "warm-up (each joint's friction drifting together) and track it "
                   f"online with a {WARMUP_TIME_CONSTANT_S:g} s time constant, when that "
                   "lowers the calibration trajectories' residual by "
                   f"{100 * WARMUP_MIN_GAIN:g} %% or more (on by default)")
    g.add_argument("--merge-ratio", type=positive_float, metavar="R",
                   help="merged mode: a merge may raise M_q of eq. (22) to at most R "
                   "times that of its parts")
    g.add_argument("--coverage-target", type=interval(0.0, 1.0, "[]"), metavar="S",
                   help="share of an axis' training rows its polynomials must explain; "
                   "below it th of that axis is raised stepwise "
                   "(pwmp.models.fit.coverage; 0: only warn)")
    g.add_argument("--derivative-domain-pad", type=non_negative_float, metavar="S",
                   help="margin of the training domain beyond the training range of "
                   "q̇ and q̈, a share of each one's span (positions keep "
                   f"{DOMAIN_PAD:g}; default {FitConfig().derivative_domain_pad:g}): "
                   "samples beyond it are not monitored")
    g.add_argument("--derivative-window", type=_window, metavar="SECONDS|auto",
                   dest="derivative_window_s",
                   help="span 2h·dt of the derivative stencil in seconds, the same at "
                   "every sample rate, or 'auto': h of the least q̈ error on this "
                   "recording's own noise and motion (docs/modelling.md §3; default: "
                   "h = 3 samples)")
    g.add_argument("--half-width", type=positive_int, metavar="H",
                   help="half width h of the derivative stencil in samples (overrides "
                   "--derivative-window)")
    g.add_argument("--tau-filter", action="store_true", default=None,
                   help="smooth τ with the derivative window's zero-phase "
                   "Savitzky–Golay taps (parallel filtering)")
    g.add_argument("--n-min", type=positive_int, metavar="N",
                   help="samples per hypercube N_min (Step 2)")
    g.add_argument("--max-iter", type=positive_int, metavar="N",
                   help="iterations of Algorithm 1 per axis")
    g.add_argument("--seed", type=int, metavar="S",
                   help="random seed; same data, options and seed give the same "
                   "model id")
    d = parser.add_argument_group("data and execution")
    d.add_argument("--axes", type=axes_list, metavar="A,B",
                   help="1-based axes to fit, e.g. 1,2 (all when left out)")
    d.add_argument("--train-trajectories", type=positive_int, metavar="K",
                   help="use only the first K trajectories of DATA")
    d.add_argument("--jobs", type=_non_negative_int, metavar="N",
                   help="parallel axis fits (0: one per core)")
    add_calibration_arguments(parser)
    a = parser.add_argument_group(
        "automatic th and degree (pwmp.models.fit.autotune)",
        "fit every (th, degree) pair on the first trajectories, calibrate η on held-out "
        "ones, inject the faults of eqs. (30)-(32) into others and keep the pair that "
        "detects most among those within the false-alarm constraint (ties: fewer "
        "coefficients); refused (exit 2, with what to change) when no pair detects "
        "anything or none meets the constraint; --th/--degree are then ignored. With a "
        "URDF the candidates are the payload directions (--auto-directions) instead, "
        "th and degree the fit's own and --payload-directions ignored")
    a.add_argument("--auto", action="store_true",
                   help="choose th and degree (with a URDF: the payload directions) by "
                   "measured detectability")
    a.add_argument("--auto-th", type=_float_list, metavar="T,T",
                   help="candidate th values (default 0.1,0.2,0.3)")
    a.add_argument("--auto-degree", type=_int_list, metavar="D,D",
                   help="candidate degrees (default 2,3)")
    a.add_argument("--auto-directions", type=_directions_list, metavar="K,K",
                   help="with a URDF (a continuous payload range, where th and degree do "
                   "not shape the fit): candidate payload directions instead of the "
                   "(th, degree) grid (default 1,2)")
    from pwmp.models.fit.autochoice import MAX_FA_PER_HOUR  # numpy-free, light

    a.add_argument("--auto-max-fa", type=non_negative_float, metavar="F",
                   help="false-alarm constraint: alarm onsets per hour on the held-out "
                   f"healthy trajectories (default {MAX_FA_PER_HOUR:g})")


def _library_text(cfg) -> str:
    """The library as the summary names it (the rigid-body one: its URDF)."""
    if cfg.library == "rigid_body":
        return f"rigid_body of {Path(cfg.urdf).name}"
    return f"degree {cfg.degree}, {cfg.library}"


def _config(args):
    from pwmp.models.core.errors import PwmpError
    from pwmp.models.fit.fitting import FitConfig

    given = {k: getattr(args, k) for k in _CONFIG_FIELDS
             if getattr(args, k, None) is not None}
    if "urdf_joints" in given:
        given["urdf_joints"] = tuple(given["urdf_joints"])
    if "urdf" in given and "library" not in given:
        given["library"] = "rigid_body"   # the kinematics given: the regressor library
    given.update(_calibration_given(args))
    given.update(_features_given(args))
    cfg = FitConfig(**given)
    for field, flag in (("shared_parameters", "--no-shared-parameters"),
                        ("payload_directions", "--payload-directions"),
                        ("payload_tools", "--payload-tools"),
                        ("load_friction", "--no-load-friction"),
                        ("warmup_tracking", "--warmup-tracking"
                         if given.get("warmup_tracking") else "--no-warmup-tracking")):
        if field in given and not cfg.payload_range:
            raise PwmpError(f"{flag} applies to the continuous payload range (a URDF, "
                            "mode clustered, --context-terms continuous) only")
    return cfg


def _features_given(args) -> dict:
    """FitConfig derivative fields of the options given: a window without --half-width
    sets half_width 0 (h from the window, or from the data with ``auto``)."""
    out = {k: getattr(args, k) for k in ("derivative_window_s", "half_width", "tau_filter")
           if getattr(args, k, None) is not None}
    if "derivative_window_s" in out:
        out.setdefault("half_width", 0)
        if out["derivative_window_s"] == "auto":
            del out["derivative_window_s"]
            out["derivative_auto"] = True
        else:                                       # a span in seconds, not the rule
            out["derivative_auto"] = False
    return out


def _window(text: str):
    """``--derivative-window``: seconds, or ``auto``."""
    return "auto" if text.strip().lower() == "auto" else positive_float(text)


# ------------------------------------------------------------------ calibration of η
def add_calibration_arguments(parser) -> None:
    """Options of η (eqs. 1-2): the rule (:func:`add_eta_rule_arguments`) and which
    healthy data it is computed on; an option left out takes the
    pwmp.models.core.records.CalibrationConfig default (stored in the model)."""
    from pwmp.models.core.records import CalibrationConfig
    from pwmp.models.fit.fitting import NOISE_ROWS, FitConfig

    d = CalibrationConfig()
    c = parser.add_argument_group(
        "calibration of η (eqs. 1-2)",
        "η is calibrated on healthy residuals the polynomials were not fitted on; an "
        "option left out takes the pwmp.models.core.records.CalibrationConfig default; "
        "the false-alarm rate it gives on those residuals is printed beside the request")
    add_eta_rule_arguments(c)
    c.add_argument("--folds", type=_non_negative_int, metavar="K",
                   help="cross-fitting: K models fitted on K-1 folds of the trajectories "
                   "give every trajectory's out-of-fold residual for η; 0 or 1: one "
                   f"held-out share, --calibration-holdout (default {d.folds})")
    c.add_argument("--calibration-holdout", type=interval(0.0, 1.0, "[)"), metavar="F",
                   help="without cross-fitting: share of the trajectories (every "
                   "1/F-th) held out of the fit for η; 0: η on the training rows "
                   "(default pwmp.models.fit.fitting.FitConfig.calibration_holdout)")
    c.add_argument("--noise-rows", choices=NOISE_ROWS,
                   help="rows the noise scale σ(x) is learned on: fit (the polynomial-fit "
                   "rows; η on every held-out row) or calibration (the first half of the "
                   "held-out trajectories; η on the other half) (default "
                   f"{FitConfig.noise_rows})")


def _calibration_given(args) -> dict:
    """FitConfig fields of the calibration options given (the others keep defaults)."""
    cal = eta_rule_given(args)
    if getattr(args, "folds", None) is not None:
        cal["folds"] = args.folds
    out = {"calibration": cal} if cal else {}
    for k in ("calibration_holdout", "noise_rows"):
        if getattr(args, k, None) is not None:
            out[k] = getattr(args, k)
    return out


def _first_trajectories(rec, k: int):
    from pwmp.models.core.errors import PwmpError

    ids = rec.trajectory_ids()
    if k > ids.size:
        raise PwmpError(f"--train-trajectories {k}: {rec.source} has only "
                        f"{ids.size} trajectories")
    return rec.select_trajectories(ids[:k])


def format_summary(model) -> str:
    """Per-axis table: axis, final th, n_m, #coeffs, share of training rows explained,
    fit seconds; a warning per axis that got no polynomial (with the best M95 its
    rejected fits reached) or explains less of its training rows than the coverage
    target (:mod:`pwmp.models.fit.coverage`); a note per axis whose th the coverage
    rule raised or whose polynomials were consolidated; where the trajectories went."""
    from pwmp.models.core.records import fitted_th
    from pwmp.models.fit.coverage import coverage_warning

    head = (f"{'axis':>4} {'th':>5} {'n_m':>7} {'#coeffs':>8} {'expl %':>7} "
            f"{'fit s':>8}")
    lines = [head, "-" * len(head)]
    warnings, notes = [], []
    nan = float("nan")
    for a in model.axes:
        secs = nan if a.fit.fit_seconds is None else float(a.fit.fit_seconds)
        th = fitted_th(model, a.axis)
        share = a.fit.explained_share
        if a.fit.n_models_fitted not in (None, a.n_models):
            notes.append(f"note: axis {a.axis}: {a.fit.n_models_fitted} polynomials "
                         f"consolidated to {a.n_models} (pwmp.models.fit.consolidate)")
        lines.append(f"{a.axis:>4} {nan if th is None else th:>5.3g} {a.n_models:>7} "
                     f"{a.n_coeffs:>8} {nan if share is None else 100 * share:>7.1f} "
                     f"{secs:>8.2f}")
        if a.fit.th_steps:
            notes.append(f"note: axis {a.axis}: th raised to cover its training rows: "
                         + ", ".join(f"th {t:g} explains "
                                     + ("?" if s is None else f"{100 * s:.1f} %")
                                     for t, s in a.fit.th_steps)
                         + f"; kept th {th:g}")
        if a.n_models == 0:
            best = a.fit.best_rejected_m95
            best = float("inf") if best is None else best
            warnings.append(f"warning: axis {a.axis} has no polynomial: no fit reached "
                            f"M95 <= th {th:g} (best rejected M95 {best:.3g}); "
                            "it will not be monitored (no residual, no η): give this "
                            "axis a larger th")
        else:
            line = coverage_warning(a.axis, a.fit, th)
            if line:
                warnings.append(f"WARNING: {line}")
    meta, dt = model.metadata, model.features.dt
    tr, cal = meta.get("training"), meta.get("calibration_data")
    lines += notes
    lines.append(f"features: {model.features.describe()}")
    if tr:
        lines.append(f"trajectories: {tr['n_trajectories']} to the polynomial fit "
                     f"({tr['n_samples'] * dt:.0f} s), "
                     + (f"{cal['n_trajectories']}" if cal else "0") + " to η; η "
                     "calibrated on "
                     + (f"{cal['n_trajectories']} held-out trajectories "
                        f"({cal['n_samples'] * dt:.0f} s)" if cal
                        else "the same rows (no held-out trajectories)"))
    if "warmup" in meta:   # tracked, or why not: the line pwmp info prints
        lines.append(f"warm-up: {describe_warmup(meta['warmup'])}")
    if "tools_asked" in meta.get("payload_fit", {}):
        lines.append(f"tools: {describe_tools(meta['payload_fit'])}")
    warnings += [f"warning: {w}" for w in meta.get("data_warnings", [])]
    return "\n".join(lines + warnings)


def _auto_fit(args, rec, cfg):
    """``--auto``: :func:`pwmp.models.fit.autotune.autotune` over the requested grid."""
    from pwmp.models.core.errors import PwmpError
    from pwmp.models.fit.autotune import AutoConfig, autotune

    grid = {}
    if args.auto_th is not None:
        grid["th"] = args.auto_th
    if args.auto_degree is not None:
        grid["degree"] = args.auto_degree
    if getattr(args, "auto_max_fa", None) is not None:
        grid["max_fa_per_hour"] = args.auto_max_fa
    if getattr(args, "auto_directions", None) is not None:
        grid["directions"] = tuple(args.auto_directions)
    continuous = cfg.payload_range
    if continuous and cfg.payload_tools > 1:
        raise PwmpError("--auto compares the payload directions, and tools take one "
                        "direction: drop --auto or --payload-tools")
    if continuous and (args.auto_th is not None or args.auto_degree is not None):
        print("pwmp fit: --auto-th/--auto-degree ignored: th and degree do not shape a "
              "continuous payload range's fit (--auto-directions does)", file=sys.stderr)
    elif not continuous and getattr(args, "auto_directions", None) is not None:
        raise PwmpError("--auto-directions applies to the continuous payload range (a "
                        "URDF) only")
    if continuous and getattr(args, "payload_directions", None) is not None:
        print("pwmp fit: --auto compares the payload directions (--auto-directions); "
              "--payload-directions ignored", file=sys.stderr)
    if not continuous and (args.th is not None or args.degree is not None):
        print("pwmp fit: --auto chooses th and degree; --th/--degree ignored",
              file=sys.stderr)
    return autotune(rec, cfg, AutoConfig(**grid))


def run(args) -> int:
    from pwmp.models.core.calibration import calibrate_model
    from pwmp.models.core.errors import PwmpError
    from pwmp.models.fit.adequacy import InsufficientDataWarning
    from pwmp.models.fit.fitting import ProgressPrinter, fit_model
    from pwmp.models.io.load import joint_names

    out = Path(args.output)
    if not out.parent.is_dir():  # fail before a long fit, not after
        raise PwmpError(f"cannot write {out}: directory {out.parent} does not exist")
    cfg = _config(args)
    print(f"pwmp fit: reading {args.data} ...", file=sys.stderr)
    rec = load_data(args)
    if args.train_trajectories is not None:
        rec = _first_trajectories(rec, args.train_trajectories)
    axes = cfg.axes or list(range(1, rec.n_axes + 1))
    print(f"pwmp fit: {rec.n_samples} rows, {rec.trajectory_ids().size} trajectories, "
          f"{rec.n_axes} axes; fitting axes {','.join(map(str, axes))} (th "
          f"{cfg.th}, {_library_text(cfg)}, {cfg.solver}, {_mode_text(cfg)}) "
          "and calibrating η", file=sys.stderr)
    t0 = time.perf_counter()
    with warnings.catch_warnings():  # said once, in the summary below
        warnings.simplefilter("ignore", InsufficientDataWarning)
        if getattr(args, "auto", False):
            model = _auto_fit(args, rec, cfg)
        else:
            model = fit_model(rec, cfg, progress=ProgressPrinter(axes),
                              calibrate=calibrate_model)
    names = joint_names(args.data, topic=getattr(args, "topic", None),
                        joints=getattr(args, "joints", None))
    if names is not None:  # a ROS 2 agent maps JointState names to axes with these
        model.metadata["joint_names"] = list(names)
    save_and_print(model, out, t0, format_summary(model))
    return 0
