"""OPC UA Alarms & Conditions server of the agent's alarms (asyncua).

:class:`OpcUaBridge` presents every robot of an :class:`~.source.AgentSource` in the
address space of :mod:`.opcua_space` and keeps one AlarmConditionType instance per axis
in step with the agent (:func:`.conditions.part9_state`). Every change is a condition
event from the Server object with a fresh, unique EventId; retained conditions are
what ConditionRefresh (asyncua's, ``bind_condition_methods``) replays to a late client.

Methods (Acknowledge with a comment, Reset, the shelving ones, Enable, Disable,
AddComment) and their refusals: :mod:`.opcua_methods`. A disabled condition reports
no event between its Disable and its Enable (Part 9 §5.5.4).
"""

from __future__ import annotations

import asyncio
import logging
import time
from datetime import datetime, timezone

from asyncua import Server, ua
from asyncua.common import event_objects

from pwmp.agent.bridges import opcua_space as space
from pwmp.agent.bridges.conditions import EventIds, Part9State, Shelving, part9_state
from pwmp.agent.bridges.opcua_methods import TYPE_METHODS, ConditionMethods, status
from pwmp.agent.bridges.opcua_security import configure

log = logging.getLogger("pwmp.bridges.opcua")

SHELVED_STATE_IDS = {"Unshelved": ua.ObjectIds.ShelvedStateMachineType_Unshelved,
                     "TimedShelved": ua.ObjectIds.ShelvedStateMachineType_TimedShelved,
                     "OneShotShelved": ua.ObjectIds.ShelvedStateMachineType_OneShotShelved}
LT, BOOL, VT = ua.VariantType.LocalizedText, ua.VariantType.Boolean, ua.VariantType


