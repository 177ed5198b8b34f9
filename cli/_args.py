"""argparse validators shared by the verbs (ros2cli ``api`` style)."""

from __future__ import annotations

import argparse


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


def add_alarm_arguments(parser) -> None:
    """Alarm timing options shared by ``pwmp detect`` and ``pwmp plot``."""
    parser.add_argument("--on-delay", type=float, default=0.0,
                        help="seconds M/η must stay ≥ 1 before an alarm (default 0)")
    parser.add_argument("--off-delay", type=float, default=0.0,
                        help="seconds below the clear ratio before clearing (default 0)")
    parser.add_argument("--clear-ratio", type=float, default=0.8,
                        help="M/η below which an active alarm clears (deadband)")
