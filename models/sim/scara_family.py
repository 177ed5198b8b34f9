"""The SCARA family: the built-in RRPR arm with its parameters drawn by a robot seed.

A family member is the same closed-form robot (:class:`~pwmp.models.sim.simulate.ScaraRobot`)
with geometry, masses, rotor inertias, friction, torque noise, encoder resolution, payload
set and sample rate drawn from the documented ranges of :data:`FAMILY_RANGES` by
``np.random.default_rng(robot_seed)``. The built-in robot is *not* a member: it keeps its
own defaults (:class:`~pwmp.models.sim.simulate.ScaraParams`) under the name ``scara``.
See ``docs/zoo.md``.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from pwmp.models.sim.effects import RATES_HZ  # sample rates a member draws one of
from pwmp.models.sim.simulate import ScaraParams

_TAU = 2.0 * np.pi

#: Ranges drawn per robot (uniform unless said). "x" entries scale the built-in default
#: of every axis independently; absolute entries are in SI units.
FAMILY_RANGES: dict[str, tuple[float, float]] = {
    "l1": (0.25, 0.55),            # m
    "l2": (0.20, 0.45),            # m
    "mass_x": (0.5, 1.8),          # m1, m2, m3, m4
    "lc_frac": (0.35, 0.60),       # lc1/l1, lc2/l2
    "inertia_x": (0.5, 2.0),       # I1..I4
    "rotor_x": (0.4, 2.5),         # reflected rotor inertia per axis
    "viscous_x": (0.3, 3.0),       # fv per axis
    "coulomb_x": (0.3, 3.0),       # fc per axis
    "static_over_coulomb": (1.05, 1.6),
    "stribeck_x": (0.5, 2.0),      # vs per axis
    "noise_x": (0.5, 3.0),         # torque noise std per axis
    "encoder_bits": (14, 20),      # rotary axes: 2π / 2**bits (integer, inclusive)
    "quill_quantum": (1e-6, 2e-5),  # m, axis 3 (log-uniform)
    "speed_x": (0.5, 1.2),         # v_max, a_max per axis
}
#: Payload sets (kg) a member draws one of; one payload per trajectory from the set.
PAYLOAD_SETS: tuple[tuple[float, ...], ...] = ((0.0, 2.0), (0.0, 2.0, 4.0),
                                                (0.0, 1.0, 2.0, 3.0), (0.0, 5.0))


@dataclass(frozen=True)
class ScaraMember:
    """One drawn SCARA: its parameters, payload set (kg) and sample rate (Hz)."""

    robot_seed: int
    params: ScaraParams
    payloads: tuple[float, ...]
    rate_hz: float


def draw_scara(robot_seed: int) -> ScaraMember:
    """The family member of ``robot_seed``: every range of :data:`FAMILY_RANGES` drawn."""
    rng = np.random.default_rng([0x5CA7A, int(robot_seed)])
    base = ScaraParams()

    def u(name, size=None):
        lo, hi = FAMILY_RANGES[name]
        return rng.uniform(lo, hi, size)

    def per_axis(name, values):
        return tuple(float(v) for v in np.asarray(values) * u(name, 4))

    l1, l2 = float(u("l1")), float(u("l2"))
    mx, ix = u("mass_x", 4), u("inertia_x", 4)
    lc = u("lc_frac", 2)
    coulomb = per_axis("coulomb_x", base.coulomb)
    static = tuple(float(c * u("static_over_coulomb")) for c in coulomb)
    lo_b, hi_b = FAMILY_RANGES["encoder_bits"]
    bits = rng.integers(int(lo_b), int(hi_b) + 1, 4)
    lo_q, hi_q = FAMILY_RANGES["quill_quantum"]
    quill = float(np.exp(rng.uniform(np.log(lo_q), np.log(hi_q))))
    enc = tuple(quill if k == 2 else _TAU / 2.0 ** int(bits[k]) for k in range(4))
    speed = u("speed_x", 4)
    params = replace(
        base, l1=l1, l2=l2, m1=base.m1 * mx[0], lc1=lc[0] * l1, I1=base.I1 * ix[0],
        m2=base.m2 * mx[1], lc2=lc[1] * l2, I2=base.I2 * ix[1], m3=base.m3 * mx[2],
        I3=base.I3 * ix[2], m4=base.m4 * mx[3], I4=base.I4 * ix[3],
        rotor_inertia=per_axis("rotor_x", base.rotor_inertia),
        viscous=per_axis("viscous_x", base.viscous), coulomb=coulomb, static=static,
        stribeck_velocity=per_axis("stribeck_x", base.stribeck_velocity),
        noise_std=per_axis("noise_x", base.noise_std), encoder_resolution=enc,
        v_max=tuple(float(v) for v in np.asarray(base.v_max) * speed),
        a_max=tuple(float(a) for a in np.asarray(base.a_max) * speed))
    payloads = PAYLOAD_SETS[int(rng.integers(len(PAYLOAD_SETS)))]
    rate = RATES_HZ[int(rng.integers(len(RATES_HZ)))]
    return ScaraMember(int(robot_seed), params, payloads, rate)
