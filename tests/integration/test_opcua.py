"""The OPC UA Alarms & Conditions bridge against asyncua's own client, end to end.

A faulty recording is replayed through an in-process zenoh router into the agent
runtime with the real fitted model (latching alarms); the bridge (its own zenoh
session, Basic256Sha256 sign-and-encrypt, username/password) serves the conditions on
127.0.0.1. The tests in this module run in order on one cell: the alarm becomes
active, is acknowledged with a comment, a late client gets it with ConditionRefresh,
it is shelved and unshelved, reset, and finally the agent goes away and comes back.
Every wait is bounded.
"""

from __future__ import annotations

import asyncio
import contextlib
import sys
import time
from pathlib import Path

import pytest

asyncua = pytest.importorskip("asyncua")
pytest.importorskip("cryptography")

import zenoh  # noqa: E402
from asyncua import ua  # noqa: E402

from pwmp.agent.bridges.config import OpcUaSettings  # noqa: E402
from pwmp.agent.bridges.opcua import OpcUaBridge  # noqa: E402
from pwmp.agent.bridges.opcua_security import PasswordUserManager, read_users  # noqa: E402
from pwmp.agent.bridges.source import AgentSource  # noqa: E402
from pwmp.agent.config import parse_config  # noqa: E402
from pwmp.agent.replay import Replayer, recording_messages  # noqa: E402
from pwmp.agent.runtime import AgentRuntime  # noqa: E402

sys.path.insert(0, str(Path(__file__).parent))
from _bridges import (  # noqa: E402
    BridgeThread,
    agent_status,
    make_pki,
    secure_client,
    status_until,
)  # noqa: E402
from conftest import WAIT, client_config, free_port, wait_matching  # noqa: E402

pytestmark = pytest.mark.network

ROBOTS = ("r1", "ghost")            # ghost: a robot whose agent never runs


def agent_cfg(endpoint, model):
    return parse_config({
        "agent": {"queue_size": 100_000},
        "zenoh": {"mode": "client", "connect": [endpoint]},
        "detector": {"publish_period": 0.02, "latching": True},
        "robots": [{"name": "r1", "model": str(model)}],
    })


class Cell:
    """Router, agent, bridge; ``url`` is the bridge's endpoint."""

    def __init__(self, endpoint, model_file, pki):
        self.endpoint, self.model_file, self.pki = endpoint, model_file, pki
        self.client = zenoh.open(client_config(endpoint))
        self.agent_session = None
        self.runtime = None
        self.url = f"opc.tcp://127.0.0.1:{free_port()}/pwmp"
        self.bridge_session = zenoh.open(client_config(endpoint))
        self.source = AgentSource(ROBOTS, timeout=WAIT)
        settings = OpcUaSettings(endpoint=self.url, certificate=pki.server_cert,
                                 private_key=pki.server_key, trust=pki.trust,
                                 users_file=pki.users, max_time_shelved=60.0)
        users = PasswordUserManager(read_users(pki.users))
        self.bridge = OpcUaBridge(self.source, settings, users, nonce=7)
        self.thread = BridgeThread(self.bridge, self.bridge_session)

    def start_agent(self):
        self.agent_session = zenoh.open(client_config(self.endpoint))
        self.runtime = AgentRuntime(agent_cfg(self.endpoint, self.model_file))
        self.runtime.start(self.agent_session)

    def stop_agent(self):
        self.runtime.stop()
        self.agent_session.close()

    def status(self):
        return agent_status(self.client, "r1")

    def close(self):
        self.thread.stop()
        self.bridge_session.close()
        if self.runtime is not None:
            self.stop_agent()
        self.client.close()


@pytest.fixture(scope="module")
def pki(tmp_path_factory):
    return make_pki(tmp_path_factory.mktemp("opcua-pki"))


@pytest.fixture(scope="module")
def cell(router_endpoint, model_file, pki):
    c = Cell(router_endpoint, model_file, pki)
    c.start_agent()
    c.thread.start()
    yield c
    c.close()


