"""Helpers of the bridge tests: the agent runtime on the real detector, throw-away PKI
(asyncua's ``cert_gen`` on the ``cryptography`` package: RSA 2048, as Basic256Sha256
needs), a users file, the OPC UA bridge in a thread with its own event loop, and
asyncua client settings."""

from __future__ import annotations

import ipaddress
import secrets
from dataclasses import dataclass
from pathlib import Path

SERVER_URI = "urn:pwmp:scada:bridge"


def detector_agent(endpoint: str, robot: str, latching: bool = True):
    """(runtime, session): ``AgentRuntime`` for ``robot`` with the conftest's
    ``DetectorPipeline`` (real detector, 3 axes, η 10), on its own session."""
    import zenoh
    from conftest import DetectorPipeline, client_config

    from pwmp.agent.config import parse_config
    from pwmp.agent.runtime import AgentRuntime

    session = zenoh.open(client_config(endpoint))
    cfg = parse_config({"zenoh": {"mode": "client", "connect": [endpoint]},
                        "detector": {"publish_period": 0.05, "latching": latching},
                        "robots": [{"name": robot, "model": "unused.pwmp"}]},
                       check_files=False)
    return AgentRuntime(cfg, lambda r, c: DetectorPipeline()).start(session), session


def put_axis2(session, robot: str, tau2_values) -> None:
    """Joint samples whose axis-2 torque is ``tau2_values`` (η is 10: > 10 alarms)."""
    import msgpack
    import zenoh
    from conftest import wait_matching

    pub = session.declare_publisher(f"robots/{robot}/joint_samples",
                                    congestion_control=zenoh.CongestionControl.BLOCK)
    assert wait_matching(pub)
    for k, tau2 in enumerate(tau2_values):
        pub.put(msgpack.packb({"t": 0.004 * k, "q": [0.0] * 3,
                               "tau": [0.0, tau2, 0.0], "seq": k}))
    pub.undeclare()


def agent_status(session, robot: str) -> dict:
    from conftest import WAIT

    from pwmp.agent import wire

    (reply,) = list(session.get(f"robots/{robot}/agent/status", timeout=WAIT))
    return wire.decode_output(bytes(reply.ok.payload), str(reply.ok.encoding))


def status_until(session, robot: str, pred) -> dict:
    """The agent's status once ``pred(status)`` holds (bounded; each poll a round trip
    through the agent's worker)."""
    import time

    from conftest import WAIT

    end = time.monotonic() + WAIT
    while not pred(status := agent_status(session, robot)):
        assert time.monotonic() < end, f"status never satisfied the condition: {status}"
    return status


def outputs_matched(runtime, robot: str) -> None:
    """The agent's output publishers see the bridge's subscribers (zenoh drops a put
    without a known subscriber at the publisher)."""
    from conftest import wait_matching

    for key, pub in runtime.publishers(robot).items():
        assert wait_matching(pub), key
CLIENT_URI = "urn:pwmp:test:client"


@dataclass
class Pki:
    folder: Path
    server_cert: Path
    server_key: Path
    client_cert: Path
    client_key: Path
    rogue_cert: Path
    rogue_key: Path
    trust: Path
    users: Path
    passwords: dict


def _app_cert(folder: Path, stem: str, cn: str, uri: str, server: bool):
    from cryptography import x509
    from cryptography.x509.oid import ExtendedKeyUsageOID

    from asyncua.crypto import cert_gen

    key = cert_gen.generate_private_key()
    san = [x509.UniformResourceIdentifier(uri), x509.DNSName("localhost"),
           x509.IPAddress(ipaddress.ip_address("127.0.0.1"))]
    usage = [ExtendedKeyUsageOID.SERVER_AUTH if server else ExtendedKeyUsageOID.CLIENT_AUTH]
    cert = cert_gen.generate_self_signed_app_certificate(key, cn, {}, san, usage, days=1)
    from cryptography.hazmat.primitives import serialization

    (folder / f"{stem}.pem").write_bytes(cert.public_bytes(serialization.Encoding.PEM))
    (folder / f"{stem}-key.pem").write_bytes(cert_gen.dump_private_key_as_pem(key))
    return folder / f"{stem}.pem", folder / f"{stem}-key.pem"


def make_pki(folder: Path) -> Pki:
    folder.mkdir(parents=True, exist_ok=True)
    trust = folder / "trusted"
    trust.mkdir()
    server = _app_cert(folder, "server", "pwmp-bridge", SERVER_URI, True)
    client = _app_cert(folder, "client", "test-client", CLIENT_URI, False)
    rogue = _app_cert(folder, "rogue", "test-client", CLIENT_URI, False)
    (trust / "client.pem").write_bytes(client[0].read_bytes())
    passwords = {"alice": secrets.token_urlsafe(12), "victor": secrets.token_urlsafe(12)}
    users = folder / "opcua-users.txt"
    users.write_text(f"alice:{passwords['alice']}:operator\n"
                     f"victor:{passwords['victor']}:viewer\n")
    users.chmod(0o600)
    return Pki(folder, *server, *client, *rogue, trust, users, passwords)


def BridgeThread(bridge, session):
    """``pwmp.agent.bridges.opcua.serve`` in a thread with its own event loop."""
    from pwmp.agent.bridges.embedded import OpcUaThread

    return OpcUaThread(bridge, session)


async def secure_client(url: str, pki: Pki, user: str | None, password: str | None,
                        cert: Path | None = None, key: Path | None = None):
    """An asyncua client with Basic256Sha256 sign-and-encrypt (not connected)."""
    from asyncua import Client
    from asyncua.crypto.security_policies import SecurityPolicyBasic256Sha256

    client = Client(url, timeout=10)
    client.application_uri = CLIENT_URI
    if user is not None:
        client.set_user(user)
        client.set_password(password)
    await client.set_security(SecurityPolicyBasic256Sha256, str(cert or pki.client_cert),
                              str(key or pki.client_key),
                              server_certificate=str(pki.server_cert))
    return client


async def condition_refresh(client) -> list[dict]:
    """The condition events of a ConditionRefresh on a new subscription to the Server
    object, as ``{field: value}`` (LocalizedText as its text); bounded waits."""
    import asyncio

    from asyncua import ua
    from conftest import WAIT

    class Handler:
        def __init__(self):
            self.q: asyncio.Queue = asyncio.Queue()

        def event_notification(self, event):
            self.q.put_nowait(event.get_event_props_as_fields_dict())

    def plain(v):
        v = None if v is None else v.Value
        return v.Text if isinstance(v, ua.LocalizedText) else v

    h = Handler()
    sub = await client.create_subscription(20, h)
    await sub.subscribe_alarms_and_conditions(
        client.nodes.server, [ua.ObjectIds.AlarmConditionType,
                              ua.ObjectIds.RefreshEndEventType])
    await client.get_node(ua.NodeId(ua.ObjectIds.ConditionType)).call_method(
        ua.NodeId(ua.ObjectIds.ConditionType_ConditionRefresh),
        ua.Variant(sub.subscription_id, ua.VariantType.UInt32))
    got = []
    while True:
        ev = {k: plain(v) for k, v in (await asyncio.wait_for(h.q.get(), WAIT)).items()}
        if ev.get("EventType") == ua.NodeId(ua.ObjectIds.RefreshEndEventType):
            await sub.delete()
            return got
        got.append(ev)
