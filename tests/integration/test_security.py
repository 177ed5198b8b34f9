"""Security of a pwmp cell: the deploy routers' authentication and access control,
every rule both ways, on 127.0.0.1 with routers opened in this process.

Two variants, each a file of ``deploy/`` opened as it is (paths and the listen address
pointed at material generated here, in ``tmp_path``):

- ``mtls``: ``zenoh-router.json5`` — TLS with client certificates, ACL subjects by
  certificate common name;
- ``usrpwd``: ``zenoh-router-tls.json5`` — server-only TLS, zenoh user/password
  authentication (``transport/auth/usrpwd``), ACL subjects by username.

Identities: ``pwmp-agent``, ``robot-controller``, ``scada``, ``operator`` (the deploy
subjects),
``intruder`` (authenticated — valid certificate / known user — but in no policy) and
``pwmp-test-monitor``, a *test-only* observer. The test adds to the router's ACL only
ids starting ``test:``: the monitor may do anything, and anyone may put and subscribe on
``pwmp-test/**`` (barrier keys). No deploy subject gets a right on ``robots/**`` or on
any other key from these additions (checked by ``test_probe_additions_grant_nothing``).

How a denial is proved (no sleep): the denied operation is followed, on the same link
and priority, by an allowed *barrier* message; the observer's callbacks run in zenoh's
receiving thread (``indirect=False``), so whatever the link delivered before the
barrier is in the observer's queue when the barrier is. "Nothing before the barrier"
is a denial, the same instrument shows the allowed counterparts arriving. A denied
query returns at once with no reply (not after its timeout), while the same query by
the monitor gets the agent's reply.
"""

from __future__ import annotations

import itertools
import json
import queue
import re
import secrets
import shutil
import subprocess
import sys
import time
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

import msgpack
import numpy as np
import pytest
import zenoh

from pwmp.agent.config import parse_config
from pwmp.agent.runtime import AgentRuntime, build_zenoh_config

sys.path.insert(0, str(Path(__file__).parent))
import _certs
from conftest import WAIT, DetectorPipeline, ThresholdPipeline, free_port, wait_matching

ROOT = Path(__file__).parents[2]
DEPLOY = ROOT / "deploy"
ROUTER_FILES = {"mtls": DEPLOY / "zenoh-router.json5",
                "usrpwd": DEPLOY / "zenoh-router-tls.json5"}
VARIANTS = tuple(ROUTER_FILES)
LISTEN = "tls/0.0.0.0:7447"

AGENT, ROBOT, SCADA, OPERATOR = "pwmp-agent", "robot-controller", "scada", "operator"
BRIDGE = "pwmp-bridge"            # the SCADA bridges: the operator's rights, no more
INTRUDER, MONITOR = "intruder", "pwmp-test-monitor"
IDENTITIES = (AGENT, ROBOT, SCADA, OPERATOR, BRIDGE, INTRUDER, MONITOR)
ALL_MESSAGES = ["put", "delete", "declare_subscriber", "query", "reply",
                "declare_queryable", "liveliness_token",
                "declare_liveliness_subscriber", "liveliness_query"]
BLOCK = zenoh.CongestionControl.BLOCK

network = pytest.mark.network     # the tests that open routers (the others read files)


# ---------------------------------------------------------------------------- the cell


def probe_additions(variant: str) -> dict:
    """The test-only ACL entries (ids ``test: ...``) added to the deploy router."""
    who = "cert_common_names" if variant == "mtls" else "usernames"
    return {
        "rules": [
            {"id": "test: monitor does anything", "permission": "allow",
             "flows": ["ingress", "egress"], "messages": ALL_MESSAGES,
             "key_exprs": ["**"]},
            {"id": "test: barrier", "permission": "allow",
             "flows": ["ingress", "egress"], "messages": ["put", "declare_subscriber"],
             "key_exprs": ["pwmp-test/**"]},
        ],
        "subjects": [{"id": "test: monitor", who: [MONITOR]},
                     {"id": "test: anyone"}],          # no list: matches every client
        "policies": [{"rules": ["test: monitor does anything"],
                      "subjects": ["test: monitor"]},
                     {"rules": ["test: barrier"], "subjects": ["test: anyone"]}],
    }


def deploy_router_config(variant: str, etc: Path, port: int) -> zenoh.Config:
    """The deploy file of ``variant`` with ``/etc/pwmp/`` → ``etc`` and the listen
    address → ``tls/127.0.0.1:port``; nothing else changed."""
    text = ROUTER_FILES[variant].read_text()
    assert "/etc/pwmp/" in text and LISTEN in text
    text = (text.replace("/etc/pwmp/", f"{etc}/")
            .replace(LISTEN, f"tls/127.0.0.1:{port}"))
    return zenoh.Config.from_json5(text)


def acl_of(cfg: zenoh.Config) -> dict:
    return json.loads(cfg.get_json("access_control"))