class Events:
    """asyncua subscription handler: events in an asyncio queue, bounded waits."""

    def __init__(self):
        self.q: asyncio.Queue = asyncio.Queue()

    def event_notification(self, event):
        self.q.put_nowait(event.get_event_props_as_fields_dict())

    async def wait_for(self, pred, timeout=WAIT):
        end = time.monotonic() + timeout
        while True:
            ev = await asyncio.wait_for(self.q.get(), max(end - time.monotonic(), 1e-3))
            if pred(ev):
                return ev


def val(ev, name):
    v = ev.get(name)
    v = None if v is None else v.Value
    return v.Text if isinstance(v, ua.LocalizedText) else v


def of_axis(axis, robot="r1"):
    return lambda ev: val(ev, "SourceName") == f"{robot}/axis{axis}"


@contextlib.asynccontextmanager
async def connected(cell, user="alice", password=None, **kw):
    """A connected asyncua client (Basic256Sha256 sign-and-encrypt, ``user``)."""
    client = await secure_client(cell.url, cell.pki, user,
                                 password or cell.pki.passwords.get(user), **kw)
    await client.connect()
    try:
        yield client
    finally:
        await client.disconnect()


async def subscribe(client):
    events = Events()
    sub = await client.create_subscription(20, events)
    await sub.subscribe_alarms_and_conditions(   # refresh markers: Part 9 §5.5.7
        client.nodes.server, [ua.ObjectIds.AlarmConditionType,
                              ua.ObjectIds.RefreshStartEventType,
                              ua.ObjectIds.RefreshEndEventType])
    return events, sub


async def axis_node(client, robot, axis, *path):
    return await client.nodes.objects.get_child(
        [f"2:PWMP", f"2:{robot}", f"2:Axis{axis}", *path])


async def call_status(node, method, *args):
    """The StatusCode of calling ``method`` on ``node`` (Good or the refusal)."""
    try:
        await node.call_method(method, *args)
    except ua.UaStatusCodeError as exc:
        return ua.StatusCode(exc.code).name
    return "Good"


def replay(cell, faulty, again: int = 0):
    """``faulty`` through the agent; ``again`` = i continues the timeline for the
    i-th repetition (as ``pwmp replay --loop``)."""
    with zenoh.open(client_config(cell.endpoint)) as s:
        stats = Replayer(s, "r1", speed=0.0, wait_subscribers=WAIT).run(
            [recording_messages(faulty, batch=50, loop_index=again)])
        assert stats.samples == faulty.n_samples


def test_alarm_becomes_active_and_is_acknowledged_with_a_comment(cell, faulty):
    async def flow():
        async with connected(cell) as client:
            events, _ = await subscribe(client)
            for key, pub in cell.runtime.publishers("r1").items():
                assert wait_matching(pub), key          # the bridge's subscribers
            await asyncio.to_thread(replay, cell, faulty)
            active = await events.wait_for(
                lambda e: of_axis(1)(e) and val(e, "ActiveState/Id") is True)
            assert val(active, "AckedState/Id") is False and val(active, "Retain") is True
            assert val(active, "Severity") >= 300
            assert "M/eta" in val(active, "Message") and "peak" in val(active, "Message")
            # the localisation arrives after the alarm: the message names the axis
            await events.wait_for(lambda e: of_axis(1)(e)
                                  and "localised axis 1" in val(e, "Message"))
            cleared = await events.wait_for(
                lambda e: of_axis(1)(e) and val(e, "ActiveState/Id") is False)
            assert val(cleared, "LatchedState/Id") is True and val(cleared, "Retain")
            cond = await axis_node(client, "r1", 1, "2:Alarm")
            event_id = await (await cond.get_child("0:EventId")).read_value()
            # refused: a stale EventId, wrong arguments, an unknown object
            assert await call_status(cond, "0:Acknowledge", b"7:r1:1:0",
                                     ua.LocalizedText("x")) == "BadEventIdUnknown"
            assert await call_status(cond, "0:Acknowledge", event_id) == \
                "BadArgumentsMissing"
            assert await call_status(cond, "0:Acknowledge", event_id, "not localized") \
                == "BadInvalidArgument"
            robot = await client.nodes.objects.get_child(["2:PWMP", "2:r1"])
            ack = client.get_node(ua.NodeId(ua.ObjectIds.AcknowledgeableConditionType_Acknowledge))
            assert await call_status(robot, ack, event_id, ua.LocalizedText("x")) == \
                "BadMethodInvalid"                            # not a condition
            assert cell.status()["axes"][0]["acked"] is False        # nothing reached it
            # the real acknowledgement, by the type's method node as node-opcua calls it
            assert await call_status(cond, ack, event_id,
                                     ua.LocalizedText("gearbox checked")) == "Good"
            acked = await events.wait_for(
                lambda e: of_axis(1)(e) and val(e, "AckedState/Id") is True)
            assert val(acked, "Comment") == "gearbox checked"
            assert val(acked, "ClientUserId") == "alice"
            assert val(acked, "EventId") != event_id
            axis1 = cell.status()["axes"][0]
            assert axis1["acked"] is True and axis1["latched"] is True
            assert cell.status()["commands"]["ack"] == 1
            assert await call_status(cond, ack, val(acked, "EventId"),
                                     ua.LocalizedText("again")) == \
                "BadConditionBranchAlreadyAcked"
    asyncio.run(flow())


