"""Every benchmark script still imports: a rename in the package breaks them at once
(the zoo benchmark imported a removed name and nothing said so until it was run)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

BENCH = Path(__file__).resolve().parents[1] / "benchmarks"
SCRIPTS = sorted(p.stem for p in BENCH.glob("*.py"))


@pytest.mark.parametrize("name", SCRIPTS)
def test_benchmark_imports(name):
    code = f"import sys; sys.path.insert(0, {str(BENCH)!r}); import {name}"
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                       timeout=120, cwd=BENCH)
    if p.returncode and "No module named 'torch'" in p.stderr:
        pytest.skip("torch is the bench extra's")
    assert p.returncode == 0, p.stderr.strip().splitlines()[-1:]