class OpcUaBridge(ConditionMethods):
    """The OPC UA server of ``source``'s robots (see the module docstring).

    Parameters
    ----------
    source : AgentSource
        The shared zenoh side; :meth:`start` registers the listener, so start the
        source after the bridge.
    settings : pwmp.agent.bridges.config.OpcUaSettings
    users : PasswordUserManager
    clock : callable
        Monotonic seconds (shelving timers).
    nonce : int or None
        Distinguishes this run's EventIds (default: the start time in ns).
    """

    def __init__(self, source, settings, users, clock=time.monotonic, nonce=None):
        self.source, self.settings, self.users, self.clock = source, settings, users, clock
        self.event_ids = EventIds(time.time_ns() if nonce is None else nonce)
        self.server: Server | None = None
        self.counters = source.counters
        self._robots: dict[str, space.RobotNodes] = {}
        self._conditions: dict = {}           # condition / ShelvingState NodeId -> nodes
        self._views: dict = {}
        self._shelving: dict = {}
        self._last: dict[tuple[str, int], Part9State] = {}
        self._comment: dict = {}
        self._disabled: set[tuple[str, int]] = set()   # Disable()d conditions
        self._changes: asyncio.Queue | None = None
        self._task: asyncio.Task | None = None
        self._loop = None

    # ------------------------------------------------------------------ lifecycle
    async def start(self) -> OpcUaBridge:
        s = self.settings
        server = self.server = Server()
        server.iserver.bind_condition_methods = True      # ConditionRefresh(2)
        await server.init()
        server.set_endpoint(s.endpoint)
        server.set_server_name(s.name)
        await server.set_application_uri(s.application_uri)
        await configure(server, policies=s.policies, certificate=s.certificate,
                        private_key=s.private_key, trust=s.trust, users=self.users)
        self.idx = await server.register_namespace(space.NS_URI)
        self.root = await space.add_root(server, self.idx)
        self._methods = self.method_callbacks()
        for name, node_id in TYPE_METHODS.items():
            server.link_method(server.get_node(ua.NodeId(node_id)), self._methods[name])
        for robot in self.source.robots:
            await self._robot_nodes(robot)
        self._loop = asyncio.get_running_loop()
        self._changes = asyncio.Queue()
        self.source.add_listener(self._on_change)
        await server.start()
        self._task = asyncio.create_task(self._consume())
        log.info("OPC UA server on %s (%s)", s.endpoint, ", ".join(s.policies))
        return self

    async def stop(self) -> None:
        if self._task is not None:
            self._task.cancel()
            await asyncio.gather(self._task, return_exceptions=True)
        if self.server is not None:
            await self.server.stop()

    async def settled(self) -> None:
        """Wait until every change handed over so far is in the address space."""
        await self._changes.join()

    # ------------------------------------------------------------------ bus -> space
    def _on_change(self, change) -> None:          # the source's worker thread
        self._loop.call_soon_threadsafe(self._changes.put_nowait, change)

    async def _consume(self) -> None:
        while True:
            change = await self._changes.get()
            try:
                await self._apply(change)
            except Exception:                          # a bug must not end the server
                self.counters.incr("errors.opcua")
                log.exception("applying %s %s failed", change.robot, change.what)
            finally:
                self._changes.task_done()

    async def _robot_nodes(self, robot: str) -> space.RobotNodes:
        if robot not in self._robots:
            self._robots[robot] = await space.add_robot(self.idx, self.root, robot)
        return self._robots[robot]

    async def _ensure_axes(self, robot: str, n: int) -> None:
        nodes = self._robots[robot]
        for axis in range(len(nodes.axes) + 1, n + 1):
            ax = await space.add_axis(self.server, self.idx, nodes, robot, axis,
                                      self.settings.max_time_shelved * 1000.0,
                                      self._methods)
            nodes.axes[axis] = ax
            for node in (ax.condition.node, ax.condition.shelving):
                self._conditions[node.nodeid] = ax.condition
            self._shelving[(robot, axis)] = Shelving(max_time=self.settings.max_time_shelved)

    async def _apply(self, change) -> None:
        robot, view = change.robot, change.view
        self._views[robot] = view
        nodes = await self._robot_nodes(robot)
        await self._ensure_axes(robot, max([view.n_axes or 0, *view.axes]))
        good = view.alive is True
        code = status("Good") if good else status(
            "BadNoCommunication" if view.alive is False else "BadWaitingForInitialData")
        await nodes.alive.write_value(ua.DataValue(ua.Variant(bool(view.alive), BOOL)))
        await nodes.localised.write_value(ua.DataValue(
            ua.Variant(view.faulty_axis or 0, VT.Int32), StatusCode=code))
        await nodes.model_id.write_value(ua.DataValue(
            ua.Variant(view.model_id or "", VT.String), StatusCode=code))
        axes = set(change.axes)
        if change.what in ("alive", "status", "residuals"):
            for axis, ax in nodes.axes.items():
        #       M/eta/ratio carry the agent's liveness as their status
                v = view.axis(axis)
                for node, value in ((ax.M, v.M), (ax.Eta, v.eta), (ax.Ratio, v.ratio)):
                    await node.write_value(ua.DataValue(
                        ua.Variant(float("nan") if value is None else value, VT.Double),
                        StatusCode=code))
        if change.what in ("alive", "status"):
            axes = set(nodes.axes)
        if change.what in ("alive", "status", "alarm", "localisation"):
            for axis in sorted(axes | set(nodes.axes)):
                await self._condition_changed(robot, axis, force=axis in axes)

    async def _condition_changed(self, robot: str, axis: int, force: bool,
                                 announce: bool = False) -> None:
        """Trigger the condition event of ``axis`` if its Part 9 state changed (or
        ``force``: a transition of the agent, e.g. severity). A disabled condition
        triggers none, but for the one ``announce``-d by Disable."""
        key = (robot, axis)
        view = self._views[robot]
        prev = self._last.get(key)
        if prev is not None and prev.active and not view.axis(axis).active:
            self._shelving[key] = self._shelving[key].on_inactive()
        disabled = key in self._disabled
        if disabled and not announce:
            return
        state = part9_state(view, axis, self._shelving[key], enabled=not disabled)
        if state == prev and not force:
            return
        await self._trigger(robot, axis, state, activated=state.active and not (
            prev is not None and prev.active))

    async def _trigger(self, robot: str, axis: int, state: Part9State,
                       activated: bool) -> None:
        key = (robot, axis)
        cond = self._robots[robot].axes[axis].condition
        self._last[key] = state
        shelving = self._shelving[key]
        comment, user = self._comment.get(key, ("", ""))
        now = datetime.now(timezone.utc)
        event_id = self.event_ids.issue(robot, axis, activated)
        values = {
            "EventId": (event_id, VT.ByteString), "Time": (now, VT.DateTime),
            "ReceiveTime": (now, VT.DateTime), "Severity": (state.severity, VT.UInt16),
            "LastSeverity": (state.severity, VT.UInt16),
            "Message": (ua.LocalizedText(state.message), LT),
            "Retain": (state.retain, BOOL),
            "Quality": (status(state.quality), VT.StatusCode),
            "ActiveState": (ua.LocalizedText("Active" if state.active else "Inactive"), LT),
            "ActiveState/Id": (state.active, BOOL),
            "AckedState": (ua.LocalizedText("Acknowledged" if state.acked
                                            else "Unacknowledged"), LT),
            "AckedState/Id": (state.acked, BOOL),
            "LatchedState": (ua.LocalizedText("Latched" if state.latched
                                              else "Unlatched"), LT),
            "LatchedState/Id": (state.latched, BOOL),
            "EnabledState": (ua.LocalizedText("Enabled" if state.enabled
                                              else "Disabled"), LT),
            "EnabledState/Id": (state.enabled, BOOL),
            "SuppressedOrShelved": (shelving.shelved, BOOL),
            "ShelvingState/CurrentState": (ua.LocalizedText(state.shelved_state), LT),
            "ShelvingState/CurrentState/Id": (
                ua.NodeId(SHELVED_STATE_IDS[state.shelved_state]), VT.NodeId),
            "ShelvingState/UnshelveTime": (shelving.unshelve_time_ms(self.clock()),
                                           VT.Double),
            "Comment": (ua.LocalizedText(comment), LT),
            "ClientUserId": (user, VT.String),
        }
        for path, (value, vt) in values.items():
            node = cond.fields.get(path)
            if node is not None:
                await node.write_value(ua.Variant(value, vt))
        ev = event_objects.AlarmCondition()
        ev.emitting_node = ua.NodeId(ua.ObjectIds.Server)
        ev.add_property("NodeId", cond.node.nodeid, VT.NodeId)   # the ConditionId
        for path in ("ShelvingState/CurrentState", "ShelvingState/CurrentState/Id",
                     "ShelvingState/UnshelveTime"):
            ev.add_property(path, None, values[path][1])
        for path, (value, vt) in values.items():
            ev.add_property(path, value, vt)
        static = {"SourceNode": (cond.source.nodeid, VT.NodeId),
                  "SourceName": (f"{robot}/axis{axis}", VT.String),
                  "ConditionName": (f"{robot} axis {axis}", VT.String),
                  "ConditionClassId": (ua.NodeId(ua.ObjectIds.ProcessConditionClassType),
                                       VT.NodeId),
                  "ConditionClassName": (ua.LocalizedText("ProcessConditionClass"), LT),
                  "InputNode": (self._robots[robot].axes[axis].Ratio.nodeid, VT.NodeId),
                  "MaxTimeShelved": (shelving.max_time * 1000.0, VT.Double)}
        for path, (value, vt) in static.items():
            ev.add_property(path, value, vt)
        self.counters.incr("opcua.events")
        await self.server.iserver.subscription_service.trigger_event(ev)

async def serve(bridge: OpcUaBridge, session, stop: asyncio.Event, ready=None) -> None:
    """Run ``bridge`` on ``session`` until ``stop`` is set (the CLI and the tests):
    the server first, then the source, so no change is missed."""
    await bridge.start()
    bridge.source.start(session)
    try:
        if ready is not None:
            ready()
        await stop.wait()
    finally:
        bridge.source.stop()
        await bridge.stop()
