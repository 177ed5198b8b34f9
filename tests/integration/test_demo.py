"""``pwmp demo`` end to end in a subprocess, small sizes, bounded by a timeout."""

import os
import subprocess
import sys
from pathlib import Path

import pytest

pytestmark = pytest.mark.network

ROOT = Path(__file__).parents[2]
SMALL = ["--train", "4", "--test", "3", "--duration", "20", "--degree", "2"]


def demo(*argv, tmp_path):
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(
        [str(ROOT), os.environ.get("PYTHONPATH", "")]))
    return subprocess.run([sys.executable, "-m", "pwmp.cli", "demo", *SMALL,
                           "--out", str(tmp_path), *argv],
                          capture_output=True, text=True, timeout=120, env=env,
                          check=False)


def test_demo_runs_the_bus_and_prints_the_summary(tmp_path):
    p = demo("--speed", "50", tmp_path=tmp_path)
    assert p.returncode == 0, p.stderr[-3000:]
    out = p.stdout
    assert "alarms and localisation as they arrive on the bus:" in out
    assert "summary (alarms seen on the bus):" in out
    assert "faults injected: 3, seen:" in out
    assert "processed by the agent, 0 lost" in out
    assert "zenoh router on tcp/127.0.0.1:" in p.stderr
    assert (tmp_path / "model.pwmp").is_file()


def test_demo_offline_skips_the_bus(tmp_path):
    p = demo("--offline", tmp_path=tmp_path)
    assert p.returncode == 0, p.stderr[-3000:]
    assert "alarm interval(s) on" in p.stdout
    assert "summary (alarms seen on the bus)" not in p.stdout
    assert "[4/4]" in p.stderr and "[5/" not in p.stderr


def test_live_demo_with_an_unmonitored_axis():
    """The bus half of the demo on a model whose axis 4 has no polynomial (the schema-1
    fixture of tests/data): it ends with its summary (it raised KeyError on that axis'
    missing metric), every sample processed, axis 4 never in alarm, the fault seen."""
    import io

    import numpy as np

    from pwmp.agent.demo_live import Fault, live_demo
    from pwmp.models.sim.faults import inject_fault
    from pwmp.models.sim.simulate import simulate

    model = ROOT / "tests" / "data" / "model_schema1.pwmp"
    rec = inject_fault(simulate(2, 6.0, seed=22), "bias", 1, 1.0, 2.0, 5.0)
    rows = np.flatnonzero(rec.fault)
    out = io.StringIO()
    summary = live_demo(model, rec, [Fault("bias", 1, int(rows[0]), int(rows[-1]))],
                        speed=50.0, say=lambda s: None, out=out)
    assert summary["status"]["processed"] == rec.n_samples
    assert summary["intervals"] and all(iv["axis"] != 4 for iv in summary["intervals"])
    assert summary["faults"][0]["seen"] and summary["faults"][0]["alarm_axis"] == 1


def test_the_demo_router_moves_to_another_port_when_its_port_is_taken(monkeypatch):
    """free_port releases the port before zenoh binds it: a port another process took
    in between is retried on a new one, not a failed demo."""
    import socket

    import zenoh

    from pwmp.agent import demo_live

    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        busy = taken.getsockname()[1]
        ports = iter([busy, demo_live.free_port()])
        monkeypatch.setattr(demo_live, "free_port", lambda: next(ports))
        router, port = demo_live.open_loopback_router()
        with router:
            assert port != busy
            with socket.create_connection(("127.0.0.1", port), timeout=5):
                pass                       # the router listens on the new port
        monkeypatch.setattr(demo_live, "free_port", lambda: busy)
        with pytest.raises(zenoh.ZError):  # every attempt on a taken port: the error
            demo_live.open_loopback_router(attempts=2)