@dataclass
class Cell:
    variant: str
    etc: Path                 # plays /etc/pwmp: tls/, zenoh-users.txt
    port: int
    passwords: dict[str, str]
    sessions: dict[str, zenoh.Session] = field(default_factory=dict)
    entities: list = field(default_factory=list)

    @property
    def endpoint(self) -> str:
        return f"tls/127.0.0.1:{self.port}"

    @property
    def tls(self) -> Path:
        return self.etc / "tls"

    def client_config(self, who: str | None, *, password: str | None = None,
                      certs: Path | None = None, ca: bool = True,
                      endpoint: str | None = None) -> zenoh.Config:
        """A client of this cell as ``who`` (certificate CN or username); ``who=None``
        presents no identity. ``password``/``certs`` override the right ones."""
        cfg = zenoh.Config()
        cfg.insert_json5("mode", '"client"')
        cfg.insert_json5("connect/endpoints", json.dumps([endpoint or self.endpoint]))
        cfg.insert_json5("scouting/multicast/enabled", "false")
        tls = {}
        if ca:
            tls["root_ca_certificate"] = self.tls / "ca.pem"
        if who is not None and self.variant == "mtls":
            folder = certs or self.tls
            tls["connect_certificate"] = folder / f"{who}.pem"
            tls["connect_private_key"] = folder / f"{who}.key"
        for key, value in tls.items():
            cfg.insert_json5(f"transport/link/tls/{key}", json.dumps(str(value)))
        if self.variant == "mtls" and who is not None:
            cfg.insert_json5("transport/link/tls/enable_mtls", "true")
        if who is not None and self.variant == "usrpwd":
            cfg.insert_json5("transport/auth/usrpwd/user", json.dumps(who))
            cfg.insert_json5("transport/auth/usrpwd/password",
                             json.dumps(password or self.passwords[who]))
        return cfg

    def __getitem__(self, who: str) -> zenoh.Session:
        return self.sessions[who]

    def keep(self, entity):
        """Undeclared at the end of the test."""
        self.entities.append(entity)
        return entity

    def subscribe(self, who: str, key: str, probe: Probe):
        return self.keep(self[who].declare_subscriber(key, probe.callback()))

    def serve(self, who: str, key: str, reply_key: str):
        def on_query(query):
            with query:
                query.reply(reply_key, b"served")
        return self.keep(self[who].declare_queryable(key, on_query))

    def barrier(self, who: str, name: str) -> zenoh.Publisher:
        """``who``'s publisher on its barrier key, once a barrier subscriber matches
        (that subscriber in another session: a local one would match at once)."""
        pub = self.keep(self[who].declare_publisher(f"pwmp-test/{name}/{who}",
                                                    congestion_control=BLOCK))
        assert wait_matching(pub), f"{who}: no barrier subscriber"
        return pub

    def watch(self, name: str) -> Probe:
        """The monitor observes ``robots/<name>/**`` and ``elsewhere/<name>/**`` (data
        and liveliness) then the barrier keys ``pwmp-test/<name>/**``, in this order."""
        probe = Probe()
        mon = self[MONITOR]
        for key in (f"robots/{name}/**", f"elsewhere/{name}/**"):
            self.keep(mon.declare_subscriber(key, probe.callback()))
            self.keep(mon.liveliness().declare_subscriber(key, probe.callback(),
                                                          history=True))
        self.keep(mon.declare_subscriber(f"pwmp-test/{name}/**", probe.callback()))
        return probe

    def undeclare_all(self) -> None:
        while self.entities:
            self.entities.pop().undeclare()


class Probe:
    """Samples of any number of subscribers of one session in one queue, in the order
    the link delivered them: the callbacks run in zenoh's receiving thread."""

    def __init__(self):
        self.q: queue.Queue = queue.Queue()

    def callback(self) -> zenoh.handlers.Callback:
        return zenoh.handlers.Callback(self._on_sample, indirect=False)

    def _on_sample(self, sample: zenoh.Sample) -> None:
        self.q.put((str(sample.key_expr), "delete" if sample.kind ==
                    zenoh.SampleKind.DELETE else "put"))

    def until(self, barrier: str, timeout: float = WAIT) -> list[tuple[str, str]]:
        """Everything received before ``barrier`` (which must arrive in time)."""
        before, end = [], time.monotonic() + timeout
        while True:
            try:
                item = self.q.get(timeout=max(end - time.monotonic(), 1e-3))
            except queue.Empty:
                pytest.fail(f"barrier {barrier} not received within {timeout} s "
                            f"(got {before})")
            if item[0] == barrier:
                return before
            before.append(item)

    def get(self, timeout: float = WAIT) -> tuple[str, str]:
        return self.q.get(timeout=timeout)


_names = itertools.count()


def fresh_name() -> str:
    """A robot name no other test uses: no declaration of one test meets another's."""
    return f"t{next(_names)}"


@pytest.fixture(scope="module", params=VARIANTS)
def cell_env(request, tmp_path_factory):
    if _certs.available() is None:
        pytest.skip("neither cryptography nor openssl available")
    variant = request.param
    etc = tmp_path_factory.mktemp(f"etc-pwmp-{variant}")
    _certs.make_certs(etc / "tls", clients=IDENTITIES)
    passwords = {who: secrets.token_urlsafe(18) for who in IDENTITIES}
    users = etc / "zenoh-users.txt"
    users.write_text("".join(f"{who}:{pw}\n" for who, pw in passwords.items()))
    users.chmod(0o600)
    port = free_port()
    cfg = deploy_router_config(variant, etc, port)
    acl = acl_of(cfg)
    for key, items in probe_additions(variant).items():
        acl[key] = acl[key] + items
    cfg.insert_json5("access_control", json.dumps(acl))
    cell = Cell(variant, etc, port, passwords)
    with zenoh.open(cfg):
        try:
            for who in IDENTITIES:
                cell.sessions[who] = zenoh.open(cell.client_config(who))
                assert list(cell.sessions[who].info.routers_zid()), who
            yield cell
        finally:
            cell.undeclare_all()
            for session in cell.sessions.values():
                session.close()


@pytest.fixture
def cell(cell_env):
    try:
        yield cell_env
    finally:
        cell_env.undeclare_all()


# ----------------------------------------------------------------------------- configs


