"""pwmp.models: learn normality offline, on a shared core.

Implicit piece-wise sparse polynomial residual generators (Alamir & Clavel): features
x = (q, q̇, q̈) (eq. 7), a set of sparse polynomials per axis fitted by Algorithm 1, the
residual e = min_k |τ − P_k(x)| (eq. 5) and the alarm threshold η of eq. (2).
``core`` holds what the offline and online paths share, ``sim`` the simulators,
``fit`` the learning.

Layers, each importing only those below it (``tests/test_layers.py`` reads the imports):
``pwmp.models.core`` (numpy and msgpack only) < ``pwmp.models.sim`` < ``pwmp.models.fit``;
``pwmp.agent`` stands on the core alone; ``pwmp.cli`` is on top (docs/layout.md).
"""

from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("pwmp")  # one source: pyproject.toml
except PackageNotFoundError:  # pragma: no cover - imported without being installed
    __version__ = "0+unknown"
