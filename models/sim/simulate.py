"""A built-in 4-axis SCARA robot (RRPR, Stäubli TS2-80 class) to generate recordings.

The robot stands in for the paper's test bench (section 4): random point-to-point
moves over the workspace, 250 Hz, joint torques as labels. Axes 1 and 2 are rotary
about the vertical, axis 3 is a vertical prismatic quill (q3 > 0 upwards, so gravity
acts on axis 3 only) and axis 4 rotates the tool about the vertical. Closed-form
rigid-body inverse dynamics plus viscous, Coulomb and Stribeck friction give the
torque; a hidden payload per trajectory makes the torque *not* a function of
x = (q, q̇, q̈) alone (several sub-models are needed, as in eq. (5)); positions are
quantised like encoders and torques carry Gaussian noise. See ``docs/simulator.md``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from pwmp.models.core.recording import Recording

#: Hidden payloads (kg), one drawn uniformly per trajectory.
PAYLOADS_KG: tuple[float, ...] = (0.0, 2.0, 4.0)

_TAU = 2.0 * np.pi


@dataclass(frozen=True)
class ScaraParams:
    """Physical and motion parameters of the simulated SCARA robot (SI units).

    Per-axis tuples are ordered (axis 1, axis 2, axis 3, axis 4); entries for axis 3
    are linear (m, m/s, N) and the others angular (rad, rad/s, N·m).

    Attributes
    ----------
    l1, l2 : link lengths (m): shoulder-elbow and elbow-quill axis distances.
    m1, lc1, I1 : mass (kg), centre-of-mass distance from axis 1 (m) and inertia about
        the vertical through the centre of mass (kg·m²) of link 1.
    m2, lc2, I2 : the same for link 2 (from axis 2), including axis 3/4 motors.
    m3 : mass moving with the quill (kg); it also turns with link 2.
    I3 : inertia of the quill about its own vertical axis, turning with link 2.
    m4, I4 : tool flange mass (kg) and inertia about the axis 4 (kg·m²).
    payload_radius : radius of gyration of the payload about axis 4 (m); a payload of
        mass mp adds mp to the moving end mass and mp·payload_radius² to the tool
        inertia.
    g : gravity (m/s²).
    rotor_inertia : motor + gearbox inertia reflected on each joint (kg·m², axis 3 in
        kg), added to the diagonal of the mass matrix.
    viscous : viscous friction coefficient fv (N·m·s/rad, axis 3 N·s/m).
    coulomb : Coulomb (sliding) friction fc (N·m, axis 3 N).
    static : break-away friction fs >= fc (Stribeck peak).
    stribeck_velocity : Stribeck velocity vs.
    sign_eps : velocity scale eps of the smooth sign tanh(q̇/eps).
    noise_std : standard deviation of the additive Gaussian torque noise, ≈0.5 % of
        the RMS torque of each axis on the default motions.
    encoder_resolution : position quantum of each joint (rad, axis 3 m).
    q_min, q_max : joint ranges used by the motion generator.
    v_max, a_max : largest peak speed / acceleration of a move; each move draws its
        peak speed in [0.2, 1]·v_max and its peak acceleration in [0.2, 1]·a_max.
    min_ramp_time : shortest acceleration ramp Ta (s); a move's peak acceleration is
        lowered so that Ta = 2V/A >= min_ramp_time (bounded jerk, smooth q̈).
    dwell_max : longest dwell (s) after a move, drawn uniformly in [0, dwell_max].
    hold_probability : probability that an axis holds still during a move slot
        (so every axis spends time at rest while others move).
    """

    l1: float = 0.42
    l2: float = 0.38
    m1: float = 9.0
    lc1: float = 0.20
    I1: float = 0.14
    m2: float = 6.0
    lc2: float = 0.16
    I2: float = 0.08
    m3: float = 2.0
    I3: float = 0.004
    m4: float = 0.5
    I4: float = 0.002
    payload_radius: float = 0.04
    g: float = 9.81
    rotor_inertia: tuple[float, float, float, float] = (0.30, 0.12, 1.0, 0.004)
    viscous: tuple[float, float, float, float] = (3.0, 1.5, 20.0, 0.05)
    coulomb: tuple[float, float, float, float] = (4.0, 2.5, 8.0, 0.15)
    static: tuple[float, float, float, float] = (5.0, 3.2, 11.0, 0.20)
    stribeck_velocity: tuple[float, float, float, float] = (0.05, 0.05, 0.01, 0.10)
    sign_eps: tuple[float, float, float, float] = (0.005, 0.005, 0.001, 0.01)
    noise_std: tuple[float, float, float, float] = (0.08, 0.035, 0.25, 0.0012)
    encoder_resolution: tuple[float, float, float, float] = (
        _TAU / 2**20, _TAU / 2**20, 1e-6, _TAU / 2**20)
    q_min: tuple[float, float, float, float] = (-2.4, -2.5, 0.0, -np.pi)
    q_max: tuple[float, float, float, float] = (2.4, 2.5, 0.2, np.pi)
    v_max: tuple[float, float, float, float] = (3.0, 4.0, 0.8, 8.0)
    a_max: tuple[float, float, float, float] = (12.0, 18.0, 5.0, 60.0)
    min_ramp_time: float = 0.08
    dwell_max: float = 1.0
    hold_probability: float = 0.3


@dataclass(frozen=True, eq=False)
class SimulationTruth:
    """What the recording hides: payload per trajectory and the exact motion.

    Attributes
    ----------
    payload_kg : (n_trajectories,) payload of each trajectory (kg), in id order.
    q, qd, qdd : (n, 4) exact (pre-quantisation) positions, velocities, accelerations.
    tau_clean : (n, 4) noise-free torque (inverse dynamics of the exact motion).
    """

    payload_kg: np.ndarray
    q: np.ndarray
    qd: np.ndarray
    qdd: np.ndarray
    tau_clean: np.ndarray


class ScaraRobot:
    """Closed-form inverse dynamics of the RRPR SCARA arm described by ``params``.

    Parameters
    ----------
    params : ScaraParams, optional
        Physical parameters; the defaults of :class:`ScaraParams` when omitted.
    """

    n_axes = 4

    def __init__(self, params: ScaraParams | None = None):
        self.params = params if params is not None else ScaraParams()

    def mass_terms(self, payload_kg):
        """Coefficients (α, β, γ, I_t, m_v) of the mass matrix for a payload.

        With end mass ``me = m3 + m4 + mp``:
        α = I1 + m1·lc1² + (m2 + me)·l1², β = I2 + m2·lc2² + me·l2² + I3,
        γ = m2·l1·lc2 + me·l1·l2, I_t = I4 + mp·ρ², m_v = m3 + m4 + mp.
        """
        p = self.params
        mp = np.asarray(payload_kg, dtype=np.float64)
        me = p.m3 + p.m4 + mp
        alpha = p.I1 + p.m1 * p.lc1**2 + (p.m2 + me) * p.l1**2
        beta = p.I2 + p.m2 * p.lc2**2 + me * p.l2**2 + p.I3
        gamma = p.m2 * p.l1 * p.lc2 + me * p.l1 * p.l2
        it = p.I4 + mp * p.payload_radius**2
        return alpha, beta, gamma, it, me

    def friction(self, qd) -> np.ndarray:
        """Joint friction τ_f = fv·q̇ + (fc + (fs − fc)·exp(−(q̇/vs)²))·tanh(q̇/eps)."""
        p = self.params
        qd = np.asarray(qd, dtype=np.float64)
        fv, fc, fs = (np.asarray(a) for a in (p.viscous, p.coulomb, p.static))
        vs, eps = np.asarray(p.stribeck_velocity), np.asarray(p.sign_eps)
        return fv * qd + (fc + (fs - fc) * np.exp(-((qd / vs) ** 2))) * np.tanh(qd / eps)

    def inverse_dynamics(self, q, qd, qdd, payload_kg=0.0) -> np.ndarray:
        """Joint torques τ = M(q, mp)·q̈ + C(q, q̇, mp) + G(mp) + τ_f(q̇).

        Parameters
        ----------
        q, qd, qdd : array_like, shape (n, 4) or (4,)
            Joint positions, velocities and accelerations.
        payload_kg : float or array_like of shape (n,)
            Payload mass, one value or one per row.

        Returns
        -------
        tau : ndarray, shape like ``q``
            τ1 = (α+β+2γc2+I_t+J1)q̈1 + (β+γc2+I_t)q̈2 + I_t q̈4 − γs2(2q̇1q̇2 + q̇2²),
            τ2 = (β+γc2+I_t)q̈1 + (β+I_t+J2)q̈2 + I_t q̈4 + γs2 q̇1²,
            τ3 = (m_v+J3)q̈3 + m_v g,
            τ4 = I_t(q̈1+q̈2) + (I_t+J4)q̈4, each plus its friction τ_f; c2, s2 are
            cos q2, sin q2 and J the reflected rotor inertias.
        """
        q, qd, qdd = (np.asarray(a, dtype=np.float64) for a in (q, qd, qdd))
        alpha, beta, gamma, it, mv = self.mass_terms(payload_kg)
        j1, j2, j3, j4 = self.params.rotor_inertia
        c2, s2 = np.cos(q[..., 1]), np.sin(q[..., 1])
        a1, a2, a3, a4 = (qdd[..., k] for k in range(4))
        v1, v2 = qd[..., 0], qd[..., 1]
        m12 = beta + gamma * c2 + it
        h = gamma * s2
        tau = np.empty(np.broadcast_shapes(q.shape, qd.shape, qdd.shape))
        tau[..., 0] = ((alpha + beta + 2 * gamma * c2 + it + j1) * a1 + m12 * a2
                       + it * a4 - h * (2 * v1 * v2 + v2**2))
        tau[..., 1] = m12 * a1 + (beta + it + j2) * a2 + it * a4 + h * v1**2
        tau[..., 2] = (mv + j3) * a3 + mv * self.params.g
        tau[..., 3] = it * (a1 + a2) + (it + j4) * a4
        return tau + self.friction(qd)

    def quantise(self, q) -> np.ndarray:
        """Encoder reading: ``q`` rounded to the joint's ``encoder_resolution``."""
        res = np.asarray(self.params.encoder_resolution)
        return np.round(np.asarray(q, dtype=np.float64) / res) * res