def test_both_routers_have_the_same_rules_and_policies():
    """One rule set: the two deploy routers differ only in subjects and transport."""
    m = zenoh.Config.from_file(str(ROUTER_FILES["mtls"]))
    t = zenoh.Config.from_file(str(ROUTER_FILES["usrpwd"]))
    am, at = acl_of(m), acl_of(t)
    assert am["enabled"] and at["enabled"]
    assert am["default_permission"] == at["default_permission"] == "deny"
    assert am["rules"] == at["rules"] and am["policies"] == at["policies"]
    by_cn = {s["id"]: s["cert_common_names"] for s in am["subjects"]}
    by_user = {s["id"]: s["usernames"] for s in at["subjects"]}
    assert by_cn == by_user == {"agent": [AGENT], "robot": [ROBOT], "scada": [SCADA],
                                "operator": [OPERATOR], "bridge": [BRIDGE]}
    # the bridge is in exactly the operator's policy
    for acl in (am, at):
        holding = [p for p in acl["policies"] if "bridge" in p["subjects"]]
        assert [p["subjects"] for p in holding] == [["operator", "bridge"]]
    for s in am["subjects"]:
        assert s["usernames"] is None and s["interfaces"] is None
    for s in at["subjects"]:
        assert s["cert_common_names"] is None and s["interfaces"] is None
    for key in ("mode", "listen/endpoints", "scouting/multicast/enabled",
                "scouting/gossip/enabled"):
        assert m.get_json(key) == t.get_json(key), key
    tm = json.loads(m.get_json("transport/link/tls"))
    tt = json.loads(t.get_json("transport/link/tls"))
    assert tm["enable_mtls"] is True and tt["enable_mtls"] in (None, False)
    assert tt["root_ca_certificate"] is None     # server-only TLS: no client CA
    assert tm["listen_certificate"] == tt["listen_certificate"]
    assert tm["listen_private_key"] == tt["listen_private_key"]
    um = json.loads(m.get_json("transport/auth/usrpwd"))
    ut = json.loads(t.get_json("transport/auth/usrpwd"))
    assert um == {"user": None, "password": None, "dictionary_file": None}
    assert ut["user"] is None and ut["password"] is None    # the router needs none
    assert ut["dictionary_file"].startswith("/etc/pwmp/")


@pytest.mark.parametrize("variant", VARIANTS)
def test_probe_additions_grant_nothing(variant, tmp_path):
    """The test router is the deploy file plus ``test:`` entries that give a deploy
    subject no right outside the ``pwmp-test/**`` barrier keys."""
    add = probe_additions(variant)
    deploy = acl_of(deploy_router_config(variant, tmp_path, 7447))
    for key in ("rules", "subjects", "policies"):
        ids = {x.get("id") for x in deploy[key]}
        assert not any(str(i).startswith("test:") for i in ids)
    rules = {r["id"]: r for r in add["rules"]}
    for policy in add["policies"]:
        for subject in policy["subjects"]:
            if subject == "test: monitor":
                continue
            for rule in policy["rules"]:
                assert rules[rule]["key_exprs"] == ["pwmp-test/**"], rule
    (monitor,) = [s for s in add["subjects"] if s["id"] == "test: monitor"]
    assert set(monitor) - {"id"} and MONITOR not in (AGENT, ROBOT, SCADA, INTRUDER)


# ---------------------------------------------------------------------- authentication


REFUSALS = {
    # what the client does wrong: (mtls meaning, usrpwd meaning)
    "no identity": ("no client certificate", "no user/password"),
    "forged identity": ("the agent's certificate with another key", "wrong password"),
    "unknown identity": ("a certificate of another CA", "a user not in the dictionary"),
    "other method": ("a user/password instead of a certificate",
                     "a certificate instead of a user/password"),
    "untrusted router": ("no CA: the router's certificate is not trusted", "same"),
    "plain tcp": ("tcp/ to the TLS port", "same"),
}


def refused_config(cell: Cell, how: str, tmp_path: Path) -> zenoh.Config:
    mtls = cell.variant == "mtls"
    if how == "no identity":
        return cell.client_config(None)
    if how == "forged identity":
        if not mtls:
            return cell.client_config(AGENT, password=secrets.token_urlsafe(18))
        forged = tmp_path / "forged"
        forged.mkdir()
        shutil.copy(cell.tls / f"{AGENT}.pem", forged / f"{AGENT}.pem")
        shutil.copy(cell.tls / f"{SCADA}.key", forged / f"{AGENT}.key")
        return cell.client_config(AGENT, certs=forged)
    if how == "unknown identity":
        if not mtls:
            return cell.client_config("mallory", password=secrets.token_urlsafe(18))
        return cell.client_config(AGENT, certs=_certs.make_certs(tmp_path / "rogue",
                                                                 clients=(AGENT,)))
    if how == "other method":
        cfg = cell.client_config(None)
        if mtls:
            cfg.insert_json5("transport/auth/usrpwd/user", json.dumps(AGENT))
            cfg.insert_json5("transport/auth/usrpwd/password",
                             json.dumps(cell.passwords[AGENT]))
        else:
            for key, value in (("connect_certificate", cell.tls / f"{AGENT}.pem"),
                               ("connect_private_key", cell.tls / f"{AGENT}.key")):
                cfg.insert_json5(f"transport/link/tls/{key}", json.dumps(str(value)))
        return cfg
    if how == "untrusted router":
        return cell.client_config(AGENT, ca=False)
    if how == "plain tcp":
        return cell.client_config(AGENT, endpoint=f"tcp/127.0.0.1:{cell.port}")
    raise AssertionError(how)


@network
@pytest.mark.parametrize("how", REFUSALS)
def test_unauthenticated_client_cannot_connect(cell, how, tmp_path):
    cfg = refused_config(cell, how, tmp_path)
    cfg.insert_json5("connect/timeout_ms", "0")      # one attempt, no retry
    t0 = time.monotonic()
    with pytest.raises(zenoh.ZError):
        zenoh.open(cfg).close()
    assert time.monotonic() - t0 < WAIT


@network
def test_the_right_identity_connects(cell):
    """The counterpart: each deploy identity (and the intruder) opened a session."""
    for who in IDENTITIES:
        assert list(cell[who].info.routers_zid()), who
    with zenoh.open(cell.client_config(AGENT)) as again:   # a second agent session
        assert list(again.info.routers_zid())


# ------------------------------------------------------------------- who may send what

