"""The Part 9 methods of the bridge's conditions (asyncua callbacks).

:class:`ConditionMethods` is mixed into :class:`~.opcua.OpcUaBridge`; each method is
linked both on the condition instance's method node and on the type's (a client may
call either, with the condition as ObjectId):

- ``Acknowledge(EventId, Comment)`` -> the agent's ``agent/ack`` (its latched state
  stays the one truth; the agent's "acked" event comes back as the condition event);
- ``Reset()`` -> ``agent/reset``;
- ``ShelvingState.TimedShelve(ShelvingTime)``, ``OneShotShelve()``, ``Unshelve()``:
  the bridge's shelved state machine (:class:`.conditions.Shelving`);
- ``Enable()``, ``Disable()`` (ConditionType, Part 9 §5.5.4): the bridge's own, as
  shelving: a disabled condition reports one event (EnabledState False, Retain False)
  and then none until enabled, when its current state is reported; the agent keeps
  detecting meanwhile;
- ``AddComment(EventId, Comment)`` (§5.5.5): Comment and ClientUserId of the
  condition, reported by a condition event.

Refusals are Part 4/9 status codes, counted (``opcua.method_refused.<code>``) and
logged: BadEventIdUnknown, BadConditionBranchAlreadyAcked, BadConditionAlreadyShelved,
BadConditionNotShelved, BadShelvingTimeOutOfRange, BadConditionDisabled,
BadConditionAlreadyEnabled, BadConditionAlreadyDisabled, BadArgumentsMissing,
BadTooManyArguments, BadInvalidArgument (+ BadTypeMismatch per argument),
BadMethodInvalid (not a pwmp condition), BadUserAccessDenied (a viewer),
BadNoCommunication (the agent is gone: Acknowledge, Reset), BadTimeout (no answer).
"""

from __future__ import annotations

import asyncio
import logging

from asyncua import ua

from pwmp.agent.bridges.conditions import ConditionError
from pwmp.agent.bridges.opcua_security import CALLER
from pwmp.agent.bridges.source import CommandError

log = logging.getLogger("pwmp.bridges.opcua")
LT, VT = ua.VariantType.LocalizedText, ua.VariantType

#: type method nodes clients call with the condition (or ShelvingState) as ObjectId
TYPE_METHODS = {
    "Acknowledge": ua.ObjectIds.AcknowledgeableConditionType_Acknowledge,
    "Reset": ua.ObjectIds.AlarmConditionType_Reset,
    "TimedShelve": ua.ObjectIds.ShelvedStateMachineType_TimedShelve,
    "OneShotShelve": ua.ObjectIds.ShelvedStateMachineType_OneShotShelve,
    "Unshelve": ua.ObjectIds.ShelvedStateMachineType_Unshelve,
    "Enable": ua.ObjectIds.ConditionType_Enable,
    "Disable": ua.ObjectIds.ConditionType_Disable,
    "AddComment": ua.ObjectIds.ConditionType_AddComment,
}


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


class ConditionMethods:
    """The method callbacks of :class:`~.opcua.OpcUaBridge` (see the module docstring).

    Uses the bridge's ``_conditions``, ``_views``, ``_shelving``, ``_comment``,
    ``_disabled``, ``users``, ``source``, ``event_ids``, ``counters``, ``clock`` and
    ``_condition_changed``.
    """

    def method_callbacks(self) -> dict:
        """Part 9 method name -> async callback ``(parent, *args)``."""
        return {"Acknowledge": self._acknowledge, "Reset": self._reset,
                "TimedShelve": self._timed_shelve, "OneShotShelve": self._one_shot_shelve,
                "Unshelve": self._unshelve, "Enable": self._enable,
                "Disable": self._disable, "AddComment": self._add_comment}

    def _condition(self, parent: ua.NodeId):
        cond = self._conditions.get(parent)
        if cond is None:
            raise ConditionError("BadMethodInvalid", f"{parent} is not a pwmp condition")
        return cond

    def _user(self, method: str):
        """The caller, if it may change conditions (an operator, not a viewer)."""
        op = self.users.operator(CALLER.get())
        if not op.may_command:
            raise ConditionError("BadUserAccessDenied",
                                 f"{op.name} ({op.role}) may not call {method}")
        return op

    def _enabled(self, cond) -> None:
        if (cond.robot, cond.axis) in self._disabled:
            raise ConditionError("BadConditionDisabled",
                                 f"{cond.robot} axis {cond.axis} is disabled")

    def _operator(self, method: str, cond):
        """The caller of a method routed to the agent: an operator, an enabled
        condition, a live agent."""
        op = self._user(method)
        self._enabled(cond)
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

    async def _enable(self, parent, *args):
        async def body(cond):
            op = self._user("Enable")
            key = (cond.robot, cond.axis)
            if key not in self._disabled:
                raise ConditionError("BadConditionAlreadyEnabled", "already enabled")
            self._disabled.discard(key)
            log.info("%s axis %d enabled by %s", cond.robot, cond.axis, op.name)
            await self._condition_changed(cond.robot, cond.axis, force=True)
        return await self._call("Enable", parent, args, (), body)

    async def _disable(self, parent, *args):
        async def body(cond):
            op = self._user("Disable")
            key = (cond.robot, cond.axis)
            if key in self._disabled:
                raise ConditionError("BadConditionAlreadyDisabled", "already disabled")
            self._disabled.add(key)
            log.info("%s axis %d disabled by %s", cond.robot, cond.axis, op.name)
            # the last event of a disabled condition: EnabledState False, Retain False
            await self._condition_changed(cond.robot, cond.axis, force=True,
                                          announce=True)
        return await self._call("Disable", parent, args, (), body)

    async def _add_comment(self, parent, *args):
        async def body(cond, event_id, comment):
            op = self._user("AddComment")
            self._enabled(cond)
            self.event_ids.check(cond.robot, cond.axis, event_id)
            self._comment[(cond.robot, cond.axis)] = (comment.Text or "", op.name)
            log.info("%s axis %d comment by %s: %s", cond.robot, cond.axis, op.name,
                     comment.Text)
            await self._condition_changed(cond.robot, cond.axis, force=True)
        return await self._call("AddComment", parent, args, (VT.ByteString, LT), body)