# ---------------------------------------------------------------- motion profiles

def _move_profile(tau, dist, vpk, apk):
    """Position, velocity, acceleration of point-to-point moves at local time ``tau``.

    Each move is a trapezoidal velocity profile whose acceleration ramps are
    sine-squared bumps a(t) = A·sin²(π t/Ta) (continuous acceleration, finite jerk);
    ``Ta = 2V/A``. If the cruise would be negative the peak speed is lowered to
    ``sqrt(|D|·A/2)``. Arrays are per sample; before 0 the move is at its start,
    after its end at ``dist``.
    """
    sign = np.sign(dist)
    d = np.abs(dist)
    v = np.minimum(vpk, np.sqrt(d * apk / 2.0))
    safe_v = np.where(v > 0, v, 1.0)
    ta = 2.0 * safe_v / apk
    cruise = np.where(v > 0, d / safe_v - ta, 0.0)
    tm = np.where(v > 0, 2.0 * ta + cruise, 0.0)
    w = _TAU / ta

    def ramp(t):
        t = np.clip(t, 0.0, ta)
        pos = 0.5 * apk * (t**2 / 2.0 + (np.cos(w * t) - 1.0) / w**2)
        vel = 0.5 * apk * (t - np.sin(w * t) / w)
        acc = 0.5 * apk * (1.0 - np.cos(w * t))
        return pos, vel, acc

    p_up, v_up, a_up = ramp(tau)
    p_dn, v_dn, a_dn = ramp(tm - tau)
    in_up = tau < ta
    in_dn = tau > tm - ta
    pos = np.where(in_up, p_up, np.where(in_dn, d - p_dn, v * ta / 2.0 + v * (tau - ta)))
    vel = np.where(in_up, v_up, np.where(in_dn, v_dn, v))
    acc = np.where(in_up, a_up, np.where(in_dn, -a_dn, 0.0))
    done = (tau >= tm) | (v <= 0)
    pos = np.where(done, d, np.maximum(pos, 0.0))
    vel = np.where(done, 0.0, vel)
    acc = np.where(done, 0.0, acc)
    return sign * pos, sign * vel, sign * acc


