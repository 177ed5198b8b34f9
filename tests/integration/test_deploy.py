"""deploy/: every file is exercised as far as this machine allows.

- ``agent.toml`` loads with :func:`pwmp.agent.config.load_config`;
- ``zenoh-router.json5`` parses, and a router opened from it on 127.0.0.1 (certificates
  made here) enforces TLS client certificates and the access-control policy: the
  agent's alarm reaches SCADA, SCADA's status query is answered, while a key the agent
  may not publish and an alarm query by SCADA are denied;
- ``pwmp-agent.service`` passes ``systemd-analyze verify`` (else its sections parse);
- ``Dockerfile`` copies only files that exist in the repository.
"""

import configparser
import dataclasses
import json
import queue
import shutil
import subprocess
import sys
from pathlib import Path

import msgpack
import numpy as np
import pytest
import zenoh

from pwmp.agent.config import TlsSettings, load_config
from pwmp.agent.runtime import AgentRuntime, build_zenoh_config

sys.path.insert(0, str(Path(__file__).parent))
import _certs
from conftest import WAIT, ThresholdPipeline, free_port, wait_matching

ROOT = Path(__file__).parents[2]
DEPLOY = ROOT / "deploy"


def test_agent_toml_loads():
    cfg = load_config(DEPLOY / "agent.toml", check_files=False)
    assert [r.name for r in cfg.robots] == ["r1", "r2"]
    assert cfg.zenoh.mode == "client" and cfg.zenoh.connect[0].startswith("tls/")
    assert cfg.zenoh.tls is not None and cfg.zenoh.tls.enable_mtls
    build_zenoh_config(dataclasses.replace(cfg.zenoh, tls=None))  # keys zenoh accepts


def router_json5(cert_dir: Path, port: int) -> str:
    text = (DEPLOY / "zenoh-router.json5").read_text()
    assert "/etc/pwmp/tls/" in text and "tls/0.0.0.0:7447" in text
    return (text.replace("/etc/pwmp/tls/", f"{cert_dir}/")
            .replace("tls/0.0.0.0:7447", f"tls/127.0.0.1:{port}"))


def test_router_config_parses(tmp_path):
    cfg = zenoh.Config.from_json5(router_json5(tmp_path, 7447))
    acl = json.loads(cfg.get_json("access_control"))
    assert acl["enabled"] and acl["default_permission"] == "deny"
    rules = {r["id"] for r in acl["rules"]}
    for policy in acl["policies"]:
        assert set(policy["rules"]) <= rules
    assert {s["id"] for s in acl["subjects"]} == {"agent", "robot", "scada", "operator",
                                                  "bridge"}
    tls = json.loads(cfg.get_json("transport/link/tls"))
    assert tls["enable_mtls"] and tls["root_ca_certificate"] == f"{tmp_path}/ca.pem"


def tls_client(endpoint: str, certs: Path, cn: str) -> zenoh.Config:
    cfg = zenoh.Config()
    cfg.insert_json5("mode", '"client"')
    cfg.insert_json5("connect/endpoints", json.dumps([endpoint]))
    cfg.insert_json5("scouting/multicast/enabled", "false")
    for key, value in (("root_ca_certificate", certs / "ca.pem"),
                       ("connect_certificate", certs / f"{cn}.pem"),
                       ("connect_private_key", certs / f"{cn}.key")):
        cfg.insert_json5(f"transport/link/tls/{key}", json.dumps(str(value)))
    cfg.insert_json5("transport/link/tls/enable_mtls", "true")
    return cfg


@pytest.mark.network
@pytest.mark.skipif(_certs.available() is None,
                    reason="neither cryptography nor openssl available")
def test_tls_router_enforces_the_access_policy(tmp_path):
    certs = _certs.make_certs(tmp_path / "tls")
    port = free_port()
    endpoint = f"tls/127.0.0.1:{port}"
    # the deploy agent.toml, pointed at this router and these certificates
    cfg = load_config(DEPLOY / "agent.toml", check_files=False)
    cfg = dataclasses.replace(cfg, robots=cfg.robots[:1], zenoh=dataclasses.replace(
        cfg.zenoh, connect=(endpoint,), tls=TlsSettings(
            root_ca_certificate=certs / "ca.pem",
            connect_certificate=certs / "pwmp-agent.pem",
            connect_private_key=certs / "pwmp-agent.key", enable_mtls=True)))
    with zenoh.open(zenoh.Config.from_json5(router_json5(certs, port))), \
            zenoh.open(build_zenoh_config(cfg.zenoh)) as agent_s, \
            zenoh.open(tls_client(endpoint, certs, "robot-controller")) as robot, \
            zenoh.open(tls_client(endpoint, certs, "scada")) as scada:
        assert list(scada.info.routers_zid()), "SCADA did not connect over TLS"
        runtime = AgentRuntime(cfg, lambda r, c: ThresholdPipeline()).start(agent_s)
        got: queue.Queue = queue.Queue()
        sub = scada.declare_subscriber("robots/r1/alarms/**",
                                       lambda s: got.put(str(s.key_expr)))
        try:
            for key, pub in runtime.publishers("r1").items():
                if "/alarms/" in key:
                    assert wait_matching(pub), key
            # allowed: robot -> agent (joint data) -> SCADA (alarm)
            pub = robot.declare_publisher("robots/r1/joint_samples",
                                          congestion_control=zenoh.CongestionControl.BLOCK)
            assert wait_matching(pub), "the agent's subscription was not routed"
            tau = np.ones(3)
            tau[1] = 50.0
            pub.put(msgpack.packb({"t": 0.0, "q": [0.0] * 3, "tau": tau.tolist()}))
            assert got.get(timeout=WAIT) == "robots/r1/alarms/axis2"
            # denied: a key outside the agent's outputs, sent before an allowed one on
            # the same link and priority; only the allowed one reaches SCADA
            agent_s.put("robots/r1/alarms/bogus", b"{}")
            agent_s.put("robots/r1/alarms/axis3", b"{}")
            assert got.get(timeout=WAIT) == "robots/r1/alarms/axis3"
            assert got.empty()
            # allowed: SCADA queries status; denied: SCADA queries alarm states
            (reply,) = list(scada.get("robots/r1/agent/status", timeout=WAIT))
            assert reply.ok is not None
            assert list(scada.get("robots/r1/alarms/**", timeout=WAIT)) == []
            pub.undeclare()
        finally:
            sub.undeclare()
            runtime.stop()


