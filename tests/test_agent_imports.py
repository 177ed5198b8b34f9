"""The agent's runtime path stays light: numpy, msgpack, zenoh — no scikit-learn/scipy."""

import subprocess
import sys

import pytest

HEAVY = ("sklearn", "scipy", "matplotlib")


@pytest.mark.parametrize("module", ["pwmp.models.core.pipeline", "pwmp.agent.runtime", "pwmp.cli.agent",
                                    "pwmp.models.core.modelfile"])
def test_agent_path_imports_no_heavy_packages(module):
    code = (f"import sys, {module}; "
            f"print(','.join(m for m in {HEAVY!r} if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True, timeout=120)
    assert out.stdout.strip() == "", f"{module} imported {out.stdout.strip()}"