def _axis_motion(rng, t, lo, hi, vmax, amax, dwell_max, hold_p, ramp_min):
    """Exact (q, q̇, q̈) of one axis over the grid ``t``: random moves and dwells."""
    horizon = t[-1] if t.size else 0.0
    starts, d, v, a, q0 = [], [], [], [], []
    margin = 0.02 * (hi - lo)
    pos = rng.uniform(lo + margin, hi - margin)
    clock = rng.uniform(0.0, dwell_max)
    while clock <= horizon:
        vpk = rng.uniform(0.2, 1.0) * vmax
        apk = rng.uniform(0.2, 1.0) * amax
        target = rng.uniform(lo + margin, hi - margin)
        dwell = rng.uniform(0.0, dwell_max)
        if rng.uniform() < hold_p:
            target = pos
        dist = target - pos
        apk = min(apk, 2.0 * vpk / ramp_min, max(2.0 * abs(dist) / ramp_min**2, 1e-9))
        vv = min(vpk, np.sqrt(abs(dist) * apk / 2.0))
        ta = 2.0 * vv / apk if vv > 0 else 0.0
        tm = (abs(dist) / vv + ta) if vv > 0 else 0.5
        starts.append(clock)
        d.append(dist)
        v.append(vpk)
        a.append(apk)
        q0.append(pos)
        pos = target
        clock += tm + dwell
    if not starts:
        return np.full_like(t, pos), np.zeros_like(t), np.zeros_like(t)
    starts = np.asarray(starts)
    k = np.clip(np.searchsorted(starts, t, side="right") - 1, 0, None)
    before = t < starts[0]
    local = t - starts[k]
    dist, vpk, apk = np.asarray(d)[k], np.asarray(v)[k], np.asarray(a)[k]
    dist = np.where(before, 0.0, dist)
    p, vel, acc = _move_profile(local, dist, vpk, apk)
    return np.asarray(q0)[k] + p, vel, acc


