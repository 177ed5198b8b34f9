"""The CLI's number validators (cli/_args.py): every verb's numeric options go through
them, so a bad value is one argparse line naming what was expected."""

from __future__ import annotations

import argparse
import math

import pytest

from pwmp.cli._args import interval, non_negative_float, positive_float, positive_int


@pytest.mark.parametrize("check, text, value", [
    (positive_int, "3", 3), (positive_float, "0.5", 0.5),
    (non_negative_float, "0", 0.0), (non_negative_float, "2.5", 2.5),
])
def test_valid_values_pass(check, text, value):
    assert check(text) == value


@pytest.mark.parametrize("check, text, what", [
    (positive_int, "0", "a positive integer"), (positive_int, "1.5", "a positive integer"),
    (positive_int, "x", "a positive integer"),
    (positive_float, "0", "a positive finite number"),
    (positive_float, "inf", "a positive finite number"),
    (positive_float, "nan", "a positive finite number"),
    (positive_float, "x", "a positive finite number"),
    (non_negative_float, "-1", "a non-negative number"),
    (non_negative_float, "inf", "a non-negative number"),
    (non_negative_float, "x", "a non-negative number"),
])
def test_bad_values_say_what_was_expected(check, text, what):
    with pytest.raises(argparse.ArgumentTypeError, match=f"^'{text}' is not {what}$"):
        check(text)


def test_interval_ends_follow_the_brackets():
    half_open = interval(0.0, 1.0, "[)")
    assert half_open("0") == 0.0
    with pytest.raises(argparse.ArgumentTypeError):
        half_open("1")
    with pytest.raises(argparse.ArgumentTypeError):
        half_open(str(math.nan))


@pytest.mark.parametrize("argv", [["replay", "x.csv", "--speed", "inf"],
                                  ["simulate", "x.csv", "--duration", "inf"]])
def test_verbs_refuse_infinite_times_with_one_error_line(argv, capsys):
    from pwmp.cli import main

    with pytest.raises(SystemExit) as exc:
        main(argv)
    assert exc.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    # argparse's usage, then one error line naming the option and what it expects
    assert err[-1].startswith(f"pwmp {argv[0]}: error: argument {argv[2]}: 'inf' is not")
    assert sum("error" in line for line in err) == 1