def test_a_late_client_gets_the_retained_condition_with_condition_refresh(cell):
    async def flow():
        async with connected(cell) as client:
            events, sub = await subscribe(client)
            condition_type = client.get_node(ua.NodeId(ua.ObjectIds.ConditionType))
            await condition_type.call_method(
                ua.NodeId(ua.ObjectIds.ConditionType_ConditionRefresh),
                ua.Variant(sub.subscription_id, ua.VariantType.UInt32))
            got = []
            while True:
                ev = await events.wait_for(lambda e: True)
                got.append(ev)
                if val(ev, "EventType") == ua.NodeId(ua.ObjectIds.RefreshEndEventType):
                    break
            assert val(got[0], "EventType") == ua.NodeId(ua.ObjectIds.RefreshStartEventType)
            conditions = [e for e in got[1:-1] if of_axis(1)(e)]
            assert len(conditions) == 1
            (c,) = conditions
            assert val(c, "Retain") and val(c, "LatchedState/Id") is True
            assert val(c, "AckedState/Id") is True and val(c, "ActiveState/Id") is False
    asyncio.run(flow())


def test_shelving_state_machine(cell):
    async def flow():
        async with connected(cell) as client:
            events, _ = await subscribe(client)
            shelving = await axis_node(client, "r1", 1, "2:Alarm", "0:ShelvingState")

            def shelved(state):
                return lambda e: of_axis(1)(e) and val(e, "ShelvingState/CurrentState") \
                    == state
            assert await call_status(shelving, "0:Unshelve") == "BadConditionNotShelved"
            assert await call_status(shelving, "0:TimedShelve",
                                     ua.Variant(120_000.0, ua.VariantType.Double)) == \
                "BadShelvingTimeOutOfRange"                    # > MaxTimeShelved 60 s
            assert await call_status(shelving, "0:TimedShelve", 5) == "BadInvalidArgument"
            assert await call_status(shelving, "0:OneShotShelve") == "Good"
            ev = await events.wait_for(shelved("OneShotShelved"))
            assert val(ev, "SuppressedOrShelved") is True
            assert await call_status(shelving, "0:OneShotShelve") == \
                "BadConditionAlreadyShelved"
            assert await call_status(shelving, "0:Unshelve") == "Good"
            await events.wait_for(shelved("Unshelved"))
            t0 = time.monotonic()
            assert await call_status(shelving, "0:TimedShelve",
                                     ua.Variant(300.0, ua.VariantType.Double)) == "Good"
            ev = await events.wait_for(shelved("TimedShelved"))
            assert 0 < val(ev, "ShelvingState/UnshelveTime") <= 300.0
            await events.wait_for(shelved("Unshelved"))       # the timer ran out
            assert time.monotonic() - t0 >= 0.3
    asyncio.run(flow())