def _motion(rng, n, rate_hz, params: ScaraParams):
    t = np.arange(n) / rate_hz
    cols = [_axis_motion(rng, t, params.q_min[j], params.q_max[j], params.v_max[j],
                         params.a_max[j], params.dwell_max, params.hold_probability,
                         params.min_ramp_time)
            for j in range(4)]
    q, qd, qdd = (np.column_stack([c[i] for c in cols]) for i in range(3))
    return t, q, qd, qdd


# ----------------------------------------------------------------- public entry

def simulate_with_truth(n_trajectories=20, duration=30.0, seed=0, rate_hz=250.0,
                        params=None, payloads=PAYLOADS_KG
                        ) -> tuple[Recording, SimulationTruth]:
    """Simulate ``n_trajectories`` random point-to-point runs of the SCARA robot.

    Trajectory ``k`` depends only on ``(seed, k)`` (its own child seed of
    ``np.random.SeedSequence(seed)``), so the first trajectories of a longer run equal
    a shorter one's. Each trajectory lasts ``round(duration * rate_hz)`` samples,
    t = 0, 1/rate_hz, ...; a payload is drawn from ``payloads`` (kg; by default
    :data:`PAYLOADS_KG`; a robot of :mod:`pwmp.models.sim.scara_family` has its own), the exact
    motion gives the torque τ = ID(q, q̇, q̈, payload) + N(0, noise_std²) and the
    recorded q is the encoder-quantised position.

    Returns
    -------
    recording : Recording
        ``trajectory`` 0..n-1, ``t``, quantised ``q``, noisy ``tau``; no ``qd``/``qdd``,
        no ``fault``.
    truth : SimulationTruth
        Payload per trajectory and the exact q, q̇, q̈ and noise-free torque.
    """
    n_trajectories = int(n_trajectories)
    if n_trajectories <= 0:
        raise ValueError("n_trajectories must be positive")
    if not (duration > 0 and rate_hz > 0):
        raise ValueError("duration and rate_hz must be positive")
    params = params if params is not None else ScaraParams()
    payload_set = tuple(float(p) for p in payloads)
    if not payload_set:
        raise ValueError("payloads must hold at least one mass")
    robot = ScaraRobot(params)
    n = max(round(float(duration) * float(rate_hz)), 2)
    children = np.random.SeedSequence(seed).spawn(n_trajectories)
    payloads = np.empty(n_trajectories)
    parts = []
    for k, child in enumerate(children):
        rng = np.random.default_rng(child)
        payloads[k] = payload_set[int(rng.integers(len(payload_set)))]
        t, q, qd, qdd = _motion(rng, n, rate_hz, params)
        noise = rng.standard_normal((n, 4)) * np.asarray(params.noise_std)
        parts.append((t, q, qd, qdd, noise))
    t, q, qd, qdd, noise = (np.concatenate([p[i] for p in parts]) for i in range(5))
    trajectory = np.repeat(np.arange(n_trajectories, dtype=np.int64), n)
    tau_clean = robot.inverse_dynamics(q, qd, qdd, payloads[trajectory])
    rec = Recording(t=t, q=robot.quantise(q), tau=tau_clean + noise,
                    trajectory=trajectory,
                    source=f"simulate(n_trajectories={n_trajectories}, "
                           f"duration={duration}, seed={seed}, rate_hz={rate_hz})")
    truth = SimulationTruth(payload_kg=payloads, q=q, qd=qd, qdd=qdd,
                            tau_clean=tau_clean)
    return rec, truth


