"""The zoo protocol: DEVELOPMENT and HELD_OUT robot lists (written before any tuning).

Defaults may be tuned on the DEVELOPMENT robots only; the HELD_OUT robots are run for
reporting, never for choosing. Each entry is (zoo robot name, motion style or comma
list, None = the robot's own). Recording seeds are fixed by the benchmark per role
(fit, calibration inside the fit, healthy test, fault episodes, false alarms), so a
robot's data are reproducible. The real case is the Schunk LWA 4P recording in
``../shared/data/schunk_lwa4p.csv.gz`` (read in place when present, never copied).
Written 2026-12-17, before the first zoo run.
"""

DEVELOPMENT: tuple[tuple[str, str | None], ...] = (
    ("scara-1", None),
    ("scara-2", None),
    ("ur5-1", "pick-place"),
    ("panda-1", "mixed"),
    ("ur3-2", "excitation"),
)

HELD_OUT: tuple[tuple[str, str | None], ...] = (
    ("scara-101", None),
    ("scara-102", None),
    ("ur10-101", "pick-place"),
    ("xarm7-101", "pick-place,ptp"),
    ("panda-102", "mixed"),
    ("ur5-103", "ptp"),
)

#: Recording seeds per role (never the same set twice).
SEEDS = {"fit": 11, "test": 12, "episodes": 13, "false_alarms": 14}
