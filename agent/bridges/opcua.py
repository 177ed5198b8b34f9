"""OPC UA Alarms & Conditions server of the agent's alarms (asyncua).

:class:`OpcUaBridge` presents every robot of an :class:`~.source.AgentSource` in the
address space of :mod:`.opcua_space` and keeps one AlarmConditionType instance per axis
in step with the agent (:func:`.conditions.part9_state`). Every change is a condition
event from the Server object with a fresh, unique EventId; retained conditions are
what ConditionRefresh (asyncua's, ``bind_condition_methods``) replays to a late client.

Methods (Part 9), routed to the agent so that its latched state stays the one truth:

- ``Acknowledge(EventId, Comment)`` -> ``agent/ack``; the agent's "acked" event comes
  back on the bus and becomes the condition event carrying the comment and the user;
- ``Reset()`` (AlarmConditionType, Part 9 1.05 latching alarms) -> ``agent/reset``;
- ``ShelvingState.TimedShelve(ShelvingTime)``, ``OneShotShelve()``, ``Unshelve()``:
  the bridge's own state machine (:class:`.conditions.Shelving`); the agent has none.

Refusals are Part 4/9 status codes: BadEventIdUnknown (an EventId not of this
condition's current episode), BadConditionBranchAlreadyAcked, BadConditionAlreadyShelved,
BadConditionNotShelved, BadShelvingTimeOutOfRange, BadArgumentsMissing,
BadTooManyArguments, BadInvalidArgument (+ BadTypeMismatch per argument),
BadMethodInvalid (not a pwmp condition), BadUserAccessDenied (a viewer),
BadNoCommunication (the agent is gone), BadTimeout (no answer). Each is logged.
"""

from __future__ import annotations

import asyncio
import logging
import time
from datetime import datetime, timezone

from asyncua import Server, ua
from asyncua.common import event_objects

from pwmp.agent.bridges import opcua_space as space
from pwmp.agent.bridges.conditions import (
    ConditionError,
    EventIds,
    Part9State,
    Shelving,
    part9_state,
)
from pwmp.agent.bridges.opcua_security import CALLER, configure
from pwmp.agent.bridges.source import CommandError

log = logging.getLogger("pwmp.bridges.opcua")

#: type method nodes clients call with the condition (or ShelvingState) as ObjectId
TYPE_METHODS = {
    "Acknowledge": ua.ObjectIds.AcknowledgeableConditionType_Acknowledge,
    "Reset": ua.ObjectIds.AlarmConditionType_Reset,
    "TimedShelve": ua.ObjectIds.ShelvedStateMachineType_TimedShelve,
    "OneShotShelve": ua.ObjectIds.ShelvedStateMachineType_OneShotShelve,
    "Unshelve": ua.ObjectIds.ShelvedStateMachineType_Unshelve,
}
SHELVED_STATE_IDS = {"Unshelved": ua.ObjectIds.ShelvedStateMachineType_Unshelved,
                     "TimedShelved": ua.ObjectIds.ShelvedStateMachineType_TimedShelved,
                     "OneShotShelved": ua.ObjectIds.ShelvedStateMachineType_OneShotShelved}
LT, BOOL, VT = ua.VariantType.LocalizedText, ua.VariantType.Boolean, ua.VariantType


def status(name: str) -> ua.StatusCode:
    return ua.StatusCode(getattr(ua.StatusCodes, name))


def _check_args(args, spec) -> list | ua.CallMethodResult:
    """The argument values, or the Part 4 refusal of a wrong call."""
    if len(args) < len(spec):
        return ua.CallMethodResult(StatusCode=status("BadArgumentsMissing"))
    if len(args) > len(spec):
        return ua.CallMethodResult(StatusCode=status("BadTooManyArguments"))
    results = [status("Good") if a.VariantType == vt else status("BadTypeMismatch")
               for a, vt in zip(args, spec)]
    if any(not r.is_good() for r in results):
        return ua.CallMethodResult(StatusCode=status("BadInvalidArgument"),
                                   InputArgumentResults=results)
    return [a.Value for a in args]