def simulate(n_trajectories=20, duration=30.0, seed=0, rate_hz=250.0,
             params=None, payloads=PAYLOADS_KG) -> Recording:
    """The recording of :func:`simulate_with_truth` (same arguments, same output)."""
    return simulate_with_truth(n_trajectories, duration, seed, rate_hz, params,
                               payloads)[0]


def oracle_residual(robot: ScaraRobot, x, tau, payloads=PAYLOADS_KG) -> np.ndarray:
    """Physical-limit residual: min over payloads of |τ − ID(q, q̇, q̈, payload)|.

    The best any model of x can do on this robot, the analogue of eq. (5) with the
    true dynamics as sub-models (one per payload).

    Parameters
    ----------
    robot : ScaraRobot
    x : array_like, shape (n, 12)
        Features [q1..q4, q̇1..q̇4, q̈1..q̈4] (exact or differentiated).
    tau : array_like, shape (n, 4)
    payloads : sequence of float

    Returns
    -------
    ndarray, shape (n, 4)
        Per axis, the smallest absolute error over the payloads.
    """
    x = np.asarray(x, dtype=np.float64)
    tau = np.asarray(tau, dtype=np.float64)
    if x.ndim != 2 or x.shape[1] != 12 or tau.shape != (x.shape[0], 4):
        raise ValueError(f"x must be (n, 12) and tau (n, 4); got {x.shape}, {tau.shape}")
    q, qd, qdd = x[:, 0:4], x[:, 4:8], x[:, 8:12]
    best = np.full(tau.shape, np.inf)
    for p in payloads:
        np.minimum(best, np.abs(tau - robot.inverse_dynamics(q, qd, qdd, p)), out=best)
    return best
