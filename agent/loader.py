"""Hot reload of a robot's model (SIGHUP or the ``agent/reload`` query).

A loader thread (:meth:`Loader.run`) builds the new pipeline with the agent's factory;
the worker thread swaps it in between two batches (:meth:`Loader.apply_swaps`, through
:meth:`pwmp.agent.worker.AgentWorker.swap`), or keeps the old one and counts the reason
(:data:`pwmp.agent.counters.RELOAD_REASONS`) when the new file is unusable, and answers
the query that asked.
"""

from __future__ import annotations

import logging
import queue
import threading
from collections.abc import Callable
from typing import Any

import zenoh

from pwmp.agent import wire
from pwmp.agent.config import AgentConfig, RobotConfig
from pwmp.agent.queries import drop_query
from pwmp.agent.worker import AgentWorker

log = logging.getLogger("pwmp.agent")


class _Incompatible(Exception):
    """A reloaded pipeline that does not fit the robot (other axis count)."""


def _check_joints(robot: RobotConfig, pipeline) -> None:
    """A ROS 2 robot maps JointState names to axes with the joint names it started
    with; a new model fitted on other joints would silently mix them up."""
    names = getattr(getattr(pipeline, "model", None), "joint_names", None)
    if robot.ros2 is not None and names and tuple(names) != tuple(robot.ros2.joints):
        raise _Incompatible(f"the new model's joints {','.join(names)} are not the ones "
                            f"this robot maps ({','.join(robot.ros2.joints)}): restart "
                            "the agent to map them")


def reload_reason(exc: BaseException) -> str:
    """The ``status.model.reload_rejected`` reason of a factory's exception."""
    from pwmp.models.core.errors import ModelFileError, PwmpError

    if isinstance(exc, _Incompatible):
        return "incompatible"
    if isinstance(exc, ModelFileError):
        return "unreadable"
    if isinstance(exc, PwmpError):
        return "invalid"
    return "error"


class Loader:
    """Reload requests (loader thread) and their swaps (worker thread).

    Parameters
    ----------
    factory : callable(RobotConfig, AgentConfig) -> Pipeline
    cfg : AgentConfig
    worker : AgentWorker
    wake : callable()
        Wakes the worker once a new pipeline (or a refusal) is ready.
    """

    def __init__(self, factory: Callable, cfg: AgentConfig, worker: AgentWorker,
                 wake: Callable[[], None]):
        self._factory, self.cfg, self.worker, self._wake = factory, cfg, worker, wake
        self._requests: queue.Queue = queue.Queue(maxsize=64)
        self._swaps: queue.Queue = queue.Queue()
        self._encoding = zenoh.Encoding(wire.FORMATS[cfg.format])

    def request(self, idx: int, query: Any = None) -> bool:
        """Queue a reload of robot ``idx`` (answering ``query`` when given); False
        when too many are queued already."""
        try:
            self._requests.put_nowait((idx, query))
        except queue.Full:
            return False
        return True

    def run(self, stop: threading.Event) -> None:
        """The loader thread: build each requested pipeline until ``stop``."""
        while not stop.is_set():
            try:
                idx, query = self._requests.get(timeout=0.1)
            except queue.Empty:
                continue
            robot = self.worker.robots[idx]
            try:
                pipeline = self._factory(robot.cfg, self.cfg)
                if int(pipeline.n_axes) != robot.n_axes:
                    raise _Incompatible(f"the new model has {pipeline.n_axes} axes, "
                                        f"the robot {robot.n_axes}")
                _check_joints(robot.cfg, pipeline)
                result = (idx, pipeline, None, None, query)
            except Exception as exc:
                if not isinstance(exc, _Incompatible):
                    log.debug("reload of %s failed", robot.cfg.name, exc_info=True)
                result = (idx, None, reload_reason(exc), str(exc), query)
            self._swaps.put(result)
            self._wake()

    def apply_swaps(self) -> None:
        """Swap in (or refuse) what the loader built, and reply (worker thread)."""
        if not self._swaps.queue:     # unlocked peek; the loader wakes us after a put
            return
        while True:
            try:
                idx, pipeline, reason, detail, query = self._swaps.get_nowait()
            except queue.Empty:
                return
            if pipeline is not None:
                reply = self.worker.swap(idx, pipeline)
            else:
                reply = self.worker.refuse_reload(idx, reason, detail)
            if query is not None:
                with query:
                    query.reply(self.worker.robots[idx].cfg.key("agent/reload"),
                                wire.encode(reply, self.cfg.format),
                                encoding=self._encoding)

    def drop_all(self) -> None:
        """Finalise the reload queries never answered (at stop)."""
        while True:
            try:
                item = self._swaps.get_nowait()
            except queue.Empty:
                return
            drop_query(item[-1])
