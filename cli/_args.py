"""argparse validators shared by the verbs (ros2cli ``api`` style)."""

from __future__ import annotations

import argparse
import math

from pwmp.models.core.alarms import AlarmParams
from pwmp.models.io.timeline import DT_TOLERANCE, GAP_STEPS


class DefaultsFormatter(argparse.ArgumentDefaultsHelpFormatter):
    """``--help`` shows every option's default: appended as ``(default: X)``, or
    ``(default: none)`` for an unset one, unless the help text already says it; flags
    (options without a value: off unless given) and positionals are left as they are."""

    def _get_help_string(self, action):
        text = action.help or ""
        default = action.default
        if "default" in text or action.nargs == 0 or not action.option_strings \
                or default is argparse.SUPPRESS:
            return text
        if default is None:
            shown = "none"
        elif isinstance(default, (list, tuple)):
            shown = ",".join(str(v) for v in default)
        else:
            shown = str(default)
        return f"{text} (default: {shown.replace('%', '%%')})"


def _checked(text: str, convert, ok, what: str):
    """``convert(text)`` when ``ok`` holds for it; else one argparse line naming ``what``."""
    try:
        value = convert(text)
    except (TypeError, ValueError):
        value = None
    if value is None or not ok(value):
        raise argparse.ArgumentTypeError(f"{text!r} is not {what}")
    return value


def positive_int(text: str) -> int:
    return _checked(text, int, lambda v: v > 0, "a positive integer")


def positive_float(text: str) -> float:
    return _checked(text, float, lambda v: 0 < v < math.inf, "a positive finite number")


def non_negative_float(text: str) -> float:
    return _checked(text, float, lambda v: 0 <= v < math.inf, "a non-negative number")


def interval(lo: float, hi: float, brackets: str = "[]"):
    """An argparse type: a number in the interval from ``lo`` to ``hi``, each end
    closed (``[``, ``]``) or open (``(``, ``)``) as ``brackets`` says."""
    shown = f"{brackets[0]}{lo:g}, {hi:g}{brackets[1]}"

    def parse(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r} is not a number in {shown}") \
                from None
        low = value >= lo if brackets[0] == "[" else value > lo
        high = value <= hi if brackets[1] == "]" else value < hi
        if not (low and high):
            raise argparse.ArgumentTypeError(f"{text!r} is not in {shown}")
        return value

    parse.__name__ = f"number in {shown}"
    return parse


def axes_list(text: str) -> list[int]:
    """``"1,2,4"`` -> ``[1, 2, 4]`` (1-based axis numbers)."""
    try:
        axes = [int(a) for a in text.split(",") if a.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a comma-separated axis list")
    if not axes or any(a <= 0 for a in axes):
        raise argparse.ArgumentTypeError(f"{text!r}: axes are numbered from 1")
    if len(set(axes)) != len(axes):
        raise argparse.ArgumentTypeError(f"{text!r} names an axis twice")
    return axes


#: Alarm timing of ``pwmp detect``, ``pwmp plot`` and the agent (AlarmParams): one alarm interval per fault
#: episode, chosen by ``benchmarks/alarm_timing_benchmark.py`` and
#: ``benchmarks/alarm_timing_zoo.py`` (docs/alarm_timing.md,
#: which quotes these values; tests/test_alarm_defaults.py compares them).
ALARM_DEFAULTS = AlarmParams()


def add_alarm_arguments(parser) -> None:
    """Alarm timing options shared by ``pwmp detect`` and ``pwmp plot``
    (defaults :data:`ALARM_DEFAULTS`)."""
    d = ALARM_DEFAULTS
    parser.add_argument("--on-delay", type=float, default=d.on_delay,
                        help="seconds M/η must stay ≥ 1 before an alarm "
                        f"(default {d.on_delay:g})")
    parser.add_argument("--off-delay", type=float, default=d.off_delay,
                        help="seconds below the clear ratio before clearing "
                        f"(default {d.off_delay:g})")
    parser.add_argument("--clear-ratio", type=float, default=d.clear_ratio,
                        help="M/η below which an active alarm clears (deadband; "
                        f"default {d.clear_ratio:g})")
    parser.add_argument("--domain-delay", type=float, default=d.domain_delay,
                        help="seconds an axis must stay out of (back in) its training "
                        f"domain before it is not monitored (monitored again; default "
                        f"{d.domain_delay:g})")


def alarm_params(args) -> AlarmParams:
    """The :class:`AlarmParams` of :func:`add_alarm_arguments`' options; a bad value is
    one :class:`~pwmp.models.core.errors.PwmpError` line."""
    return AlarmParams(on_delay=args.on_delay, off_delay=args.off_delay,
                       clear_ratio=args.clear_ratio, domain_delay=args.domain_delay)


def joint_names(text: str) -> list[str]:
    """``"shoulder,elbow,wrist"`` -> the joint names in axis order."""
    names = [n.strip() for n in text.split(",")]
    if not names or not all(names) or len(set(names)) != len(names):
        raise argparse.ArgumentTypeError(f"{text!r} is not a comma-separated list of "
                                         "distinct joint names")
    return names


def add_recording_arguments(parser) -> None:
    """Options of a verb that reads a recording: which topic of a rosbag2 folder or
    MCAP, which joints in which order, a column map for vendor logs, resampling."""
    g = parser.add_argument_group("recording input (rosbag2, MCAP, vendor logs)")
    g.add_argument("--topic", default=None,
                   help="JointState topic of a rosbag2 folder / .mcap / .db3 "
                        "(default /joint_states)")
    g.add_argument("--joints", type=joint_names, default=None, metavar="A,B,…",
                   help="joint names in axis order (default: the first message's "
                        "order; needed for named vendor columns)")
    g.add_argument("--map", dest="column_map", default=None, metavar="SPEC",
                   help="vendor CSV/parquet column map, e.g. 't=time:scale=1e-3,"
                        "q=q_*,tau=current_*:gains=10.0,10.7' or a .toml file "
                        "(docs/connecting.md)")
    g.add_argument("--resample", action="store_true",
                   help="interpolate irregular stamps linearly onto a uniform grid "
                        "of the median step instead of refusing them (without it, "
                        f"every step must be within {100 * DT_TOLERANCE:g} %% of the median "
                        f"step; in a foreign log a step over {GAP_STEPS:g} median "
                        "steps starts a new trajectory; docs/connecting.md)")


def load_data(args, n_axes: int | None = None, path=None, dt: float | None = None):
    """The recording ``args.data`` (or ``path``) names, through
    :func:`pwmp.models.io.load.load_any` with the options of
    :func:`add_recording_arguments` (absent ones take their defaults). ``dt``: the
    sample period of the model the verb applies (``--resample`` then interpolates onto
    that step); a recording sampled at another rate is refused in one line, since the
    model's derivative stencil and windows count samples of ``dt``."""
    from pwmp.models.core.errors import PwmpError, RecordingError
    from pwmp.models.core.recording import sample_period_mismatch
    from pwmp.models.io.load import load_any

    resample = getattr(args, "resample", False)
    rec = load_any(args.data if path is None else path,
                   topic=getattr(args, "topic", None),
                   joints=getattr(args, "joints", None),
                   column_map=getattr(args, "column_map", None), n_axes=n_axes,
                   resample=dt if (resample and dt is not None) else resample)
    if dt is not None:
        try:
            why = sample_period_mismatch(rec, dt, DT_TOLERANCE)
        except RecordingError:   # no step at all: the features say so, naming the stencil
            return rec
        if why:
            raise PwmpError(f"{rec.source}: {why}")
    return rec