def test_a_viewer_may_not_acknowledge_nor_reset(cell):
    async def flow():
        async with connected(cell, "victor") as client:
            cond = await axis_node(client, "r1", 1, "2:Alarm")
            assert await call_status(cond, "0:Reset") == "BadUserAccessDenied"
            assert await call_status(cond, "0:Disable") == "BadUserAccessDenied"
            event_id = await (await cond.get_child("0:EventId")).read_value()
            assert await call_status(cond, "0:AddComment", event_id,
                                     ua.LocalizedText("x")) == "BadUserAccessDenied"
    asyncio.run(flow())


def test_reset_clears_the_latched_alarm_in_the_agent(cell):
    async def flow():
        async with connected(cell) as client:
            events, _ = await subscribe(client)
            cond = await axis_node(client, "r1", 1, "2:Alarm")
            assert await call_status(cond, "0:Reset", 1) == "BadTooManyArguments"
            assert await call_status(cond, "0:Reset") == "Good"
            ev = await events.wait_for(lambda e: of_axis(1)(e)
                                       and val(e, "LatchedState/Id") is False)
            assert val(ev, "Retain") is False
            assert cell.status()["axes"][0]["latched"] is False
            assert await call_status(cond, "0:Reset") == "BadInvalidState"
    asyncio.run(flow())


async def refreshed(client, sub, events):
    """The condition events of one ConditionRefresh (between its markers)."""
    condition_type = client.get_node(ua.NodeId(ua.ObjectIds.ConditionType))
    await condition_type.call_method(
        ua.NodeId(ua.ObjectIds.ConditionType_ConditionRefresh),
        ua.Variant(sub.subscription_id, ua.VariantType.UInt32))
    await events.wait_for(lambda e: val(e, "EventType")
                          == ua.NodeId(ua.ObjectIds.RefreshStartEventType))
    got = []
    while val(ev := await events.wait_for(lambda e: True), "EventType") != \
            ua.NodeId(ua.ObjectIds.RefreshEndEventType):
        got.append(ev)
    return got


def test_add_comment_disable_and_enable(cell, faulty):
    """AddComment sets Comment/ClientUserId; Disable reports EnabledState False with
    Retain False and then nothing (a refresh leaves the condition out) while the agent
    keeps detecting; Enable reports the state the agent reached meanwhile."""
    async def flow():
        async with connected(cell) as client:
            events, sub = await subscribe(client)
            cond = await axis_node(client, "r1", 1, "2:Alarm")
            shelving = await axis_node(client, "r1", 1, "2:Alarm", "0:ShelvingState")
            event_id = await (await cond.get_child("0:EventId")).read_value()
            assert await call_status(cond, "0:AddComment", b"7:r1:1:0",
                                     ua.LocalizedText("x")) == "BadEventIdUnknown"
            assert await call_status(cond, "0:AddComment", event_id) == \
                "BadArgumentsMissing"
            add_comment = client.get_node(ua.NodeId(ua.ObjectIds.ConditionType_AddComment))
            assert await call_status(cond, add_comment, event_id,
                                     ua.LocalizedText("bearing noise heard")) == "Good"
            ev = await events.wait_for(lambda e: of_axis(1)(e)
                                       and val(e, "Comment") == "bearing noise heard")
            assert val(ev, "ClientUserId") == "alice" and val(ev, "EventId") != event_id
            assert await call_status(cond, "0:Enable") == "BadConditionAlreadyEnabled"
            assert await call_status(cond, "0:Disable") == "Good"
            ev = await events.wait_for(lambda e: of_axis(1)(e)
                                       and val(e, "EnabledState/Id") is False)
            assert val(ev, "EnabledState") == "Disabled" and val(ev, "Retain") is False
            assert await call_status(cond, "0:Disable") == "BadConditionAlreadyDisabled"
            last = val(ev, "EventId")
            for node, method, args in (
                    (cond, "0:Acknowledge", (last, ua.LocalizedText("x"))),
                    (cond, "0:AddComment", (last, ua.LocalizedText("x"))),
                    (cond, "0:Reset", ()), (shelving, "0:OneShotShelve", ())):
                assert await call_status(node, method, *args) == "BadConditionDisabled"
            # the agent detects the fault while the condition is disabled
            await asyncio.to_thread(replay, cell, faulty, 1)
            # the episode is over (returned, latched, unacknowledged) in the agent
            await asyncio.to_thread(
                lambda: status_until(cell.client, "r1",
                                     lambda s: s["axes"][0]["acked"] is False
                                     and s["axes"][0]["latched"] is True))
            cell.thread.settled()
            assert not [e for e in await refreshed(client, sub, events) if of_axis(1)(e)]
            assert await call_status(cond, "0:Enable") == "Good"
            # the bridge's view follows the agent's messages asynchronously: the state
            # reached meanwhile is the last one it reports once enabled (bounded wait)
            ev = await events.wait_for(lambda e: of_axis(1)(e)
                                       and val(e, "EnabledState/Id") is True
                                       and val(e, "LatchedState/Id") is True)
            assert val(ev, "AckedState/Id") is False and val(ev, "Retain") is True
            assert val(ev, "LatchedState/Id") is True
            (again,) = [e for e in await refreshed(client, sub, events) if of_axis(1)(e)]
            assert val(again, "EnabledState/Id") is True
    asyncio.run(flow())