SENDS = [
    # (sender, operation, key (n = the test's robot), allowed)
    (AGENT, "put", "robots/{n}/alarms/axis1", True),
    (AGENT, "put", "robots/{n}/alarms/axis12", True),
    (AGENT, "put", "robots/{n}/residuals", True),
    (AGENT, "put", "robots/{n}/localisation", True),
    (AGENT, "token", "robots/{n}/agent/alive", True),
    (AGENT, "put", "robots/{n}/joint_states", False),
    (AGENT, "put", "robots/{n}/joint_torques", False),
    (AGENT, "put", "robots/{n}/alarms/bogus", False),
    (AGENT, "put", "robots/{n}/alarms/axis1/extra", False),
    (AGENT, "put", "robots/{n}/agent/status", False),
    (AGENT, "put", "elsewhere/{n}/data", False),
    (AGENT, "delete", "robots/{n}/alarms/axis1", False),
    (AGENT, "token", "robots/{n}/agent/other", False),
    (ROBOT, "put", "robots/{n}/joint_states", True),
    (ROBOT, "put", "robots/{n}/joint_torques", True),
    (ROBOT, "put", "robots/{n}/joint_samples", True),
    (ROBOT, "put", "robots/{n}/alarms/axis1", False),
    (ROBOT, "put", "robots/{n}/residuals", False),
    (ROBOT, "put", "robots/{n}/localisation", False),
    (ROBOT, "put", "robots/{n}/joint_commands/x", False),
    (ROBOT, "delete", "robots/{n}/joint_states", False),
    (ROBOT, "token", "robots/{n}/agent/alive", False),
    (SCADA, "put", "robots/{n}/alarms/axis1", False),
    (SCADA, "put", "robots/{n}/residuals", False),
    (SCADA, "put", "robots/{n}/localisation", False),
    (SCADA, "put", "robots/{n}/joint_states", False),
    (SCADA, "put", "robots/{n}/agent/status", False),
    (SCADA, "delete", "robots/{n}/alarms/axis1", False),
    (SCADA, "token", "robots/{n}/agent/alive", False),
    (OPERATOR, "put", "robots/{n}/alarms/axis1", False),
    (OPERATOR, "put", "robots/{n}/joint_states", False),
    (OPERATOR, "token", "robots/{n}/agent/alive", False),
    (BRIDGE, "put", "robots/{n}/alarms/axis1", False),
    (BRIDGE, "put", "robots/{n}/localisation", False),
    (BRIDGE, "put", "robots/{n}/joint_states", False),
    (BRIDGE, "delete", "robots/{n}/alarms/axis1", False),
    (BRIDGE, "token", "robots/{n}/agent/alive", False),
    (INTRUDER, "put", "robots/{n}/alarms/axis1", False),
    (INTRUDER, "put", "robots/{n}/joint_states", False),
    (INTRUDER, "token", "robots/{n}/agent/alive", False),
    # ROS 2 diagnostics
    (AGENT, "put", "robots/{n}/diagnostics", True),
    (ROBOT, "put", "robots/{n}/diagnostics", False),
    (SCADA, "put", "robots/{n}/diagnostics", False),
    (INTRUDER, "put", "robots/{n}/diagnostics", False),
]


def _ids(rows, *fields: int) -> list[str]:
    """Test ids: the given fields of each row (``{n}/`` left out), then the verdict."""
    return ["-".join([*(str(r[i]).replace("{n}/", "") for i in fields),
                      "allowed" if r[-1] else "denied"]) for r in rows]


@network
@pytest.mark.parametrize("sender,op,key,allowed", SENDS, ids=_ids(SENDS, 0, 1, 2))
def test_who_may_send_what(cell, sender, op, key, allowed):
    """The monitor, allowed to receive everything, gets the operation before the
    sender's barrier if and only if the router let it in."""
    n = fresh_name()
    key = key.format(n=n)
    probe = cell.watch(n)
    barrier = cell.barrier(sender, n)
    s = cell[sender]
    if op == "put":
        s.put(key, b"x", congestion_control=BLOCK)
    elif op == "delete":
        s.delete(key, congestion_control=BLOCK)
    elif op == "token":
        cell.keep(s.liveliness().declare_token(key))
    barrier.put(b"")
    seen = probe.until(str(barrier.key_expr))
    expected = [(key, "delete" if op == "delete" else "put")] if allowed else []
    assert seen == expected


QUERYABLES = [
    # (who serves, key served, allowed): the monitor's query gets a reply iff allowed
    (AGENT, "robots/{n}/agent/status", True),
    (AGENT, "robots/{n}/alarms/**", True),
    (AGENT, "robots/{n}/agent/reload", False),
    (AGENT, "robots/{n}/agent/ack", True),
    (AGENT, "robots/{n}/agent/reset", True),
    (OPERATOR, "robots/{n}/agent/ack", False),
    (BRIDGE, "robots/{n}/agent/ack", False),
    (BRIDGE, "robots/{n}/agent/status", False),
    (SCADA, "robots/{n}/agent/reset", False),
    (ROBOT, "robots/{n}/agent/status", False),
    (SCADA, "robots/{n}/agent/status", False),
    (SCADA, "robots/{n}/alarms/**", False),
    (INTRUDER, "robots/{n}/agent/status", False),
]


@network
@pytest.mark.parametrize("server,key,allowed", QUERYABLES,
                         ids=_ids(QUERYABLES, 0, 1))
def test_who_may_serve_queries(cell, server, key, allowed):
    n = fresh_name()
    key = key.format(n=n)
    reply_key = key.replace("**", "axis1")
    probe = cell.watch(n)
    barrier = cell.barrier(server, n)
    cell.serve(server, key, reply_key)
    barrier.put(b"")              # after it, the router has the queryable (or not)
    assert probe.until(str(barrier.key_expr)) == []
    replies = list(cell[MONITOR].get(reply_key, timeout=WAIT))
    assert [str(r.ok.key_expr) for r in replies if r.ok] == ([reply_key] if allowed
                                                             else [])


# ---------------------------------------------------------------- who may receive what

