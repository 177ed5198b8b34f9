"""Serial arms from real inertial data: Pinocchio's inverse dynamics on URDFs.

The URDFs are those shipped by ``example-robot-data`` (optional extra ``[zoo]``). The
6.x wheels install them under the cmeel prefix
(``site-packages/cmeel.prefix/share/example-robot-data/robots``) and may have no Python
module, so :func:`robots_dir` looks in the distribution's files, then the module, then
the prefix. Rigid-body torques come from ``pinocchio.rnea`` (every row, batched by
``rneaInParallel`` on one thread, a few µs a row);
no dynamics is written here. Per robot the link masses and inertias are perturbed (the
model the robot *is*, not the URDF's nominal one) and a tool and payload are added to
the last link as point-like spheres; see ``docs/zoo.md``.
"""

from __future__ import annotations

import importlib.metadata
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from pwmp.models.core.errors import PwmpError

#: Arm kinds: URDF path under the robots folder, and the joints kept (the rest locked).
ARMS: dict[str, tuple[str, int]] = {
    "ur3": ("ur_description/urdf/ur3_robot.urdf", 6),
    "ur5": ("ur_description/urdf/ur5_robot.urdf", 6),
    "ur10": ("ur_description/urdf/ur10_robot.urdf", 6),
    "panda": ("panda_description/urdf/panda.urdf", 7),
    "xarm7": ("xarm_description/urdf/xarm7.urdf", 7),
}
_SUB = Path("share") / "example-robot-data" / "robots"


class ZooUnavailable(PwmpError):
    """An arm of the zoo needs pinocchio and example-robot-data (``pip install pwmp[zoo]``)."""


def robots_dir() -> Path:
    """The ``robots`` folder of example-robot-data, wherever the install put it."""
    try:
        dist = importlib.metadata.distribution("example-robot-data")
        for f in dist.files or ():
            parts = Path(str(f)).parts
            if "robots" in parts and str(f).endswith(".urdf"):
                root = Path(str(dist.locate_file(f)))
                while root.name != "robots":
                    root = root.parent
                return root
    except importlib.metadata.PackageNotFoundError:
        pass
    try:  # older wheels: the module knows its path
        import example_robot_data  # noqa: F401
        from example_robot_data.path import EXAMPLE_ROBOT_DATA_MODEL_DIR
        return Path(EXAMPLE_ROBOT_DATA_MODEL_DIR)
    except ImportError:
        pass
    for prefix in (Path(sys.prefix) / "cmeel.prefix", Path(sys.prefix)):
        if (prefix / _SUB).is_dir():
            return prefix / _SUB
    raise ZooUnavailable("example-robot-data is not installed: the arms of the zoo "
                         "need `pip install 'pwmp[zoo]'`")


def _pin():
    try:
        import pinocchio
    except ImportError:
        raise ZooUnavailable("pinocchio is not installed: the arms of the zoo need "
                             "`pip install 'pwmp[zoo]'`") from None
    return pinocchio


def urdf_path(kind: str) -> Path:
    """The URDF of an arm kind in example-robot-data (its first ``ARMS[kind][1]``
    movable joints are the arm's axes)."""
    if kind not in ARMS:
        raise PwmpError(f"unknown arm {kind!r}; expected one of {', '.join(ARMS)}")
    path = robots_dir() / ARMS[kind][0]
    if not path.is_file():
        raise ZooUnavailable(f"{path}: URDF of {kind} not found in example-robot-data")
    return path


def load_arm(kind: str):
    """Pinocchio model of an arm kind, reduced to its first ``ARMS[kind][1]`` joints."""
    path = urdf_path(kind)
    pin = _pin()
    n_keep = ARMS[kind][1]
    model = pin.buildModelFromUrdf(str(path))
    lock = list(range(n_keep + 1, model.njoints))
    if lock:
        model = pin.buildReducedModel(model, lock, pin.neutral(model))
    if model.nq != n_keep or model.nv != n_keep:
        raise ZooUnavailable(f"{kind}: expected {n_keep} revolute joints, "
                             f"got nq={model.nq}, nv={model.nv}")
    return model


@dataclass(frozen=True)
class Tool:
    """A tool on the flange: point-like sphere of ``mass`` (kg), radius ``radius`` (m),
    centre ``offset`` (m) along the last joint's z axis."""

    mass: float
    offset: float
    radius: float = 0.03


