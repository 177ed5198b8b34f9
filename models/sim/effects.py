"""What real robots add to rigid-body torques: drives, friction drift, sensors, loggers.

Per axis ``k`` (SI units, rotary joints), with τ_r the rigid-body torque and h ∈ [0, 1]
the warm-up of the drive over a shift:

- rotor inertia through the gear ratio G: τ += J_m·G²·q̈
- friction (viscous, Coulomb with a load-dependent part, Stribeck peak), thinning as
  the oil warms: τ_f = (1 − d_v·h)·fv·q̇ + (1 − d_c·h)·(fc + μ_l·|τ_r| +
  (fs − fc)·exp(−(q̇/vs)²))·tanh(q̇/ε), with h = 1 − exp(−t_shift / T_th)
- torque measured either as motor current × k_t (ripple r·τ_peak·sin(p·G·q), current
  noise, quantised to the ADC quantum) or by a joint torque sensor (Gaussian noise)
- encoders quantised to 2π / 2^bits, sample rate from :data:`RATES_HZ` with Gaussian
  timestamp jitter (the sample is taken and stamped at the jittered instant).

:func:`draw_effects` draws every parameter from :data:`EFFECT_RANGES` for one robot;
``docs/zoo.md`` lists them.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

_TAU = 2.0 * np.pi

#: Ranges drawn per robot and axis (uniform; fractions of the axis' effort limit where
#: marked "·effort").
EFFECT_RANGES: dict[str, tuple[float, float]] = {
    "rotor_inertia": (1.0e-5, 6.0e-5),   # kg·m² motor side, × effort/100 N·m
    "gear_ratio": (50.0, 160.0),
    "viscous": (0.004, 0.03),            # ·effort per rad/s
    "coulomb": (0.008, 0.04),            # ·effort
    "static_over_coulomb": (1.1, 1.6),
    "stribeck_velocity": (0.01, 0.1),    # rad/s
    "load_friction": (0.0, 0.04),        # μ_l, per N·m of |τ_r|
    "warm_viscous_drop": (0.1, 0.4),     # d_v
    "warm_coulomb_drop": (0.05, 0.25),   # d_c
    "thermal_time_h": (0.3, 1.5),        # T_th (hours)
    "ripple": (0.0005, 0.004),           # r, of the peak torque
    "current_noise": (0.0005, 0.003),    # std ·effort
    "current_bits": (12, 16),            # ADC quantum = 2·effort / 2**bits
    "sensor_noise": (0.0005, 0.003),     # std ·effort (torque-sensor robots)
    "encoder_bits": (16, 20),
    "jitter": (0.0, 0.05),               # timestamp jitter std, in sample periods
}
RATES_HZ: tuple[float, ...] = (100.0, 125.0, 200.0, 250.0, 500.0, 1000.0)
SIGN_EPS = 0.005  # rad/s, velocity scale of the smooth sign


@dataclass(frozen=True, eq=False)
class DriveEffects:
    """Drawn drive, friction and measurement parameters of one robot (arrays per axis)."""

    rotor: np.ndarray            # J_m·G², kg·m²
    gear: np.ndarray
    fv: np.ndarray
    fc: np.ndarray
    fs: np.ndarray
    vs: np.ndarray
    load: np.ndarray
    drop_v: np.ndarray
    drop_c: np.ndarray
    thermal_s: float
    sensor: str                  # "current" or "torque-sensor"
    ripple: np.ndarray           # N·m amplitude
    noise: np.ndarray            # N·m std
    quantum: np.ndarray          # N·m (0: none)
    encoder: np.ndarray          # rad
    rate_hz: float
    jitter_s: float

    @property
    def n_axes(self) -> int:
        return self.rotor.size

    def warmth(self, t_shift) -> np.ndarray:
        """h(t) = 1 − exp(−t / T_th), t seconds into the shift."""
        return 1.0 - np.exp(-np.asarray(t_shift, dtype=float) / self.thermal_s)

    def joint_torque(self, tau_rigid, qd, qdd, heat) -> np.ndarray:
        """τ = τ_r + J·q̈ + τ_f(q̇, τ_r, h) (the module docstring's formula); ``heat``
        is h, a scalar or one value per row."""
        tau_rigid, qd, qdd = (np.asarray(a, dtype=float) for a in (tau_rigid, qd, qdd))
        h = np.asarray(heat, dtype=float)
        h = h[:, None] if h.ndim == 1 else h
        strib = (self.fs - self.fc) * np.exp(-((qd / self.vs) ** 2))
        coul = (1.0 - self.drop_c * h) * (self.fc + self.load * np.abs(tau_rigid) + strib)
        fric = (1.0 - self.drop_v * h) * self.fv * qd + coul * np.tanh(qd / SIGN_EPS)
        return tau_rigid + self.rotor * qdd + fric

    def measure(self, rng, tau, q) -> np.ndarray:
        """The logged torque: ripple, noise and quantisation of the chosen sensor."""
        tau = np.asarray(tau, dtype=float)
        out = tau + self.noise * rng.standard_normal(tau.shape)
        if self.sensor == "current":
            out = out + self.ripple * np.sin(6.0 * self.gear * np.asarray(q))
            out = np.round(out / self.quantum) * self.quantum
        return out

    def encode(self, q) -> np.ndarray:
        """Encoder reading of q (rad)."""
        return np.round(np.asarray(q, dtype=float) / self.encoder) * self.encoder


def draw_effects(rng, effort, sensor: str | None = None,
                 rate_hz: float | None = None) -> DriveEffects:
    """One robot's :class:`DriveEffects`, every entry of :data:`EFFECT_RANGES` drawn.

    ``effort`` (n_axes,) are the URDF effort limits (N·m), the scale of friction and
    noise; ``sensor`` and ``rate_hz`` are drawn too when not given.
    """
    effort = np.asarray(effort, dtype=float)
    n = effort.size

    def u(name, size=n):
        lo, hi = EFFECT_RANGES[name]
        return rng.uniform(lo, hi, size)

    gear = u("gear_ratio")
    rotor = u("rotor_inertia") * effort / 100.0 * gear**2
    fc = u("coulomb") * effort
    sensor = sensor or ("current" if rng.uniform() < 0.7 else "torque-sensor")
    lo, hi = EFFECT_RANGES["current_bits"]
    bits = rng.integers(int(lo), int(hi) + 1, n)
    lo_e, hi_e = EFFECT_RANGES["encoder_bits"]
    enc = _TAU / 2.0 ** rng.integers(int(lo_e), int(hi_e) + 1, n)
    rate = float(rate_hz or RATES_HZ[int(rng.integers(len(RATES_HZ)))])
    noise = u("current_noise" if sensor == "current" else "sensor_noise") * effort
    return DriveEffects(
        rotor=rotor, gear=gear, fv=u("viscous") * effort, fc=fc,
        fs=fc * u("static_over_coulomb"), vs=u("stribeck_velocity"),
        load=u("load_friction"), drop_v=u("warm_viscous_drop"),
        drop_c=u("warm_coulomb_drop"), thermal_s=float(u("thermal_time_h", None)) * 3600.0,
        sensor=sensor, ripple=u("ripple") * effort, noise=noise,
        quantum=(2.0 * effort / 2.0**bits) if sensor == "current" else np.zeros(n),
        encoder=enc, rate_hz=rate, jitter_s=float(u("jitter", None)) / rate)