RECEIVES = [
    # (receiver, key subscribed, key the monitor publishes, allowed)
    (SCADA, "robots/{n}/alarms/**", "robots/{n}/alarms/axis3", True),
    (SCADA, "robots/{n}/residuals", "robots/{n}/residuals", True),
    (SCADA, "robots/{n}/localisation", "robots/{n}/localisation", True),
    (AGENT, "robots/{n}/joint_$*", "robots/{n}/joint_states", True),
    (AGENT, "robots/{n}/joint_$*", "robots/{n}/joint_samples", True),
    (SCADA, "robots/{n}/joint_$*", "robots/{n}/joint_states", False),
    (SCADA, "robots/{n}/joint_states", "robots/{n}/joint_states", False),
    (SCADA, "robots/{n}/**", "robots/{n}/alarms/axis1", False),
    (SCADA, "robots/{n}/agent/status", "robots/{n}/agent/status", False),
    (SCADA, "elsewhere/{n}/data", "elsewhere/{n}/data", False),
    (OPERATOR, "robots/{n}/alarms/**", "robots/{n}/alarms/axis3", True),
    (OPERATOR, "robots/{n}/localisation", "robots/{n}/localisation", True),
    (OPERATOR, "robots/{n}/joint_$*", "robots/{n}/joint_states", False),
    (BRIDGE, "robots/{n}/alarms/**", "robots/{n}/alarms/axis3", True),
    (BRIDGE, "robots/{n}/localisation", "robots/{n}/localisation", True),
    (BRIDGE, "robots/{n}/residuals", "robots/{n}/residuals", True),
    (BRIDGE, "robots/{n}/joint_$*", "robots/{n}/joint_states", False),
    (BRIDGE, "robots/{n}/**", "robots/{n}/alarms/axis1", False),
    (ROBOT, "robots/{n}/alarms/**", "robots/{n}/alarms/axis1", False),
    (ROBOT, "robots/{n}/joint_$*", "robots/{n}/joint_states", False),
    (AGENT, "robots/{n}/alarms/**", "robots/{n}/alarms/axis1", False),
    (AGENT, "robots/{n}/residuals", "robots/{n}/residuals", False),
    (INTRUDER, "robots/{n}/alarms/**", "robots/{n}/alarms/axis1", False),
    (INTRUDER, "robots/{n}/joint_$*", "robots/{n}/joint_states", False),
    # ROS 2 diagnostics
    (ROBOT, "robots/{n}/diagnostics", "robots/{n}/diagnostics", True),
    (SCADA, "robots/{n}/diagnostics", "robots/{n}/diagnostics", False),
    (AGENT, "robots/{n}/diagnostics", "robots/{n}/diagnostics", False),
    (INTRUDER, "robots/{n}/diagnostics", "robots/{n}/diagnostics", False),
]


@network
@pytest.mark.parametrize("receiver,sub_key,key,allowed", RECEIVES,
                         ids=_ids(RECEIVES, 0, 1))
def test_who_may_receive_what(cell, receiver, sub_key, key, allowed):
    """The receiver subscribes ``sub_key`` then a barrier key; the monitor (allowed to
    send anything) publishes ``key`` then the barrier on one link."""
    n = fresh_name()
    probe = Probe()
    cell.subscribe(receiver, sub_key.format(n=n), probe)
    cell.subscribe(receiver, f"pwmp-test/{n}/**", probe)
    barrier = cell.barrier(MONITOR, n)   # matching: the router has both declarations
    key = key.format(n=n)
    cell[MONITOR].put(key, b"x", congestion_control=BLOCK)
    barrier.put(b"")
    assert probe.until(str(barrier.key_expr)) == ([(key, "put")] if allowed else [])


LEARNS = [
    # (publisher, key): does its publisher see the monitor's subscriber on ``key``?
    (AGENT, "robots/{n}/alarms/axis1", True),
    (AGENT, "robots/{n}/residuals", True),
    (AGENT, "robots/{n}/localisation", True),
    (ROBOT, "robots/{n}/joint_states", True),
    (AGENT, "robots/{n}/joint_states", False),
    (ROBOT, "robots/{n}/alarms/axis1", False),
    (SCADA, "robots/{n}/alarms/axis1", False),
    (SCADA, "robots/{n}/joint_states", False),
    (OPERATOR, "robots/{n}/alarms/axis1", False),
    (BRIDGE, "robots/{n}/alarms/axis1", False),
    (INTRUDER, "robots/{n}/alarms/axis1", False),
    # ROS 2 diagnostics
    (AGENT, "robots/{n}/diagnostics", True),
    (ROBOT, "robots/{n}/diagnostics", False),
]


@network
@pytest.mark.parametrize("who,key,allowed", LEARNS,
                         ids=_ids(LEARNS, 0, 1))
def test_who_learns_subscribers(cell, who, key, allowed):
    """A publisher's matching status reflects the ``... learn ... subscribers`` rules:
    the router answers the two publishers' interests in order, so once the barrier
    publisher matches, the first one's answer has been applied."""
    n = fresh_name()
    key = key.format(n=n)
    probe = Probe()
    cell.subscribe(MONITOR, key, probe)
    cell.subscribe(MONITOR, f"pwmp-test/{n}/**", probe)
    pub = cell.keep(cell[who].declare_publisher(key))
    cell.barrier(who, n)
    assert pub.matching_status.matching is allowed


# ----------------------------------------------------------------- queries, liveliness

QUERIES = [
    # (querier, key): the agent serves status, alarm states and operator commands
    (SCADA, "robots/{n}/agent/status", True),
    (OPERATOR, "robots/{n}/agent/status", True),
    (OPERATOR, "robots/{n}/agent/ack", True),
    (OPERATOR, "robots/{n}/agent/reset", True),
    (SCADA, "robots/{n}/agent/ack", False),
    (SCADA, "robots/{n}/agent/reset", False),
    (ROBOT, "robots/{n}/agent/ack", False),
    (INTRUDER, "robots/{n}/agent/reset", False),
    (OPERATOR, "robots/{n}/alarms/**", False),
    (BRIDGE, "robots/{n}/agent/status", True),
    (BRIDGE, "robots/{n}/agent/ack", True),
    (BRIDGE, "robots/{n}/agent/reset", True),
    (BRIDGE, "robots/{n}/alarms/**", False),
    (MONITOR, "robots/{n}/alarms/**", True),        # the alarm queryable is there
    (SCADA, "robots/{n}/alarms/**", False),
    (SCADA, "robots/{n}/alarms/axis1", False),
    (SCADA, "robots/{n}/**", False),
    (ROBOT, "robots/{n}/agent/status", False),
    (INTRUDER, "robots/{n}/agent/status", False),
]


