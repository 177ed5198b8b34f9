"""One simulated serial arm of the zoo: Pinocchio dynamics + drives + motions + sensors.

``ArmZooRobot(kind, robot_seed)`` draws, from ``np.random.default_rng([kind, seed])``:
link mass/inertia factors, one or two tools, a payload mode (a discrete set or a
continuous range up to the rated payload), the drives and sensors of
:func:`pwmp.models.sim.effects.draw_effects` (sample rate, encoder, current or torque
sensor), the motion limits and the pick-and-place cycle. A recording
(:meth:`ArmZooRobot.simulate`) lays trajectories end to end over a shift: trajectory k
starts ``shift_start_s + k·duration`` seconds into it, which sets its warmth h, unless
``contexts`` gives it a payload, a tool or a shift time of its own.
"""

from __future__ import annotations

import zlib

import numpy as np

from pwmp.models.core.errors import PwmpError
from pwmp.models.core.recording import Recording
from pwmp.models.sim.arms import ArmDynamics, Tool
from pwmp.models.sim.effects import draw_effects
from pwmp.models.sim.motions import STYLES, Limits, motion, pick_place_path
from pwmp.models.sim.zoo import (
    ARM_PAYLOAD_KG,
    ARM_RANGES,
    TOOL_CHANGE_PROBABILITY,
    ZooTruth,
    check_contexts,
)