@pytest.mark.network
def test_openssl_certificates_also_work_over_tls(tmp_path):
    """The openssl fallback of the certificate helper gives a working mTLS link."""
    if not shutil.which("openssl"):
        pytest.skip("openssl not installed")
    certs = _certs.make_certs(tmp_path / "tls", backend="openssl")
    port = free_port()
    with zenoh.open(zenoh.Config.from_json5(router_json5(certs, port))), \
            zenoh.open(tls_client(f"tls/127.0.0.1:{port}", certs, "scada")) as s:
        assert list(s.info.routers_zid())


def test_systemd_unit():
    unit = (DEPLOY / "pwmp-agent.service").read_text()
    parser = configparser.ConfigParser(strict=False, interpolation=None)
    parser.optionxform = str
    parser.read_string(unit)
    svc = parser["Service"]
    assert svc["Restart"] == "on-failure" and svc["User"] == "pwmp"
    assert svc["EnvironmentFile"] == "/etc/pwmp/pwmp-agent.env"
    assert "${PWMP_CONFIG}" in svc["ExecStart"] and " agent " in svc["ExecStart"]
    env = dict(line.split("=", 1) for line in
               (DEPLOY / "pwmp-agent.env").read_text().splitlines()
               if line.strip() and not line.startswith("#"))
    assert {"PWMP_CONFIG", "PWMP_LOG_LEVEL"} <= set(env)
    assert parser["Install"]["WantedBy"] == "multi-user.target"
    analyze, pwmp = shutil.which("systemd-analyze"), shutil.which("pwmp")
    if analyze is None or pwmp is None:
        return  # the section checks above are what this machine allows
    local = (unit.replace("/opt/pwmp/venv/bin/pwmp", pwmp)
             .replace("/etc/pwmp/pwmp-agent.env", str(DEPLOY / "pwmp-agent.env")))
    path = Path(subprocess.check_output(["mktemp", "-d"], text=True).strip())
    try:
        (path / "pwmp-agent.service").write_text(local)
        p = subprocess.run([analyze, "verify", str(path / "pwmp-agent.service")],
                           capture_output=True, text=True, timeout=WAIT, check=False)
        assert p.returncode == 0, p.stderr
    finally:
        shutil.rmtree(path)


def test_dockerfile_references_repository_files_only():
    lines = [ln.strip() for ln in (DEPLOY / "Dockerfile").read_text().splitlines()]
    code = [ln for ln in lines if ln and not ln.startswith("#")]
    assert code[0] == "FROM python:3.11-slim"
    copies = [ln.split()[1:-1] for ln in code if ln.split()[0] in ("COPY", "ADD")]
    assert copies
    for sources in copies:
        for src in sources:
            assert not src.startswith("--"), "no COPY --from: a single-stage build"
            assert (ROOT / src).exists(), f"Dockerfile copies {src}, not in the repo"
    users = [ln.split()[1] for ln in code if ln.startswith("USER ")]
    assert users and users[-1] not in ("root", "0")
    assert any(ln.startswith("RUN pip install .") for ln in code)
    (entry,) = [ln for ln in code if ln.startswith("ENTRYPOINT")]
    assert json.loads(entry.split(None, 1)[1]) == ["pwmp", "agent"]



def test_loopback_agent_config_runs_without_tls(tmp_path, model_file):
    """deploy/agent-loopback.toml as written (no TLS, the agent is the router on
    127.0.0.1) starts, answers its status on loopback, and stops on SIGINT."""
    import zenoh

    from conftest import STARTUP, Proc, client_config

    port = free_port()
    text = (DEPLOY / "agent-loopback.toml").read_text()
    assert 'listen = ["tcp/127.0.0.1:7447"]' in text and 'model = "../robot.pwmp"' in text
    (tmp_path / "deploy").mkdir()
    cfg = tmp_path / "deploy" / "agent-loopback.toml"
    cfg.write_text(text.replace("127.0.0.1:7447", f"127.0.0.1:{port}"))
    (tmp_path / "robot.pwmp").write_bytes(model_file.read_bytes())
    agent = Proc("agent", "--config", str(cfg))
    try:
        agent.expect("pwmp-agent: ready", STARTUP)
        with zenoh.open(client_config(f"tcp/127.0.0.1:{port}")) as s:
            replies = list(s.get("robots/r1/agent/status", timeout=WAIT))
        assert replies and replies[0].ok is not None
        rc, err = agent.interrupt()
        assert rc == 0, err
    finally:
        agent.kill()
