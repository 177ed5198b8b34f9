"""Alarm states kept across restarts: load and restore at start, save after
transitions (the file format and its atomic write: :mod:`pwmp.agent.state`).

:class:`StatePersister` is shared by the worker thread (:meth:`StatePersister.offer`,
after a step that changed an alarm state: the latest document wins) and its own
thread (:meth:`StatePersister.run`), which writes; a save never blocks the worker.
"""

from __future__ import annotations

import logging
import threading
from pathlib import Path

from pwmp.agent import state as state_file
from pwmp.agent.worker import AgentWorker, RobotSlot

log = logging.getLogger("pwmp.agent")


def robot_key(robot: RobotSlot) -> str:
    """``<prefix>/<name>``: a robot's entry in the state file."""
    return f"{robot.cfg.prefix}/{robot.cfg.name}"


def state_doc(worker: AgentWorker) -> dict:
    """Every robot's model id and per-axis states, as saved."""
    return {robot_key(r): {"model_id": str(r.pipeline.model_id),
                           "axes": state_file.capture_states(r.pipeline)}
            for r in worker.robots}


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

    def __init__(self, path: Path | None):
        self.path = path
        self.saves = 0
        self.errors: list[str] = []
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
        try:
            state_file.restore_states(robot.pipeline, entry["axes"], str(self.path))
        except state_file.StateFileError as exc:
            self.errors.append(exc.reason)
            log.error("%s: %s", robot.cfg.name, exc)
            return
        robot.counters.restored_axes = robot.n_axes
        log.info("%s: alarm states restored from %s", robot.cfg.name, self.path)

    def offer(self, worker: AgentWorker) -> None:
        """After a worker step: queue the current states for saving when one changed
        (worker thread)."""
        if self.path is None or not worker.take_dirty():
            return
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