class OpcUaBridge:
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
        self._methods = {"Acknowledge": self._acknowledge, "Reset": self._reset,
                         "TimedShelve": self._timed_shelve,
                         "OneShotShelve": self._one_shot_shelve,
                         "Unshelve": self._unshelve}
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

    async def _condition_changed(self, robot: str, axis: int, force: bool) -> None:
        """Trigger the condition event of ``axis`` if its Part 9 state changed (or
        ``force``: a transition of the agent, e.g. severity)."""
        key = (robot, axis)
        view = self._views[robot]
        prev = self._last.get(key)
        if prev is not None and prev.active and not view.axis(axis).active:
            self._shelving[key] = self._shelving[key].on_inactive()
        state = part9_state(view, axis, self._shelving[key])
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

    # ------------------------------------------------------------------ methods
    def _condition(self, parent: ua.NodeId):
        cond = self._conditions.get(parent)
        if cond is None:
            raise ConditionError("BadMethodInvalid", f"{parent} is not a pwmp condition")
        return cond

    def _operator(self, method: str, cond):
        op = self.users.operator(CALLER.get())
        if not op.may_command:
            raise ConditionError("BadUserAccessDenied",
                                 f"{op.name} ({op.role}) may not call {method}")
        view = self._views.get(cond.robot)
        if view is None or view.alive is not True:
            raise ConditionError("BadNoCommunication",
                                 f"the agent of {cond.robot} is not alive")
        return op

    async def _call(self, method: str, parent, args, spec, body):
        """Common frame of every method: arguments, condition, refusal -> status."""
        values = _check_args(args, spec)
        if isinstance(values, ua.CallMethodResult):
            self.counters.incr("opcua.method_refused.arguments")
            log.warning("%s on %s refused: %s", method, parent, values.StatusCode.name)
            return values
        try:
            cond = self._condition(parent)
            return await body(cond, *values) or status("Good")
        except ConditionError as exc:
            self.counters.incr(f"opcua.method_refused.{exc.code}")
            log.warning("%s on %s refused: %s", method, parent, exc)
            return status(exc.code)

    async def _command(self, command: str, cond, op) -> dict:
        loop = asyncio.get_running_loop()
        try:
            return await loop.run_in_executor(None, self.source.command, cond.robot,
                                              command, cond.axis, op.name)
        except CommandError as exc:
            raise ConditionError("BadInvalidArgument" if exc.answered else "BadTimeout",
                                 str(exc)) from None

    async def _acknowledge(self, parent, *args):
        async def body(cond, event_id, comment):
            op = self._operator("Acknowledge", cond)
            self.event_ids.check(cond.robot, cond.axis, event_id)
            key = (cond.robot, cond.axis)
            if self._views[cond.robot].axis(cond.axis).acked:
                raise ConditionError("BadConditionBranchAlreadyAcked", "already acknowledged")
            old, self._comment[key] = self._comment.get(key), (comment.Text or "", op.name)
            try:
                reply = await self._command("ack", cond, op)
            except ConditionError:
                self._comment[key] = old or ("", "")
                raise
            if cond.axis not in reply.get("changed", []):
                raise ConditionError("BadConditionBranchAlreadyAcked",
                                     "the agent had it acknowledged already")
            log.info("%s axis %d acknowledged by %s: %s", cond.robot, cond.axis, op.name,
                     comment.Text)
        return await self._call("Acknowledge", parent, args, (VT.ByteString, LT), body)

    async def _reset(self, parent, *args):
        async def body(cond):
            op = self._operator("Reset", cond)
            reply = await self._command("reset", cond, op)
            if cond.axis not in reply.get("changed", []):
                raise ConditionError("BadInvalidState", "only an acknowledged latched "
                                     "alarm whose condition returned can be reset")
            log.info("%s axis %d reset by %s", cond.robot, cond.axis, op.name)
        return await self._call("Reset", parent, args, (), body)

    async def _shelve(self, name: str, parent, args, spec, change):
        async def body(cond, *values):
            op = self._operator(name, cond)
            key = (cond.robot, cond.axis)
            self._shelving[key] = new = change(self._shelving[key], *values)
            if new.until is not None:
                self._loop.call_later(new.until - self.clock() + 1e-3,
                                      lambda: asyncio.ensure_future(self._expire(key)))
            log.info("%s axis %d %s by %s", cond.robot, cond.axis, new.state, op.name)
            await self._condition_changed(cond.robot, cond.axis, force=True)
        return await self._call(name, parent, args, spec, body)

    async def _timed_shelve(self, parent, *args):
        return await self._shelve("TimedShelve", parent, args, (VT.Double,),
                                  lambda s, ms: s.timed_shelve(ms, self.clock()))

    async def _one_shot_shelve(self, parent, *args):
        return await self._shelve("OneShotShelve", parent, args, (),
                                  lambda s: s.one_shot_shelve(self.clock()))

    async def _unshelve(self, parent, *args):
        return await self._shelve("Unshelve", parent, args, (), lambda s: s.unshelve())

    async def _expire(self, key) -> None:
        old = self._shelving[key]
        self._shelving[key] = new = old.expire(self.clock())
        if new is not old:
            log.info("%s axis %d: shelving expired", *key)
            await self._condition_changed(*key, force=True)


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
