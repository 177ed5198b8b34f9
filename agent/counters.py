"""The agent's counters: thread-safe ones written by zenoh callbacks, typed ones owned
by the worker.

:class:`Counters` is shared by the callbacks (writers) and the status reply (reader);
the input names are declared here (:data:`IN_COUNTER`).
:class:`RobotCounters` and :class:`ReloadCounters` are written by the worker thread
alone and read by the status reply (:mod:`pwmp.agent.status`).
"""

from __future__ import annotations

import threading
from collections import Counter
from dataclasses import dataclass, field

import numpy as np

AXIS_BASE = 1
"""Axes are numbered from 1 on the bus, as in :mod:`pwmp.models.core.detector`."""

INPUTS = {"joint_states": "state", "joint_torques": "torque", "joint_samples": "sample"}
"""Input key suffix -> message kind (:class:`pwmp.agent.ingest.RobotInput`)."""
IN_COUNTER = {suffix: f"in_{kind}" for suffix, kind in INPUTS.items()}
"""Input key suffix -> the :class:`Counters` name of its received messages."""

COMMANDS = {"ack": "ack", "reset": "reset_alarm"}
"""Operator queryables ``agent/<command>`` -> the pipeline method they call
(:class:`pwmp.models.core.pipeline.AlarmCommands`)."""

RELOAD_REASONS = ("unreadable", "incompatible", "invalid", "error")
"""Why a reloaded model was refused: ``unreadable`` (ModelFileError: corrupted,
truncated, other schema), ``incompatible`` (other axis count), ``invalid`` (another
PwmpError, e.g. no η calibration), ``error`` (anything else the factory raised)."""


class Counters:
    """A lock-guarded ``Counter``; callbacks only ever call :meth:`incr`."""

    def __init__(self):
        self._lock = threading.Lock()
        self._c: Counter[str] = Counter()

    def incr(self, key: str, n: int = 1) -> None:
        with self._lock:
            self._c[key] += n

    def get(self, key: str) -> int:
        with self._lock:
            return self._c[key]

    def snapshot(self) -> dict[str, int]:
        with self._lock:
            return dict(self._c)


@dataclass
class ReloadCounters:
    """Model reloads of one robot (``status.model``)."""

    reloads: int = 0
    rejected: dict[str, int] = field(default_factory=lambda: dict.fromkeys(
        RELOAD_REASONS, 0))
    last_error: str | None = None


@dataclass
class RobotCounters:
    """What the worker counts for one robot (``status.samples``, ``lag_s``,
    ``commands``, ``model``, ``state_file.restored_axes`` and ``restored_warmup``)."""

    n_axes: int
    processed: int = 0
    pipeline_errors: int = 0
    link_resets: int = 0
    lag_last: float = 0.0
    lag_max: float = 0.0
    out_of_domain: np.ndarray = None    # (n_axes,) int64, set in __post_init__
    commands: dict[str, int] = field(default_factory=lambda: dict.fromkeys(COMMANDS, 0))
    commands_rejected: int = 0
    reload: ReloadCounters = field(default_factory=ReloadCounters)
    restored_axes: int = 0
    restored_warmup: bool = False

    def __post_init__(self):
        if self.out_of_domain is None:
            self.out_of_domain = np.zeros(self.n_axes, dtype=np.int64)
