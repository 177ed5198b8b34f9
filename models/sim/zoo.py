"""The robot zoo: simulated robots by name, recordings with their hidden truth.

Names (:func:`robot`):

- ``scara``: the built-in SCARA of :mod:`pwmp.models.sim.simulate`, unchanged (same CSV
  for the same arguments as ``simulate``).
- ``scara-N``: the SCARA family member of robot seed N (:mod:`pwmp.models.sim.scara_family`).
- ``ur3-N``, ``ur5-N``, ``ur10-N``, ``panda-N``, ``xarm7-N``: serial arms from the
  URDFs of example-robot-data (:mod:`pwmp.models.sim.arms`, Pinocchio's rigid-body
  dynamics), link masses perturbed, tools, payloads, drives and sensors
  (:mod:`pwmp.models.sim.effects`) and motion styles (:mod:`pwmp.models.sim.motions`)
  drawn by the robot seed N.

Every robot exposes ``inverse_dynamics(q, q̇, q̈, context)``, the exact torque of a
hidden context (SCARA: the payload in kg; arm: ``(payload_kg, tool, warmth)``), and
``contexts(truth, trajectory_id)``, the contexts present in one trajectory: the
oracle (:class:`pwmp.models.sim.oracle.OracleModel`) takes the min over those.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field

import numpy as np

from pwmp.models.core.errors import PwmpError
from pwmp.models.core.recording import Recording
from pwmp.models.sim.scara_family import draw_scara
from pwmp.models.sim.simulate import PAYLOADS_KG, ScaraRobot, simulate_with_truth

#: Arm kinds and their rated payload (kg): payloads are drawn up to it.
ARM_PAYLOAD_KG = {"ur3": 3.0, "ur5": 5.0, "ur10": 10.0, "panda": 3.0, "xarm7": 3.5}
#: Per-robot draws of the arms (uniform ranges).
ARM_RANGES: dict[str, tuple[float, float]] = {
    "mass_scale": (0.85, 1.15),    # per link, on the URDF mass and inertia
    "tool_mass": (0.2, 1.5),       # kg
    "tool_offset": (0.02, 0.15),   # m beyond the flange
    "accel_over_speed": (2.0, 5.0),  # a_max / v_max (1/s)
    "speed_fraction": (0.5, 0.9),  # v_max / URDF velocity limit
}
TOOL_CHANGE_PROBABILITY = 0.3   # per trajectory, for robots with two tools
_NAME = re.compile(r"^(scara|ur3|ur5|ur10|panda|xarm7)(?:-(\d+))?$")


def list_robots() -> list[str]:
    """Name patterns of the zoo (N any robot seed >= 0)."""
    return ["scara"] + [f"{k}-N" for k in ("scara", *ARM_PAYLOAD_KG)]


@dataclass(frozen=True, eq=False)
class ZooTruth:
    """What a zoo recording hides, row by row and per trajectory.

    ``q, qd, qdd`` exact motion (n, n_axes), ``tau_clean`` noise-free torque,
    ``payload_kg`` and ``tool`` per row, ``warmth`` h per trajectory (arms; 0 for SCARA).
    """

    q: np.ndarray
    qd: np.ndarray
    qdd: np.ndarray
    tau_clean: np.ndarray
    payload_kg: np.ndarray
    tool: np.ndarray
    warmth: np.ndarray
    trajectory: np.ndarray = field(repr=False)


class ScaraZooRobot:
    """``scara`` or a ``scara-N`` family member, closed-form dynamics."""

    def __init__(self, name: str, member=None):
        self.name = name
        self.member = member
        self.params = member.params if member else None
        self.dynamics = ScaraRobot(self.params)
        self.payloads = member.payloads if member else PAYLOADS_KG
        self.rate_hz = member.rate_hz if member else 250.0
        self.n_axes = 4
        self.axis_kinds = "RRPR"

    def inverse_dynamics(self, q, qd, qdd, context):
        return self.dynamics.inverse_dynamics(q, qd, qdd, float(context))

    def simulate(self, n_trajectories, duration, seed, motion=None, shift_start_s=None):
        if motion not in (None, "ptp"):
            raise PwmpError(f"{self.name}: the SCARA robots run the built-in random "
                            f"point-to-point motion only (got --motion {motion})")
        rec, tr = simulate_with_truth(n_trajectories, duration, seed, self.rate_hz,
                                      self.params, self.payloads)
        if self.member is not None:
            rec = Recording(t=rec.t, q=rec.q, tau=rec.tau, trajectory=rec.trajectory,
                            source=f"zoo {self.name}: " + rec.source)
        pay = tr.payload_kg[rec.trajectory]
        truth = ZooTruth(tr.q, tr.qd, tr.qdd, tr.tau_clean, pay,
                         np.zeros(rec.n_samples, dtype=np.int64),
                         np.zeros(n_trajectories), rec.trajectory)
        return rec, truth

    def contexts(self, truth: ZooTruth, trajectory_id: int) -> list:
        return sorted(set(truth.payload_kg[truth.trajectory == trajectory_id].tolist()))


def robot(name: str):
    """The zoo robot of ``name`` (see the module docstring); PwmpError if unknown."""
    m = _NAME.match(str(name))
    if not m:
        raise PwmpError(f"unknown zoo robot {name!r}; expected one of "
                        f"{', '.join(list_robots())}")
    kind, seed = m.group(1), m.group(2)
    if kind == "scara":
        return ScaraZooRobot(name, None if seed is None else draw_scara(int(seed)))
    if seed is None:
        raise PwmpError(f"zoo robot {name!r} needs a robot seed: {kind}-N")
    from pwmp.models.sim.arm_robot import ArmZooRobot

    return ArmZooRobot(kind, int(seed))
