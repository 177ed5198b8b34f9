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