@network
@pytest.mark.parametrize("querier,key,allowed", QUERIES,
                         ids=_ids(QUERIES, 0, 1))
def test_who_may_query(cell, querier, key, allowed):
    n = fresh_name()
    probe = cell.watch(n)
    barrier = cell.barrier(AGENT, n)
    cell.serve(AGENT, f"robots/{n}/agent/status", f"robots/{n}/agent/status")
    cell.serve(AGENT, f"robots/{n}/alarms/**", f"robots/{n}/alarms/axis1")
    for command in ("ack", "reset"):
        cell.serve(AGENT, f"robots/{n}/agent/{command}", f"robots/{n}/agent/{command}")
    barrier.put(b"")
    assert probe.until(str(barrier.key_expr)) == []   # the router has the queryables
    t0 = time.monotonic()
    replies = list(cell[querier].get(key.format(n=n), timeout=WAIT))
    elapsed = time.monotonic() - t0
    oks = [r.ok for r in replies if r.ok is not None]
    if allowed:
        assert len(oks) == 1 and bytes(oks[0].payload) == b"served"
    else:
        assert replies == []
        assert elapsed < WAIT / 2, "denied at once, not after the query's timeout"


WATCHERS = [(SCADA, True), (OPERATOR, True), (BRIDGE, True), (ROBOT, False),
            (INTRUDER, False)]


def liveliness_seen(session: zenoh.Session, key: str, tries: int = 5) -> bool:
    """Whether a liveliness query lists ``key``. zenoh 1.10.2: a liveliness get from a
    session that has (or had) a liveliness subscriber sometimes ends at once with no
    reply although the token is there (a few % on loopback, without ACL too), so a
    presence is asked up to ``tries`` times; an absence is proved otherwise."""
    seen = False
    for _ in range(tries):
        got = [str(r.ok.key_expr) for r in session.liveliness().get(key, timeout=WAIT)
               if r.ok is not None]
        assert set(got) <= {key}, got
        seen = seen or got == [key]
    return seen


@network
@pytest.mark.parametrize("watcher,allowed", WATCHERS,
                         ids=_ids(WATCHERS, 0))
def test_who_may_watch_agent_liveliness(cell, watcher, allowed):
    n = fresh_name()
    key = f"robots/{n}/agent/alive"
    token = cell[AGENT].liveliness().declare_token(key)
    try:
        # the monitor sees the token: the router has it
        probe = cell.watch(n)
        barrier = cell.barrier(AGENT, n)
        barrier.put(b"")
        assert probe.until(str(barrier.key_expr)) == [(key, "put")]
        assert liveliness_seen(cell[watcher], key) is allowed
        # a liveliness subscriber with history: the router sends the present tokens
        # when it takes the subscriber, before the barrier subscriber after it
        m = fresh_name()
        live = Probe()
        cell.keep(cell[watcher].liveliness().declare_subscriber(
            "robots/*/agent/alive", live.callback(), history=True))
        cell.subscribe(watcher, f"pwmp-test/{m}/**", live)
        mon_barrier = cell.barrier(MONITOR, m)
        mon_barrier.put(b"")
        seen = [k for k in live.until(str(mon_barrier.key_expr)) if k[0] == key]
        assert seen == ([(key, "put")] if allowed else [])
    finally:
        token.undeclare()
    if allowed:                                    # and the token's end
        while (item := live.get()) != (key, "delete"):
            assert item[0] != key, item


# ---------------------------------------------------------------------- the whole path


@network
def test_robot_to_agent_to_scada(cell):
    """The deploy rules alone carry the real data path; publishers see their
    subscribers (the ``learn`` rules) before anything is sent."""
    n = fresh_name()
    agent_in, scada_in = Probe(), Probe()
    cell.subscribe(AGENT, f"robots/{n}/joint_$*", agent_in)
    outputs = [f"robots/{n}/alarms/axis2", f"robots/{n}/residuals",
               f"robots/{n}/localisation"]
    for key in (f"robots/{n}/alarms/**", outputs[1], outputs[2]):
        cell.subscribe(SCADA, key, scada_in)
    inputs = [f"robots/{n}/joint_{k}" for k in ("states", "torques", "samples")]
    for who, keys, probe in ((ROBOT, inputs, agent_in), (AGENT, outputs, scada_in)):
        pubs = [cell.keep(cell[who].declare_publisher(k, congestion_control=BLOCK))
                for k in keys]
        for pub in pubs:
            assert wait_matching(pub), f"{who}: no subscriber of {pub.key_expr}"
        for pub in pubs:
            pub.put(b"x")
        assert [probe.get()[0] for _ in keys] == keys


# ----------------------------------------------------------------------- rule coverage

EXERCISED = {
    # deploy rule id -> the tests above that need it (allowed way); the denied way
    # of each is the same test's rows with another subject or key
    "agent publishes outputs": "who_may_send_what[agent-put-*], "
                               "robot_to_agent_to_scada",
    "agent learns output subscribers": "who_learns_subscribers[agent-*-allowed], "
                                       "robot_to_agent_to_scada",
    "agent serves status and alarm states": "who_may_serve_queries[agent-*-allowed], "
                                            "who_may_query",
    "agent receives queries": "who_may_serve_queries[agent-*-allowed], who_may_query",
    "agent serves operator commands": "who_may_serve_queries[agent-agent/ack-allowed], "
                                      "who_may_query[operator-agent/ack]",
    "agent receives operator commands": "who_may_query[operator-agent/ack], "
                                        "who_may_query[operator-agent/reset]",
    "operators send alarm commands": "who_may_query[operator-agent/ack], "
                                     "who_may_query[operator-agent/reset]",
    "operators receive command replies": "who_may_query[operator-agent/ack]",
    "agent liveliness": "who_may_send_what[agent-token-agent/alive], "
                        "who_may_watch_agent_liveliness",
    "agent subscribes joint data": "who_may_receive_what[agent-joint_$*], "
                                   "robot_to_agent_to_scada",
    "agent receives joint data": "who_may_receive_what[agent-joint_$*], "
                                 "robot_to_agent_to_scada",
    "robots publish joint data": "who_may_send_what[robot-put-joint_*], "
                                 "robot_to_agent_to_scada",
    "robots learn joint subscribers": "who_learns_subscribers[robot-joint_states], "
                                      "robot_to_agent_to_scada",
    "scada subscribes outputs": "who_may_receive_what[scada-*-allowed], "
                                "robot_to_agent_to_scada",
    "scada receives outputs": "who_may_receive_what[scada-*-allowed], "
                              "robot_to_agent_to_scada",
    "scada queries status": "who_may_query[scada-agent/status]",
    "scada receives status": "who_may_query[scada-agent/status]",
    "scada watches agent liveliness": "who_may_watch_agent_liveliness[scada]",
    "scada learns agent liveliness": "who_may_watch_agent_liveliness[scada]",
    # ROS 2 diagnostics
    "agent publishes diagnostics": "who_may_send_what[agent-put-diagnostics]",
    "agent learns diagnostics subscribers": "who_learns_subscribers[agent-diagnostics]",
    "robots subscribe diagnostics": "who_may_receive_what[robot-diagnostics]",
    "robots receive diagnostics": "who_may_receive_what[robot-diagnostics]",
}