@pytest.mark.parametrize("how", ["wrong password", "unknown user", "anonymous",
                                 "untrusted certificate"])
def test_refused_clients(cell, how):
    async def flow():
        kw = {}
        user, password = "alice", "wrong-" + cell.pki.passwords["alice"]
        if how == "unknown user":
            user = "mallory"
        elif how == "anonymous":
            user = password = None
        elif how == "untrusted certificate":
            password = cell.pki.passwords["alice"]
            kw = {"cert": cell.pki.rogue_cert, "key": cell.pki.rogue_key}
        client = await secure_client(cell.url, cell.pki, user, password, **kw)
        with pytest.raises(Exception) as exc:
            await client.connect()
        await client.disconnect()
        text = repr(exc.value)
        if how == "untrusted certificate":
            assert "BadCertificateUntrusted" in text or "BadSecurityChecksFailed" in text
        else:
            assert "BadUserAccessDenied" in text or "BadIdentityToken" in text
    asyncio.run(flow())


def test_a_robot_without_agent_reports_bad_status(cell):
    async def flow():
        async with connected(cell) as client:
            ghost = await client.nodes.objects.get_child(["2:PWMP", "2:ghost"])
            alive = await ghost.get_child("2:AgentAlive")
            assert await alive.read_value() is False
            dv = await (await ghost.get_child("2:LocalisedAxis")).read_data_value(
                raise_on_bad_status=False)
            assert dv.StatusCode.name == "BadNoCommunication"
    asyncio.run(flow())


def test_agent_gone_and_back(cell):
    async def flow():
        async with connected(cell) as client:
            events, _ = await subscribe(client)
            m = await axis_node(client, "r1", 2, "2:M")
            cell.stop_agent()
            ev = await events.wait_for(lambda e: of_axis(2)(e) and val(e, "Quality")
                                       is not None and not val(e, "Quality").is_good())
            assert val(ev, "Quality").name == "BadNoCommunication"
            cell.thread.settled()
            dv = await m.read_data_value(raise_on_bad_status=False)
            assert dv.StatusCode.name == "BadNoCommunication"
            robot = await client.nodes.objects.get_child(["2:PWMP", "2:r1"])
            assert await (await robot.get_child("2:AgentAlive")).read_value() is False
            cond = await axis_node(client, "r1", 1, "2:Alarm")
            assert await call_status(cond, "0:Reset") == "BadNoCommunication"
            cell.start_agent()
            ev = await events.wait_for(lambda e: of_axis(2)(e)
                                       and val(e, "Quality").is_good())
            assert val(ev, "ActiveState/Id") is False
    asyncio.run(flow())
