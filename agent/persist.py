"""Alarm states kept across restarts: load and restore at start, save after
transitions (the file format and its atomic write: :mod:`pwmp.agent.state`).

A model that tracks the drives' warm-up also keeps its estimate ŝ: saved with the first
step of new rows once :data:`WARMUP_SAVE_PERIOD_S` s have passed since the last (about
every 30 s while rows arrive, never while idle), and resumed at start when the model's
tracker is the same, forgotten over the time the agent was down
(:meth:`pwmp.models.core.warmup.WarmupTracker.resume`); without it a restart forgets a
warm shift's friction and the first rows are corrected as if the drives were cold.

:class:`StatePersister` is shared by the worker thread (:meth:`StatePersister.offer`,
after a step that changed an alarm state: the latest document wins) and its own
thread (:meth:`StatePersister.run`), which writes; a save never blocks the worker.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from pathlib import Path

from pwmp.agent import state as state_file
from pwmp.agent.worker import (AgentWorker, RobotSlot, resume_warmup, warmup_estimate,
                               warmup_snapshot)
from pwmp.models.core.errors import PwmpError

log = logging.getLogger("pwmp.agent")

#: s between two saves of a warm-up estimate (τ_w is minutes: a restart loses < 30 s)
WARMUP_SAVE_PERIOD_S = 30.0


def robot_key(robot: RobotSlot) -> str:
    """``<prefix>/<name>``: a robot's entry in the state file."""
    return f"{robot.cfg.prefix}/{robot.cfg.name}"


def state_doc(worker: AgentWorker) -> dict:
    """Every robot's model id, per-axis states and warm-up estimate, as saved."""
    doc = {}
    for r in worker.robots:
        entry = {"model_id": str(r.pipeline.model_id),
                 "axes": state_file.capture_states(r.pipeline)}
        snap = warmup_snapshot(r.pipeline)
        if snap is not None:
            entry["warmup"] = snap
        doc[robot_key(r)] = entry
    return doc


class StatePersister:
    """Load, restore and save the alarm states of ``path`` (None: no state file, every
    call a no-op).

    Attributes
    ----------
    saves : int
        Documents written.
    errors : list of str
        Why a load, a restore or a save failed (``status.state_file.errors``).
    """

    def __init__(self, path: Path | None, warmup_period: float = WARMUP_SAVE_PERIOD_S,
                 clock=time.monotonic, wall=time.time):
        self.path = path
        self.saves = 0
        self.errors: list[str] = []
        self.warmup_period = float(warmup_period)
        self._clock, self._wall = clock, wall
        self._warm_offered: float | None = None
        self._warm_rows: list[int] | None = None     # n_rows of the last offer
        self._lock = threading.Lock()
        self._doc: dict | None = None
        self._ready = threading.Event()

    def load(self) -> dict:
        """The saved states by robot key (empty without a usable file)."""
        if self.path is None:
            return {}
        try:
            return state_file.load_state(self.path)
        except state_file.StateFileError as exc:
            self.errors.append(exc.reason)
            log.error("%s; starting with fresh alarm states", exc)
            return {}

    def restore(self, robot: RobotSlot, saved: dict) -> None:
        """Put ``robot``'s saved states (if any) into its pipeline; counts
        ``restored_axes``."""
        entry = saved.get(robot_key(robot))
        if entry is None:
            return
        self._restore_warmup(robot, entry)
        try:
            state_file.restore_states(robot.pipeline, entry["axes"], str(self.path))
        except state_file.StateFileError as exc:
            self.errors.append(exc.reason)
            log.error("%s: %s", robot.cfg.name, exc)
            return
        robot.counters.restored_axes = robot.n_axes
        log.info("%s: alarm states restored from %s", robot.cfg.name, self.path)

    def _restore_warmup(self, robot: RobotSlot, entry: dict) -> None:
        """Resume the saved warm-up estimate, if any and if the model's tracker is the
        same (counted in ``restored_warmup``, or why not in ``errors``)."""
        snap = entry.get("warmup")
        if snap is None or warmup_estimate(robot.pipeline) is None:
            return      # nothing saved, or a model that tracks none: nothing to say
        saved_at = entry.get("saved_at")   # finite or None (state.loads_state)
        # unknown: NaN, which forgets everything (the drives may have cooled)
        age = math.nan if saved_at is None else max(self._wall() - saved_at, 0.0)
        try:
            value = resume_warmup(robot.pipeline, snap, age)
        except PwmpError as exc:
            self.errors.append(f"warm-up: {exc}")
            log.warning("%s: warm-up estimate not restored (%s); it starts afresh",
                        robot.cfg.name, exc)
            return
        robot.counters.restored_warmup = True
        log.info("%s: warm-up estimate restored from %s (saved %s, now %.4g)",
                 robot.cfg.name, self.path, "at an unknown time" if math.isnan(age)
                 else f"{age:.0f} s ago", value)

    def offer(self, worker: AgentWorker, final: bool = False) -> None:
        """After a worker step: queue the current states for saving when one changed,
        or when a warm-up estimate has seen rows since it was last offered, at least
        :attr:`warmup_period` s ago (``final``: at once; the agent's stop) (worker
        thread, or the stopping thread once the worker has ended)."""
        if self.path is None:
            return
        dirty = worker.take_dirty()
        now = self._clock()
        rows = [w.n_rows for w in (warmup_estimate(r.pipeline) for r in worker.robots)
                if w is not None]
        warm_due = bool(rows) and rows != self._warm_rows and (
            final or self._warm_offered is None
            or now - self._warm_offered >= self.warmup_period)
        if not (dirty or warm_due):
            return
        if warm_due:
            self._warm_offered, self._warm_rows = now, rows
        doc = state_doc(worker)
        with self._lock:
            self._doc = doc
        self._ready.set()

    def run(self, stop: threading.Event) -> None:
        """The persister thread: write what was offered until ``stop``."""
        while not stop.is_set():
            if self._ready.wait(0.1):
                self._ready.clear()
                self.flush()

    def wake(self) -> None:
        self._ready.set()

    def flush(self) -> None:
        """Write the document offered last, if any (persister thread, or at stop)."""
        with self._lock:
            doc, self._doc = self._doc, None
            if doc is None:
                return
            try:
                state_file.save_state(self.path, doc)
                self.saves += 1
            except (OSError, ValueError) as exc:
                self.errors.append(f"save: {exc}")
                log.error("cannot save alarm states to %s: %s", self.path, exc)