def test_every_deploy_rule_is_exercised():
    for path in ROUTER_FILES.values():
        acl = acl_of(zenoh.Config.from_file(str(path)))
        assert {r["id"] for r in acl["rules"]} == set(EXERCISED), path
        assert all(r["permission"] == "allow" for r in acl["rules"])
        used = {rule for p in acl["policies"] for rule in p["rules"]}
        assert used == set(EXERCISED), "a rule in no policy"


# -------------------------------------------------------------------- the agent itself


def _agent_config(cell: Cell, tmp_path: Path, name: str, auth: dict):
    """``deploy/agent.toml`` as parsed by the agent, for one robot ``name`` on this
    cell's usrpwd router: server-only TLS (the router's CA) and ``[zenoh.auth]``."""
    data = tomllib.loads((DEPLOY / "agent.toml").read_text())
    data["robots"] = [{"name": name, "model": "unused.pwmp"}]
    data["zenoh"]["connect"] = [cell.endpoint]
    data["zenoh"]["tls"] = {"root_ca_certificate": str(cell.tls / "ca.pem")}
    data["zenoh"]["auth"] = auth
    return parse_config(data, tmp_path / "agent.toml", tmp_path, check_files=False)


@network
@pytest.mark.parametrize("cell_env", ["usrpwd"], indirect=True)
@pytest.mark.parametrize("source", ["password_file", "password_env"])
def test_agent_runtime_through_the_usrpwd_router(cell, tmp_path, monkeypatch, source):
    """``pwmp agent`` with ``[zenoh.auth]`` (the password from a file or from the
    environment, never from the TOML) connects; a robot's joint data gives an alarm
    that SCADA receives; SCADA's status query is answered, its reload query denied."""
    n = fresh_name()
    if source == "password_file":
        pw_file = tmp_path / "zenoh-password"
        pw_file.write_text(cell.passwords[AGENT] + "\n")
        auth = {"user": AGENT, "password_file": str(pw_file)}
    else:
        monkeypatch.setenv("PWMP_TEST_ZENOH_PASSWORD", cell.passwords[AGENT])
        auth = {"user": AGENT, "password_env": "PWMP_TEST_ZENOH_PASSWORD"}
    cfg = _agent_config(cell, tmp_path, n, auth)
    assert cfg.zenoh.auth is not None and cfg.zenoh.tls is not None
    assert not cfg.zenoh.tls.enable_mtls
    got: queue.Queue = queue.Queue()
    cell.keep(cell[SCADA].declare_subscriber(
        f"robots/{n}/alarms/**",
        lambda s: got.put((str(s.key_expr), msgpack.unpackb(bytes(s.payload))))))
    with zenoh.open(build_zenoh_config(cfg.zenoh)) as session:
        runtime = AgentRuntime(cfg, lambda r, c: ThresholdPipeline()).start(session)
        try:
            for key, pub in runtime.publishers(n).items():
                if "/alarms/" in key:
                    assert wait_matching(pub), key
            # the runtime published every axis' state when SCADA matched
            pub = cell.keep(cell[ROBOT].declare_publisher(f"robots/{n}/joint_samples",
                                                          congestion_control=BLOCK))
            assert wait_matching(pub), "the agent's subscription was not routed"
            tau = np.ones(3)
            tau[1] = 50.0
            pub.put(msgpack.packb({"t": 0.0, "q": [0.0] * 3, "tau": tau.tolist()}))
            while True:     # the states published on matching, then the alarm
                key, msg = got.get(timeout=WAIT)
                if msg.get("type") == "alarm":
                    assert key == f"robots/{n}/alarms/axis2" and msg["kind"] == "active"
                    break
                assert msg.get("type") == "state", msg
            status = list(cell[SCADA].get(f"robots/{n}/agent/status", timeout=WAIT))
            assert len(status) == 1 and status[0].ok is not None
            assert list(cell[SCADA].get(f"robots/{n}/agent/reload", timeout=WAIT)) == []
            assert liveliness_seen(cell[SCADA], f"robots/{n}/agent/alive")
        finally:
            cell.undeclare_all()
            runtime.stop()