class ArmDynamics:
    """Rigid-body inverse dynamics of one arm (Pinocchio), mass-perturbed, with tools.

    Parameters
    ----------
    kind : str
        A key of :data:`ARMS`.
    mass_scale : array_like of n_axes floats
        Factor on the mass and rotational inertia of each moving link (1 = the URDF).
    tools : sequence of Tool
        The tools this robot carries (index = the ``tool`` context); a payload of mass
        ``mp`` is a sphere at ``tools[tool].offset + payload_offset``.
    payload_offset : float
        Distance (m) of the payload's centre beyond the tool's.
    """

    #: batch the rows through ``rneaInParallel`` (False: one ``rnea`` call per row, the
    #: baseline of ``benchmarks/zoo_speed.py``; the same torques)
    batched = True

    def __init__(self, kind: str, mass_scale, tools=(Tool(0.0, 0.0),),
                 payload_offset: float = 0.05):
        pin = _pin()
        self.kind = kind
        self._pin = pin
        self._base = load_arm(kind)
        self.n_axes = self._base.nv
        scale = np.asarray(mass_scale, dtype=float).reshape(-1)
        if scale.shape != (self.n_axes,) or not np.all(scale > 0):
            raise PwmpError(f"mass_scale must be {self.n_axes} positive factors")
        for j in range(1, self._base.njoints):
            I0 = self._base.inertias[j]
            self._base.inertias[j] = pin.Inertia(I0.mass * scale[j - 1], I0.lever,
                                                 I0.inertia * scale[j - 1])
        self.tools = tuple(tools)
        self.payload_offset = float(payload_offset)
        self._models: dict = {}
        self._pools: dict = {}
        self.lower = np.asarray(self._base.lowerPositionLimit, dtype=float)
        self.upper = np.asarray(self._base.upperPositionLimit, dtype=float)
        self.v_limit = np.asarray(self._base.velocityLimit, dtype=float)
        self.effort = np.asarray(self._base.effortLimit, dtype=float)

    def _model(self, payload_kg: float, tool: int):
        key = (round(float(payload_kg), 9), int(tool))
        if key not in self._models:
            pin = self._pin
            m = self._base.copy()
            t = self.tools[int(tool)]
            last = m.njoints - 1
            for mass, z, r in ((t.mass, t.offset, t.radius),
                               (key[0], t.offset + self.payload_offset, 0.04)):
                if mass > 0:
                    sphere = pin.Inertia.FromSphere(mass, r)
                    place = pin.SE3(np.eye(3), np.array([0.0, 0.0, z]))
                    m.inertias[last] = m.inertias[last] + place.act(sphere)
            self._models[key] = (m, m.createData())
        return self._models[key]

    def rigid_torque(self, q, qd, qdd, payload_kg=0.0, tool=0) -> np.ndarray:
        """τ = M(q)q̈ + C(q, q̇)q̇ + g(q) of the arm with that tool and payload (n, n_axes).

        ``payload_kg`` and ``tool`` are scalars or one value per row; rows are grouped by
        (payload, tool) and each group runs ``pinocchio.rnea`` on every row, batched by
        ``rneaInParallel`` (one thread: the same rnea per column, bit-identical to the
        row loop, tested) where the install has it.
        """
        q, qd, qdd = (np.atleast_2d(np.asarray(a, dtype=float)) for a in (q, qd, qdd))
        n = q.shape[0]
        pay = np.broadcast_to(np.asarray(payload_kg, dtype=float), (n,))
        tl = np.broadcast_to(np.asarray(tool, dtype=np.int64), (n,))
        out = np.empty_like(q)
        for p, t, rows in _groups(pay, tl):
            model, data = self._model(p, t)
            out[rows] = self._rnea_rows(model, data, q[rows], qd[rows], qdd[rows])
        return out

    def _rnea_rows(self, model, data, q, qd, qdd) -> np.ndarray:
        """``rnea`` of every row of (q, q̇, q̈) of one model: (k, n_axes)."""
        pin = self._pin
        if self.batched and hasattr(pin, "rneaInParallel") and q.shape[0] > 1:
            pool = self._pools.get(id(model))
            if pool is None:
                pool = self._pools[id(model)] = pin.ModelPool(model, 1)
            tau = np.zeros((q.shape[1], q.shape[0]), order="F")
            # (nq, batch) column-major: the transposes of C-ordered row blocks
            pin.rneaInParallel(1, pool, np.asfortranarray(q.T), np.asfortranarray(qd.T),
                               np.asfortranarray(qdd.T), tau)
            return tau.T
        rnea = pin.rnea
        return np.array([rnea(model, data, a, b, c) for a, b, c in zip(q, qd, qdd)]
                        ).reshape(q.shape)


def _groups(pay: np.ndarray, tool: np.ndarray):
    """(payload, tool, row indices) of each distinct pair, in sorted order (a 1-D
    unique per column: ``np.unique(axis=0)`` sorts the rows as bytes, slowly)."""
    if pay.size and (pay == pay[0]).all() and (tool == tool[0]).all():
        return [(float(pay[0]), int(tool[0]), slice(None))]
    up, ip = np.unique(pay, return_inverse=True)
    ut, it = np.unique(tool, return_inverse=True)
    code = ip.reshape(-1) * ut.size + it.reshape(-1)
    order = np.argsort(code, kind="stable")
    cuts = np.flatnonzero(np.diff(code[order])) + 1
    return [(float(up[code[g[0]] // ut.size]), int(ut[code[g[0]] % ut.size]), g)
            for g in np.split(order, cuts)]
