"""The alarm-timing rule: a setting qualifies against its baseline, and the joint
choice needs the built-in SCARA and every zoo robot and model."""

from __future__ import annotations

import math
import sys
from pathlib import Path

BENCH = Path(__file__).resolve().parents[1] / "benchmarks"
sys.path.insert(0, str(BENCH))

import alarm_timing_benchmark as atb  # noqa: E402
import alarm_timing_zoo as atz  # noqa: E402


def row(off, clear=0.8, det=1.0, delay=0.2, one=1.0, fa=0, robot=None, model=None,
        overrun=1.0):
    r = {"on_delay": 0.0, "off_delay": off, "clear_ratio": clear, "detection_rate": det,
         "median_delay": delay, "one_onset": one, "fa_onsets": fa,
         "overrun_median": overrun}
    if robot:
        r.update(robot=robot, model=model)
    return r


def test_qualifies_on_each_criterion():
    base = row(0, one=0.4)
    assert atb.qualifies(row(3), base)
    assert not atb.qualifies(row(3, one=0.9), base)               # chatters
    assert not atb.qualifies(row(3, det=0.9), base)               # loses detections
    assert not atb.qualifies(row(3, delay=0.2 + 2 * atb.DELAY_SLACK), base)
    assert not atb.qualifies(row(3, fa=1), base)                  # more false alarms
    nothing = row(0, det=0.0, delay=math.nan, one=math.nan)
    assert atb.qualifies(row(3, det=0.0, delay=math.nan, one=math.nan), nothing)


def test_joint_choice_needs_every_zoo_group():
    builtin = [row(0, one=0.4), row(1, one=0.96, overrun=2.0), row(3, overrun=4.0)]
    zoo = [row(0, robot="r", model="fitted", one=0.5),
           row(1, robot="r", model="fitted", det=0.9),           # loses on the zoo
           row(3, robot="r", model="fitted"),
           row(0, robot="r", model="oracle"), row(1, robot="r", model="oracle"),
           row(3, robot="r", model="oracle")]
    assert atb.choose(builtin, builtin[0])["off_delay"] == 1      # built-in alone
    assert atz.joint_choice(builtin, zoo)["off_delay"] == 3
    assert atz.joint_choice(builtin, [r for r in zoo if r["off_delay"] != 3]) is None