@network
@pytest.mark.parametrize("cell_env", ["usrpwd"], indirect=True)
def test_the_scada_bridge_source_through_the_usrpwd_router(cell, tmp_path):
    """The bridges' zenoh side (``AgentSource``) as ``pwmp-bridge`` with the deploy
    rules alone: it learns the agent is alive, syncs from its status, receives the
    alarm and acknowledges it (the agent's reply says so)."""
    from pwmp.agent.bridges.source import AgentSource

    n = fresh_name()
    pw_file = tmp_path / "zenoh-password"
    pw_file.write_text(cell.passwords[AGENT] + "\n")
    cfg = _agent_config(cell, tmp_path, n, {"user": AGENT, "password_file": str(pw_file)})
    changes: queue.Queue = queue.Queue()
    source = AgentSource([n], timeout=WAIT)
    source.add_listener(changes.put)

    def next_change(pred):
        while not pred(change := changes.get(timeout=WAIT)):
            pass
        return change
    with zenoh.open(build_zenoh_config(cfg.zenoh)) as session:
        runtime = AgentRuntime(cfg, lambda r, c: DetectorPipeline()).start(session)
        source.start(cell[BRIDGE])
        try:
            synced = next_change(lambda c: c.what == "status")
            assert synced.view.alive is True and synced.view.n_axes == 3
            pub = cell.keep(cell[ROBOT].declare_publisher(f"robots/{n}/joint_samples",
                                                          congestion_control=BLOCK))
            assert wait_matching(pub)
            pub.put(msgpack.packb({"t": 0.0, "q": [0.0] * 3, "tau": [0.0, 50.0, 0.0]}))
            alarm = next_change(lambda c: c.what == "alarm" and c.axes == (2,))
            assert alarm.view.axis(2).active and not alarm.view.axis(2).acked
            reply = source.command(n, "ack", 2, "alice")
            assert reply["changed"] == [2]
            acked = next_change(lambda c: c.what == "alarm" and c.view.axis(2).acked)
            assert acked.view.axis(2).kind == "acked"
        finally:
            source.stop()
            cell.undeclare_all()
            runtime.stop()


@network
@pytest.mark.parametrize("cell_env", ["usrpwd"], indirect=True)
def test_agent_with_a_wrong_password_cannot_connect(cell, tmp_path):
    pw_file = tmp_path / "zenoh-password"
    pw_file.write_text(secrets.token_urlsafe(18) + "\n")
    cfg = _agent_config(cell, tmp_path, fresh_name(),
                        {"user": AGENT, "password_file": str(pw_file)})
    with pytest.raises(zenoh.ZError):
        zenoh.open(build_zenoh_config(cfg.zenoh)).close()


# -------------------------------------------------------------------- no secret in git

PEM_PRIVATE = re.compile(rb"-----BEGIN [A-Z0-9 ]*PRIVATE KEY-----")
PASSWORD_ASSIGNMENT = re.compile(
    r"""(?ix)\b(password|passwd|pwd|secret|token|api[_-]?key)\b   # not password_file
        \s*["']?\s*[:=]\s*(?!null\b|none\b|false\b|["']{2})\S""")
ENV_SECRET = re.compile(r"(?m)^\s*(export\s+)?[A-Z0-9_]*(PASSWORD|PASSWD|SECRET|TOKEN)"
                        r"[A-Z0-9_]*\s*=\s*\S")
DICTIONARY_LINE = re.compile(
    rf"(?m)^\s*({re.escape(AGENT)}|{re.escape(ROBOT)}|{re.escape(SCADA)}):\S")


def _repository_files() -> list[Path]:
    if shutil.which("git") is None:
        pytest.skip("git not installed")
    p = subprocess.run(["git", "ls-files", "-z", "--cached", "--others",
                        "--exclude-standard"], cwd=ROOT, capture_output=True,
                       timeout=WAIT, check=False)
    if p.returncode != 0:
        pytest.skip(f"not a git work tree: {p.stderr.decode(errors='replace')}")
    files = [ROOT / f for f in p.stdout.decode().split("\0") if f]
    return [f for f in files if f.is_file()]


def test_no_secret_in_the_repository():
    """No PEM private key anywhere; in ``deploy/``, no password-like assignment and no
    ``user:password`` line (the dictionary lives in /etc/pwmp, made on the machine)."""
    files = _repository_files()
    assert any(f.parent == DEPLOY for f in files)
    keys = [f for f in files if f.stat().st_size < 5_000_000
            and PEM_PRIVATE.search(f.read_bytes())]
    assert keys == [], f"private keys in the repository: {keys}"
    found = []
    for f in files:
        if DEPLOY not in f.parents:
            continue
        text = f.read_text(errors="replace")
        for pattern in (PASSWORD_ASSIGNMENT, ENV_SECRET, DICTIONARY_LINE):
            found += [(f.name, m.group(0)) for m in pattern.finditer(text)]
    assert found == [], f"secret-like assignments in deploy/: {found}"
    # every key file the deploy configs name is outside the repository
    for path in ROUTER_FILES.values():
        cfg = zenoh.Config.from_file(str(path))
        tls = json.loads(cfg.get_json("transport/link/tls"))
        named = [v for k, v in tls.items() if k.endswith(("_key", "_certificate"))
                 and isinstance(v, str)]
        usrpwd = json.loads(cfg.get_json("transport/auth/usrpwd"))
        named += [usrpwd["dictionary_file"]] if usrpwd["dictionary_file"] else []
        assert named and all(v.startswith("/etc/pwmp/") for v in named), named


def test_secret_patterns_catch_what_they_should():
    """The scanner itself: it flags a key block and assignments, not file paths."""
    assert PEM_PRIVATE.search(b"-----BEGIN " + b"EC PRIVATE KEY-----")
    assert PEM_PRIVATE.search(b"-----BEGIN " + b"PRIVATE KEY-----")
    for bad in ('password: "hunter2"', "password = s3cret", '"password": "x"',
                "  pwd='x'"):
        assert PASSWORD_ASSIGNMENT.search(bad), bad
    assert ENV_SECRET.search("PWMP_ZENOH_PASSWORD=abc")
    assert ENV_SECRET.search("export API_TOKEN = abc")
    assert not ENV_SECRET.search('password_env = "PWMP_ZENOH_PASSWORD"')
    for ok in ('password_file = "/etc/pwmp/zenoh-password"', "password: null",
               'password_env = "PWMP_ZENOH_PASSWORD"', 'dictionary_file: "/etc/x"',
               "# or the env var named by password_env"):
        assert not PASSWORD_ASSIGNMENT.search(ok), ok
    assert DICTIONARY_LINE.search("scada:abc")
    assert not DICTIONARY_LINE.search('  { id: "scada", usernames: ["scada"] },')