class ArmZooRobot:
    """A serial arm of kind ``kind`` drawn by ``robot_seed`` (see the module docstring)."""

    def __init__(self, kind: str, robot_seed: int):
        self.kind, self.robot_seed = kind, int(robot_seed)
        self.name = f"{kind}-{self.robot_seed}"
        rng = np.random.default_rng([zlib.crc32(kind.encode()), self.robot_seed])

        def u(key, size=None):
            return rng.uniform(*ARM_RANGES[key], size)

        from pwmp.models.sim.arms import load_arm

        n = load_arm(kind).nv
        n_tools = int(rng.integers(1, 3))
        tools = [Tool(float(u("tool_mass")), float(u("tool_offset")))
                 for _ in range(n_tools)]
        self.dynamics = ArmDynamics(kind, u("mass_scale", n), tools)
        self.n_tools = n_tools
        self.has_warmth = True
        self.n_axes = n
        self.axis_kinds = "R" * n
        rated = ARM_PAYLOAD_KG[kind]
        if rng.uniform() < 0.5:
            k = int(rng.integers(2, 5))
            self.payloads = tuple(float(p) for p in np.round(
                np.linspace(0.0, rated * rng.uniform(0.5, 1.0), k), 2))
            self.payload_mode = "discrete"
        else:
            self.payloads = (0.0, float(round(rated * rng.uniform(0.5, 1.0), 2)))
            self.payload_mode = "continuous"
        self.effects = draw_effects(rng, self.dynamics.effort)
        self.rate_hz = self.effects.rate_hz
        d = self.dynamics
        lo = np.maximum(d.lower, -np.pi)
        hi = np.minimum(d.upper, np.pi)
        mid, half = 0.5 * (lo + hi), 0.4 * (hi - lo)
        v = d.v_limit * u("speed_fraction")
        self.limits = Limits(mid - half, mid + half, v, v * u("accel_over_speed"))
        self.path = pick_place_path(rng, self.limits)
        self.default_motion = STYLES[int(rng.integers(len(STYLES)))]

    # -- dynamics of a hidden context ---------------------------------------------------
    def inverse_dynamics(self, q, qd, qdd, context):
        """Exact joint torque of ``context = (payload_kg, tool, warmth)``: rigid body
        (Pinocchio) + rotor inertia + friction of :class:`DriveEffects`."""
        payload, tool, heat = context
        tau_r = self.dynamics.rigid_torque(q, qd, qdd, payload, tool)
        return self.effects.joint_torque(tau_r, qd, qdd, heat)

    def contexts(self, truth: ZooTruth, trajectory_id: int) -> list:
        sel = truth.trajectory == trajectory_id
        h = float(truth.warmth[trajectory_id])
        pairs = sorted(set(zip(truth.payload_kg[sel].tolist(), truth.tool[sel].tolist())))
        return [(p, int(t), h) for p, t in pairs]

    # -- recordings ---------------------------------------------------------------------
    def _payload(self, rng) -> float:
        if self.payload_mode == "discrete":
            return self.payloads[int(rng.integers(len(self.payloads)))]
        return float(rng.uniform(*self.payloads))

    def simulate(self, n_trajectories, duration, seed, motion=None, shift_start_s=None,
                 contexts=None):
        """``n_trajectories`` of ``duration`` s: (Recording, ZooTruth).

        ``motion``: a style of :data:`~pwmp.models.sim.motions.STYLES` or a comma list
        (trajectory k runs style k mod len); the robot's drawn style when None.
        ``contexts``: one :class:`~pwmp.models.sim.zoo.Context` per trajectory; its
        payload, tool (no change inside the trajectory) and shift time replace the
        drawn ones, every random draw staying the same (same motion, same noise).
        """
        styles = (motion or self.default_motion).split(",")
        bad = [s for s in styles if s not in STYLES]
        if bad:
            raise PwmpError(f"unknown motion style {bad[0]!r}; expected {', '.join(STYLES)}")
        n_traj = int(n_trajectories)
        if n_traj <= 0 or not duration > 0:
            raise PwmpError("n_trajectories and duration must be positive")
        ctx = (check_contexts(self, contexts, n_traj) if contexts is not None
               else None)
        eff = self.effects
        n = max(round(float(duration) * self.rate_hz), 2)
        root = np.random.default_rng([int(seed), 0xA2])
        start = float(root.uniform(0.0, 3 * 3600.0) if shift_start_s is None
                      else shift_start_s)
        children = np.random.SeedSequence([int(seed), self.robot_seed]).spawn(n_traj)
        n_tools = len(self.dynamics.tools)
        tool = 0
        parts = []
        shift = start + np.arange(n_traj) * float(duration)
        if ctx is not None:
            shift = np.array([s if c.shift_s is None else c.shift_s
                              for s, c in zip(shift, ctx)])
        warmth = eff.warmth(shift)
        for k, child in enumerate(children):
            rng = np.random.default_rng(child)
            t = np.arange(n) / self.rate_hz + eff.jitter_s * rng.standard_normal(n)
            t[0] = max(t[0], 0.0)
            t = np.maximum.accumulate(t)
            style = styles[k % len(styles)]
            q, qd, qdd, held = motion_of(style, rng, t, self)
            mass = self._payload(rng)
            c = ctx[k] if ctx is not None else None
            if c is not None and c.payload_kg is not None:
                mass = c.payload_kg
            pay = np.where(held, mass, 0.0) if style == "pick-place" else np.full(n, mass)
            tl = np.full(n, tool, dtype=np.int64)
            if n_tools > 1 and rng.uniform() < TOOL_CHANGE_PROBABILITY:
                at = int(rng.integers(n // 4, 3 * n // 4))
                tool = 1 - tool
                tl[at:] = tool
            if c is not None and c.tool is not None:
                tl[:] = c.tool
            parts.append((t, q, qd, qdd, pay, tl, rng))
        cat = [np.concatenate([p[i] for p in parts]) for i in range(6)]
        t, q, qd, qdd, pay, tl = cat
        traj = np.repeat(np.arange(n_traj, dtype=np.int64), n)
        tau_r = self.dynamics.rigid_torque(q, qd, qdd, pay, tl)
        tau = eff.joint_torque(tau_r, qd, qdd, warmth[traj])
        meas = np.concatenate([eff.measure(p[6], tau[k * n:(k + 1) * n], p[1])
                               for k, p in enumerate(parts)])
        rec = Recording(t=t, q=eff.encode(q), tau=meas, trajectory=traj,
                        source=f"zoo {self.name}: {n_traj} x {duration:g} s, seed {seed}, "
                               f"motion {','.join(styles)}"
                               + ("" if ctx is None else ", covering contexts"))
        return rec, ZooTruth(q, qd, qdd, tau, pay, tl, warmth, traj)


def motion_of(style, rng, t, arm: ArmZooRobot):
    """The exact motion of one trajectory of ``arm`` in ``style``."""
    return motion(style, rng, t, arm.limits, arm.path)
