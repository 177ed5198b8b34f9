"""An independent OPC UA client: node-opcua (npm) against the bridge.

asyncua testing asyncua proves less: here node-opcua's client (``node/opcua_client.js``,
``node-opcua-client`` pinned in ``node/package.json``; ``.ci/run`` installs it when npm
is there) subscribes to the Server's events, gets a latched, unacknowledged alarm with
ConditionRefresh, is refused a stale EventId (BadEventIdUnknown), acknowledges with a
comment, and sees the AckedState event; the agent's status agrees; then AddComment,
Disable (its event not retained, a second Disable refused) and Enable. Skipped cleanly
without node or the npm package.
"""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

pytest.importorskip("asyncua")
pytest.importorskip("cryptography")

import zenoh  # noqa: E402

from pwmp.agent.bridges.config import OpcUaSettings  # noqa: E402
from pwmp.agent.bridges.opcua import OpcUaBridge  # noqa: E402
from pwmp.agent.bridges.opcua_security import PasswordUserManager, read_users  # noqa: E402
from pwmp.agent.bridges.source import AgentSource  # noqa: E402

HERE = Path(__file__).parent
sys.path.insert(0, str(HERE))
from _bridges import (  # noqa: E402
    CLIENT_URI,
    BridgeThread,
    agent_status,
    detector_agent,
    make_pki,
    outputs_matched,
    put_axis2,
    status_until,
)
from conftest import WAIT, client_config, free_port  # noqa: E402

pytestmark = pytest.mark.network
NODE = shutil.which("node")
CLIENT_JS = HERE / "node" / "opcua_client.js"


def test_node_opcua_client_refreshes_and_acknowledges(router_endpoint, client, tmp_path):
    if NODE is None:
        pytest.skip("node is not installed")
    if not (HERE / "node" / "node_modules" / "node-opcua-client").is_dir():
        pytest.skip("node-opcua-client is not installed (npm install --prefix "
                    "tests/integration/node)")
    pki = make_pki(tmp_path / "pki")
    runtime, agent_session = detector_agent(router_endpoint, "n1")
    bridge_session = zenoh.open(client_config(router_endpoint))
    url = f"opc.tcp://127.0.0.1:{free_port()}/pwmp"
    settings = OpcUaSettings(endpoint=url, policies=("NoSecurity",),
                             certificate=pki.server_cert, private_key=pki.server_key,
                             trust=pki.trust, users_file=pki.users)
    source = AgentSource(["n1"], timeout=WAIT)
    thread = BridgeThread(OpcUaBridge(source, settings,
                                      PasswordUserManager(read_users(pki.users))),
                          bridge_session).start()
    try:
        outputs_matched(runtime, "n1")                  # the bridge's subscribers
        put_axis2(client, "n1", [0.0, 20.0, 0.0])       # active, then latched

        status_until(client, "n1", lambda s: s["axes"][1]["latched"])
        thread.settled()
        p = subprocess.run([NODE, str(CLIENT_JS), url, "alice", pki.passwords["alice"],
                            "n1/axis2", "seen from node-opcua", str(pki.client_cert),
                            str(pki.client_key), CLIENT_URI],
                           capture_output=True, text=True, timeout=60)
        steps = {s["step"]: s for s in map(json.loads, [ln for ln in p.stdout.splitlines()
                                                     if ln.startswith("{")])}
        assert p.returncode == 0, (p.stdout, p.stderr[-2000:])
        assert steps["refresh"]["status"] == "Good"
        cond = steps["condition"]
        assert cond["active"] is False and cond["acked"] is False and cond["retain"]
        assert "latched" in cond["message"]
        assert steps["stale"]["status"] == "BadEventIdUnknown"
        assert steps["ack"]["status"] == "Good"
        assert steps["acked"] == {"step": "acked", "comment": "seen from node-opcua",
                                  "user": "alice", "retain": True}
        assert agent_status(client, "n1")["axes"][1]["acked"] is True
        assert steps["comment"] == {"step": "comment", "status": "Good", "user": "alice"}
        assert steps["disable"] == {"step": "disable", "status": "Good", "retain": False,
                                    "again": "BadConditionAlreadyDisabled"}
        assert steps["enable"] == {"step": "enable", "status": "Good", "retain": True,
                                   "acked": True}           # latched, acknowledged
    finally:
        thread.stop()
        bridge_session.close()
        runtime.stop()
        agent_session.close()
