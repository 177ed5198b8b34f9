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

``simulate(..., contexts=[Context, ...])`` makes trajectory k run in the context given
for it (payload, tool, time into the shift; a None field is drawn as without it): a
recording that covers the robot's contexts (``benchmarks/zoo_robots.fit_contexts``).
The trajectory's motion, noise and sensor draws are those of the same seed without it.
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


@dataclass(frozen=True)
class Context:
    """The hidden context one trajectory is made to run in; None: drawn as usual.

    ``payload_kg`` held for the whole trajectory (pick-and-place: while the part is
    held), within the robot's payloads (a member of a discrete set, inside a continuous
    range); ``tool`` an index of the robot's tools, kept for the whole trajectory (no
    tool change in it); ``shift_s`` the trajectory's start into the shift, which sets an
    arm's warmth h (a SCARA has none: it must stay None).
    """

    payload_kg: float | None = None
    tool: int | None = None
    shift_s: float | None = None


def check_contexts(bot, contexts, n_trajectories) -> list[Context]:
    """``contexts`` as a list of ``n_trajectories`` :class:`Context`, each inside what
    ``bot`` can run (``bot.payloads``/``payload_mode``, ``bot.n_tools``, a shift only
    with warmth); PwmpError naming the first that is not."""
    ctx = list(contexts)
    if len(ctx) != n_trajectories:
        raise PwmpError(f"{bot.name}: {len(ctx)} contexts for {n_trajectories} "
                        f"trajectories")
    lo, hi = min(bot.payloads), max(bot.payloads)
    for k, c in enumerate(ctx):
        p = c.payload_kg
        if p is not None and (not lo <= p <= hi if bot.payload_mode == "continuous"
                              else p not in bot.payloads):
            raise PwmpError(f"{bot.name}: trajectory {k}: payload {p} kg is not one the "
                            f"robot runs ({bot.payload_mode} {bot.payloads})")
        if c.tool is not None and c.tool not in range(bot.n_tools):
            raise PwmpError(f"{bot.name}: trajectory {k}: tool {c.tool} of "
                            f"{bot.n_tools}")
        if c.shift_s is not None and (not bot.has_warmth or not c.shift_s >= 0):
            raise PwmpError(f"{bot.name}: trajectory {k}: shift time {c.shift_s} s "
                            + ("must be >= 0" if bot.has_warmth else
                               "(this robot has no friction drift)"))
    return ctx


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
        self.payload_mode = "discrete"
        self.n_tools = 1
        self.has_warmth = False

    def inverse_dynamics(self, q, qd, qdd, context):
        return self.dynamics.inverse_dynamics(q, qd, qdd, float(context))

    def simulate(self, n_trajectories, duration, seed, motion=None, shift_start_s=None,
                 contexts=None):
        """``simulate_with_truth`` of this robot: (Recording, ZooTruth).

        ``contexts``: one :class:`Context` per trajectory (payload only); trajectory k
        then carries that payload, τ = ID(q, q̇, q̈, payload) + the same noise draw."""
        if motion not in (None, "ptp"):
            raise PwmpError(f"{self.name}: the SCARA robots run the built-in random "
                            f"point-to-point motion only (got --motion {motion})")
        ctx = None if contexts is None else check_contexts(self, contexts, n_trajectories)
        rec, tr = simulate_with_truth(n_trajectories, duration, seed, self.rate_hz,
                                      self.params, self.payloads)
        tau, tau_clean, per_traj = rec.tau, tr.tau_clean, tr.payload_kg
        if ctx is not None:
            per_traj = np.array([p if c.payload_kg is None else c.payload_kg
                                 for p, c in zip(tr.payload_kg, ctx)])
            tau_clean = self.dynamics.inverse_dynamics(tr.q, tr.qd, tr.qdd,
                                                       per_traj[rec.trajectory])
            tau = tau_clean + (rec.tau - tr.tau_clean)   # the same noise draw
        if self.member is not None or ctx is not None:
            rec = Recording(t=rec.t, q=rec.q, tau=tau, trajectory=rec.trajectory,
                            source=(f"zoo {self.name}: " if self.member else "")
                            + rec.source + ("" if ctx is None else ", covering contexts"))
        pay = per_traj[rec.trajectory]
        truth = ZooTruth(tr.q, tr.qd, tr.qdd, tau_clean, pay,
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
