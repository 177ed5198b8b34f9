"""Layers only point down: a module imports its own layer or those below it.

``core`` (numpy and msgpack only) < ``io`` (recordings from outside: rosbag2, MCAP,
vendor logs) < ``sim`` < ``fit``; ``agent`` stands on ``core`` and ``io``; ``cli`` is
on top. The imports are read with :mod:`ast`, function-level ones
included, so a lazy import that runs up is caught too.
"""

from __future__ import annotations

import ast
import pathlib
import sys

import pytest

#: layer -> the layers it may import (itself included)
ALLOWED = {
    "core": {"core"},
    "io": {"core", "io"},
    "sim": {"core", "io", "sim"},
    "fit": {"core", "io", "sim", "fit"},
    "agent": {"core", "io", "agent"},
    "cli": {"core", "io", "sim", "fit", "agent", "cli"},
}
#: the SCADA bridges' libraries (the ``[scada]`` extra): only ``pwmp.agent.bridges``
#: may import them, so the agent's runtime path never does
BRIDGE_LIBRARIES = {"asyncua", "paho", "prometheus_client"}
#: third-party packages each layer may use beyond the standard library
THIRD_PARTY = {
    "core": {"numpy", "msgpack"},
    # rosbags (pip install 'pwmp[ros]') and pyarrow ('pwmp[logs]', parquet only) are
    # imported inside the functions that need them
    "io": {"numpy", "msgpack", "rosbags", "mcap", "pyarrow"},
    "sim": {"numpy", "msgpack", "pinocchio", "example_robot_data"},
    "fit": {"numpy", "msgpack", "scipy", "sklearn", "threadpoolctl"},
    "agent": {"numpy", "msgpack", "zenoh", "mcap", *BRIDGE_LIBRARIES},
    "cli": None,  # anything declared
}


def _layer(module: str) -> str | None:
    parts = module.split(".")
    if parts[0] != "pwmp" or len(parts) == 1:
        return None
    if parts[1] == "models":
        return parts[2] if len(parts) > 2 and parts[2] in ALLOWED else None
    return parts[1] if parts[1] in ALLOWED else None


def _modules():
    """(module name, path) of every installed pwmp module, from the package mapping."""
    import importlib

    seen = set()
    for prefix in ("pwmp.cli", "pwmp.models", "pwmp.agent"):
        root = pathlib.Path(importlib.import_module(prefix).__file__).parent
        for path in sorted(root.rglob("*.py")):
            parts = [p for p in path.relative_to(root).with_suffix("").parts
                     if p != "__init__"]
            name = ".".join([prefix, *parts])
            if name not in seen:
                seen.add(name)
                yield name, path


def _imports(name: str, path: pathlib.Path):
    tree = ast.parse(path.read_text(), str(path))
    package = name if path.name == "__init__.py" else name.rsplit(".", 1)[0]
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for alias in node.names:
                yield node.lineno, alias.name
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")
                base = base[:len(base) - node.level + 1]
                mod = ".".join([*base, node.module] if node.module else base)
            else:
                mod = node.module
            yield node.lineno, mod
            for alias in node.names:  # `from pwmp.models import fit` imports a package
                yield node.lineno, f"{mod}.{alias.name}"


MODULES = sorted(_modules())


def test_every_layer_has_modules():
    layers = {_layer(n) for n, _ in MODULES}
    assert set(ALLOWED) <= layers


@pytest.mark.parametrize("name,path", MODULES, ids=[n for n, _ in MODULES])
def test_imports_point_down(name, path):
    layer = _layer(name)
    if layer is None:
        return  # pwmp.models: the package docstring and the version
    bad = []
    for line, mod in _imports(name, path):
        top = mod.split(".")[0]
        if top == "pwmp":
            target = _layer(mod)
            if target is not None and target not in ALLOWED[layer]:
                bad.append(f"{path.name}:{line} imports {mod} ({layer} -> {target})")
        elif THIRD_PARTY[layer] is not None and top not in sys.stdlib_module_names \
                and top not in THIRD_PARTY[layer]:
            bad.append(f"{path.name}:{line} imports {top} (not allowed in {layer})")
    assert not bad, "\n".join(bad)


def test_the_boundary_check_sees_a_violation(tmp_path):
    """The checker itself: an upward import in a core module is reported."""
    bad = tmp_path / "bad.py"
    bad.write_text("def f():\n    from pwmp.agent.runtime import AgentRuntime\n")
    found = [m for _, m in _imports("pwmp.models.core.bad", bad)]
    assert "pwmp.agent.runtime" in found
    assert _layer("pwmp.agent.runtime") not in ALLOWED["core"]


def test_no_generic_top_level_package_is_installed():
    """Only ``pwmp`` is importable from the install, not ``models``, ``agent``, ``cli``."""
    import importlib.util

    for generic in ("models", "agent", "cli"):
        spec = importlib.util.find_spec(generic)
        assert spec is None or "pwmp" not in str(spec.origin or spec.submodule_search_locations), generic


def test_pyproject_lists_every_package_folder():
    """A sub-folder with ``__init__.py`` missing from pyproject would not be installed."""
    import tomllib

    root = pathlib.Path(__file__).resolve().parents[1]
    tool = tomllib.loads((root / "pyproject.toml").read_text())["tool"]["setuptools"]
    listed = set(tool["packages"])
    found = set()
    for name, folder in tool["package-dir"].items():
        for init in (root / folder).rglob("__init__.py"):
            rel = init.parent.relative_to(root / folder).parts
            found.add(".".join([name, *rel]))
    assert found == listed


def test_running_from_the_checkout_does_not_shadow_the_install():
    """No folder named ``pwmp`` at the top: ``python -m pytest`` from the checkout puts
    it first on sys.path, where it would hide the installed ``pwmp.models``."""
    root = pathlib.Path(__file__).resolve().parents[1]
    assert not (root / "pwmp").exists()


@pytest.mark.parametrize("name,path", MODULES, ids=[n for n, _ in MODULES])
def test_bridge_libraries_stay_in_the_bridges(name, path):
    if name.startswith("pwmp.agent.bridges"):
        return
    used = {mod.split(".")[0] for _, mod in _imports(name, path)} & BRIDGE_LIBRARIES
    assert not used, f"{name} imports {sorted(used)} (only pwmp.agent.bridges may)"


@pytest.mark.parametrize("module", ["pwmp.agent.runtime", "pwmp.cli.agent", "pwmp.cli"])
def test_the_agent_runtime_path_loads_no_bridge_library(module):
    import subprocess

    code = (f"import sys, {module}; print(','.join(m for m in {sorted(BRIDGE_LIBRARIES)!r}"
            " if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True, timeout=120)
    assert out.stdout.strip() == "", f"{module} imported {out.stdout.strip()}"
