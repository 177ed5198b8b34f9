"""Every verb fails in one line with a documented exit code, never a traceback.

Connection refused, a port in use, a missing folder, an unknown option; and a client
started before its router waits for it (bounded ``--wait``) instead of failing.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest
import zenoh

sys.path.insert(0, str(Path(__file__).parent))
from conftest import STARTUP, WAIT, Proc, free_port, router_config  # noqa: E402

pytestmark = pytest.mark.network

PWMP = [sys.executable, "-m", "pwmp.cli"]


def _pwmp(*argv: str, timeout: float = 60.0) -> subprocess.CompletedProcess:
    return subprocess.run([*PWMP, *argv], capture_output=True, text=True,
                          timeout=timeout, stdin=subprocess.DEVNULL)


def _one_line_failure(p: subprocess.CompletedProcess, verb: str, code: int) -> str:
    assert p.returncode == code, (p.returncode, p.stderr)
    assert "Traceback" not in p.stderr, p.stderr
    last = p.stderr.strip().splitlines()[-1]
    assert last.startswith(f"pwmp {verb}: "), p.stderr
    return last


def _nothing_at() -> str:
    return f"tcp/127.0.0.1:{free_port()}"


def test_alarm_without_router_is_exit_3_in_one_line():
    p = _pwmp("alarm", "ack", "--robot", "r1", "--axis", "1", "--wait", "0",
              "--connect", _nothing_at())
    line = _one_line_failure(p, "alarm", 3)
    assert "cannot open the zenoh session" in line and " at /" not in line  # no Rust source location
    assert len(p.stderr.strip().splitlines()) == 1


def test_replay_without_router_waits_then_fails_in_one_line(tmp_path):
    from pwmp.models.core.recording import save_recording
    from pwmp.models.sim.simulate import simulate

    csv = tmp_path / "r.csv"
    save_recording(simulate(1, 1.0, seed=1), csv)
    p = _pwmp("replay", str(csv), "--robot", "r1", "--wait", "1",
              "--connect", _nothing_at())
    line = _one_line_failure(p, "replay", 3)
    assert "cannot open the zenoh session" in line
    lines = p.stderr.strip().splitlines()
    assert len(lines) == 2 and "waiting up to 1 s" in lines[0], p.stderr


def test_record_into_missing_folder_is_bad_input_before_any_network(tmp_path):
    missing = tmp_path / "no" / "such" / "x.mcap"
    p = _pwmp("record", str(missing), "--robot", "r1", "--duration", "1",
              "--connect", _nothing_at())
    line = _one_line_failure(p, "record", 2)
    assert str(missing) in line and "No such file" in line
    assert not missing.parent.exists()


def test_agent_on_a_busy_port_is_exit_3_in_one_line(model_file):
    endpoint = _nothing_at()
    with zenoh.open(router_config(endpoint)):  # the port is taken by this router
        p = _pwmp("agent", "--model", str(model_file), "--robot", "r1",
                  "--mode", "router", "--listen", endpoint)
    line = _one_line_failure(p, "agent", 3)
    assert "cannot open the zenoh session" in line


def test_unknown_option_shows_the_verbs_usage():
    p = _pwmp("fit", "x.csv", "-o", "x.pwmp", "--thresh", "0.3")
    assert p.returncode == 2
    assert "usage: pwmp fit" in p.stderr and "unrecognized arguments: --thresh" in p.stderr


def test_record_waits_for_a_router_started_after_it(tmp_path):
    """``record &`` before the router: it waits (one progress line), then records."""
    endpoint = _nothing_at()
    out = tmp_path / "late.mcap"
    proc = Proc("record", str(out), "--robot", "r1", "--wait", str(WAIT),
                "--connect", endpoint)
    try:
        proc.expect("waiting up to", STARTUP)      # bounded: a silent record fails, never hangs
        with zenoh.open(router_config(endpoint)):
            proc.expect("pwmp-record: ready")
            rc, err = proc.interrupt()
            assert rc == 0, err
    finally:
        proc.kill()
    assert out.exists() and os.path.getsize(out) > 0
