"""argparse validators shared by the verbs (ros2cli ``api`` style)."""

from __future__ import annotations

import argparse

from pwmp.models.core.alarms import AlarmParams


def positive_int(text: str) -> int:
    value = int(text)
    if value <= 0:
        raise argparse.ArgumentTypeError(f"{text!r} is not a positive integer")
    return value


def positive_float(text: str) -> float:
    value = float(text)
    if not value > 0:
        raise argparse.ArgumentTypeError(f"{text!r} is not a positive number")
    return value


def fraction(text: str) -> float:
    value = float(text)
    if not 0.0 < value < 1.0:
        raise argparse.ArgumentTypeError(f"{text!r} is not in (0, 1)")
    return value


def axes_list(text: str) -> list[int]:
    """``"1,2,4"`` -> ``[1, 2, 4]`` (1-based axis numbers)."""
    try:
        axes = [int(a) for a in text.split(",") if a.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a comma-separated axis list")
    if not axes or any(a <= 0 for a in axes):
        raise argparse.ArgumentTypeError(f"{text!r}: axes are numbered from 1")
    return axes


#: Alarm timing of ``pwmp detect`` and ``pwmp plot``: one alarm interval per fault
#: episode, chosen by ``benchmarks/alarm_timing_benchmark.py`` (docs/alarm_timing.md,
#: which quotes these values; tests/test_alarm_defaults.py compares them).
ALARM_DEFAULTS = AlarmParams(on_delay=0.0, off_delay=3.0, clear_ratio=0.95)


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
