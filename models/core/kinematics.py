"""Serial kinematic chains read from a URDF (numpy and :mod:`xml.etree` only).

A :class:`SerialChain` holds what the joint-torque regressor
(:mod:`pwmp.models.core.regressor`) needs of an arm: for each of its n axes the fixed
placement of the joint frame relative to the previous axis' frame (fixed joints and
movable joints that are not axes folded in at q = 0, as Pinocchio's reduced model at
its neutral configuration does), the unit joint axis in the joint frame, the joint
kind and limits, and the gravity vector of the base frame. Frames are the URDF joint
frames (child link frames), so inertial parameters expressed in them are Pinocchio's.
It is plain data (:meth:`SerialChain.to_dict`): a model file holds its chain, not a
path to the URDF.
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from pwmp.models.core.errors import PwmpError

__all__ = ["SerialChain", "rpy_matrix"]

_MOVABLE = {"revolute": "R", "continuous": "R", "prismatic": "P"}
_REFUSED = {"floating", "planar"}


def rpy_matrix(rpy) -> np.ndarray:
    """URDF roll-pitch-yaw rotation R = Rz(yaw) · Ry(pitch) · Rx(roll)."""
    r, p, y = (float(v) for v in rpy)
    cr, sr, cp, sp = np.cos(r), np.sin(r), np.cos(p), np.sin(p)
    cy, sy = np.cos(y), np.sin(y)
    return np.array([[cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
                     [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
                     [-sp, cp * sr, cp * cr]])


def _floats(text: str | None, n: int, what: str) -> np.ndarray:
    try:
        v = np.array([float(t) for t in (text or "").split()], dtype=float)
    except ValueError:
        v = np.empty(0)
    if v.shape != (n,) or not np.all(np.isfinite(v)):
        raise PwmpError(f"{what}: expected {n} numbers, got {text!r}")
    return v


@dataclass(frozen=True)
class _Joint:
    name: str
    type: str
    parent: str
    child: str
    R: np.ndarray
    p: np.ndarray
    axis: np.ndarray
    lower: float
    upper: float
    mimic: bool


def _parse(path: Path) -> tuple[dict[str, _Joint], list[str]]:
    """Top-level joints of a URDF by name, and its link names."""
    if not path.is_file():
        raise PwmpError(f"{path}: URDF not found")
    try:
        root = ET.parse(path).getroot()
    except ET.ParseError as exc:
        raise PwmpError(f"{path}: not a readable URDF ({exc})") from None
    links = [e.get("name") for e in root.findall("link")]
    joints = {}
    for e in root.findall("joint"):
        name, kind = e.get("name"), e.get("type")
        par, chi = e.find("parent"), e.find("child")
        if name is None or kind is None or par is None or chi is None:
            raise PwmpError(f"{path}: joint {name!r} lacks a name, type, parent or "
                            "child")
        org = e.find("origin")
        xyz = _floats(org.get("xyz", "0 0 0") if org is not None else "0 0 0", 3,
                      f"{path}: joint {name} origin xyz")
        rpy = _floats(org.get("rpy", "0 0 0") if org is not None else "0 0 0", 3,
                      f"{path}: joint {name} origin rpy")
        ax = e.find("axis")
        axis = _floats(ax.get("xyz", "1 0 0") if ax is not None else "1 0 0", 3,
                       f"{path}: joint {name} axis")
        lim = e.find("limit")
        lo = float(lim.get("lower", "nan")) if lim is not None else np.nan
        hi = float(lim.get("upper", "nan")) if lim is not None else np.nan
        joints[name] = _Joint(name, kind, par.get("link"), chi.get("link"),
                              rpy_matrix(rpy), xyz, axis, lo, hi,
                              e.find("mimic") is not None)
    return joints, links


def _path_joints(path: Path, joints: dict[str, _Joint], links: list[str],
                 names, n_axes) -> list[_Joint]:
    """The joints from the root link to the last axis, in order."""
    children = {j.child for j in joints.values()}
    roots = [ln for ln in links if ln not in children]
    if len(roots) != 1:
        raise PwmpError(f"{path}: expected one root link, found {len(roots)}")
    by_parent: dict[str, list[_Joint]] = {}
    for j in joints.values():
        by_parent.setdefault(j.parent, []).append(j)
    if names is not None:
        names = list(names)
        if n_axes is not None and len(names) != n_axes:
            raise PwmpError(f"{path}: {len(names)} joints named for {n_axes} axes")
        missing = [n for n in names if n not in joints]
        if missing:
            raise PwmpError(f"{path}: no joint named {missing[0]!r}")
        parent_of = {j.child: j for j in joints.values()}
        chain, link = [], joints[names[-1]].child
        while link in parent_of:
            chain.append(parent_of[link])
            link = parent_of[link].parent
        chain.reverse()
        on_path = [j.name for j in chain]
        order = [on_path.index(n) if n in on_path else -1 for n in names]
        if -1 in order or order != sorted(order) or len(set(names)) != len(names):
            raise PwmpError(f"{path}: joints {names} are not in order along one chain "
                            "from the root")
        return chain

    def movable_below(link: str) -> bool:
        return any(j.type != "fixed" or movable_below(j.child)
                   for j in by_parent.get(link, ()))

    chain, link, n_mov = [], roots[0], 0
    while n_axes is None or n_mov < n_axes:
        nxt = [j for j in by_parent.get(link, ())
               if j.type != "fixed" or movable_below(j.child)]
        if not nxt:
            break
        if len(nxt) > 1:
            if n_axes is None:
                break
            raise PwmpError(f"{path}: the chain branches at link {link!r} after "
                            f"{n_mov} movable joints; name the axes with joints=[...]")
        chain.append(nxt[0])
        link = nxt[0].child
        n_mov += nxt[0].type != "fixed"
    if n_axes is not None and n_mov < n_axes:
        raise PwmpError(f"{path}: only {n_mov} movable joints along the chain, "
                        f"{n_axes} axes asked for")
    return chain


@dataclass(frozen=True, eq=False)
class SerialChain:
    """The first n movable joints of an arm (see the module docstring).

    Attributes
    ----------
    names : tuple of str, the joint names
    kinds : str, "R" (revolute/continuous) or "P" (prismatic) per axis
    rotations : ndarray (n, 3, 3), R_i: joint frame i at q_i = 0 in frame i−1
    translations : ndarray (n, 3), p_i: its origin in frame i−1 (frame 0: the root link)
    axes : ndarray (n, 3), unit joint axis in frame i
    lower, upper : ndarray (n,), position limits (±π where the URDF gives none)
    gravity : ndarray (3,), gravity acceleration in the base frame
    """

    names: tuple
    kinds: str
    rotations: np.ndarray
    translations: np.ndarray
    axes: np.ndarray
    lower: np.ndarray
    upper: np.ndarray
    gravity: np.ndarray = field(default_factory=lambda: np.array([0.0, 0.0, -9.81]))

    @property
    def n(self) -> int:
        return len(self.names)

    @classmethod
    def from_urdf(cls, path, joints=None, n_axes=None,
                  gravity=(0.0, 0.0, -9.81)) -> SerialChain:
        """Chain of a URDF file: the joints named in ``joints`` (in order along one
        chain from the root), else the movable joints from the root, the first
        ``n_axes`` of them (all up to the first branch when None)."""
        path = Path(path)
        table, links = _parse(path)
        chain = _path_joints(path, table, links, joints, n_axes)
        wanted = set(joints) if joints is not None else None
        R, p = np.eye(3), np.zeros(3)
        out = {k: [] for k in ("names", "kinds", "R", "p", "axes", "lower", "upper")}
        for j in chain:
            if j.type in _REFUSED or j.type not in (*_MOVABLE, "fixed"):
                raise PwmpError(f"{path}: joint {j.name} of type {j.type!r} in the "
                                "chain")
            if j.mimic and (wanted is None or j.name in wanted):
                raise PwmpError(f"{path}: joint {j.name} is a mimic joint")
            p, R = p + R @ j.p, R @ j.R     # compose the fixed placement
            is_axis = j.type in _MOVABLE and (wanted is None or j.name in wanted)
            if not is_axis:
                continue                      # rigid: locked at q = 0
            norm = float(np.linalg.norm(j.axis))
            if not norm > 1e-12:
                raise PwmpError(f"{path}: joint {j.name} has an axis of zero length")
            lo, hi = (j.lower, j.upper) if j.type != "continuous" else (np.nan, np.nan)
            out["names"].append(j.name)
            out["kinds"].append(_MOVABLE[j.type])
            out["R"].append(R)
            out["p"].append(p)
            out["axes"].append(j.axis / norm)
            out["lower"].append(lo if np.isfinite(lo) else -np.pi)
            out["upper"].append(hi if np.isfinite(hi) else np.pi)
            R, p = np.eye(3), np.zeros(3)
        if not out["names"]:
            raise PwmpError(f"{path}: no movable joint along the chain")
        return cls(tuple(out["names"]), "".join(out["kinds"]), np.array(out["R"]),
                   np.array(out["p"]), np.array(out["axes"]), np.array(out["lower"]),
                   np.array(out["upper"]), np.asarray(gravity, dtype=float))

    def to_dict(self) -> dict:
        """Plain lists (msgpack-able)."""
        return {"names": list(self.names), "kinds": self.kinds,
                "rotations": self.rotations.tolist(),
                "translations": self.translations.tolist(), "axes": self.axes.tolist(),
                "lower": self.lower.tolist(), "upper": self.upper.tolist(),
                "gravity": self.gravity.tolist()}

    @classmethod
    def from_dict(cls, d: dict) -> SerialChain:
        try:
            n = len(d["names"])
            chain = cls(tuple(str(s) for s in d["names"]), str(d["kinds"]),
                        np.asarray(d["rotations"], dtype=float).reshape(n, 3, 3),
                        np.asarray(d["translations"], dtype=float).reshape(n, 3),
                        np.asarray(d["axes"], dtype=float).reshape(n, 3),
                        np.asarray(d["lower"], dtype=float).reshape(n),
                        np.asarray(d["upper"], dtype=float).reshape(n),
                        np.asarray(d["gravity"], dtype=float).reshape(3))
        except (KeyError, TypeError, ValueError) as exc:
            raise PwmpError(f"not a serial chain ({exc})") from None
        if len(chain.kinds) != n or set(chain.kinds) - {"R", "P"}:
            raise PwmpError(f"serial chain kinds {chain.kinds!r} do not match {n} "
                            "joints")
        return chain
