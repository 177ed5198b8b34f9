"""Joint-torque regressor of a serial chain: τ = Y(q, q̇, q̈) θ (numpy, batched).

θ_j = (m, m c_x, m c_y, m c_z, I_xx, I_xy, I_yy, I_xz, I_yz, I_zz) of link j (the body
moved by joint j), c and I about the origin of joint frame j, in that frame — the
order of Pinocchio's ``Inertia.toDynamicParameters`` and
``computeJointTorqueRegressor``. Recursive Newton–Euler in body frames (Featherstone,
*Rigid Body Dynamics Algorithms*, §5.3), with a_0 = −g so gravity enters through the
accelerations:

- forward: body-frame angular velocity ω_i, acceleration α_i and origin acceleration
  β_i (a_0 = −g), world axes z_i and origins o_i;
- per link: the wrench f_j = I_j a_j + v_j ×* I_j v_j, linear in θ_j;
- projection: Y[i, block j] = S_iᵀ X*_{i←j} A_j for j ≥ i, written as the moment
  of f_j about o_i along z_i (no chained 6×6 transforms).

O(n²) products of 3-vectors per row, vectorised over rows and over the n(n+1)/2
joint-link pairs (evaluated in row chunks).
"""

from __future__ import annotations

import numpy as np

from pwmp.models.core.errors import PwmpError
from pwmp.models.core.kinematics import SerialChain

__all__ = ["CHUNK_ROWS", "PARAMETER_NAMES", "joint_torque_regressor", "pairs",
           "regressor_columns"]

#: inertial parameter names of one link, in θ_j order
PARAMETER_NAMES = ("m", "m*c_x", "m*c_y", "m*c_z", "I_xx", "I_xy", "I_yy", "I_xz",
                   "I_yz", "I_zz")
#: rows evaluated at once (temporaries O(CHUNK_ROWS · n² · 30) floats, a few MB)
CHUNK_ROWS = 2048


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """a × b of component-major vectors (3, ...) (contiguous rows, broadcast)."""
    return np.stack([a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2],
                     a[0] * b[1] - a[1] * b[0]])


def _rotate(R: np.ndarray, x: np.ndarray) -> np.ndarray:
    """R x, R (3, 3, ...) and x (3, ...) component-major."""
    return (R * x[None]).sum(axis=1)


def _rotate_t(R: np.ndarray, x: np.ndarray) -> np.ndarray:
    """Rᵀ x, R (3, 3, ...) and x (3, ...) component-major."""
    return (R * x[:, None]).sum(axis=0)


def _skew(p: np.ndarray) -> np.ndarray:
    """[p]×, the matrix of p × ·."""
    return np.array([[0.0, -p[2], p[1]], [p[2], 0.0, -p[0]], [-p[1], p[0], 0.0]])


def _cross_const(p: np.ndarray, w: np.ndarray, dw: np.ndarray) -> np.ndarray:
    """dw × p + w × (w × p) for a constant p (3,): −[p]× dw + w (w·p) − p |w|²."""
    return -(_skew(p) @ dw) + w * (p @ w) - p[:, None] * (w * w).sum(axis=0)


def _rotations(axis: np.ndarray, angle: np.ndarray) -> np.ndarray:
    """Rotations about the unit ``axis`` by ``angle`` (N,), component-major (3, 3, N):
    I + sin θ K + (1 − cos θ) K² (Rodrigues)."""
    K = _skew(axis)
    return (np.eye(3)[:, :, None] + K[:, :, None] * np.sin(angle)
            + (K @ K)[:, :, None] * (1.0 - np.cos(angle)))


def _forward(chain: SerialChain, q, qd, qdd):
    """Body-frame ω, α and β (origin acceleration minus gravity) of each link, its
    world rotation W_j, and world axis z_i and origin o_i of each joint (Featherstone
    §5.3, classical form); q, q̇, q̈ joint-major (n, N); returns component-major
    arrays W (3, 3, n, N) and ω, α, β, z, o (3, n, N)."""
    n, N = q.shape
    w, dw = np.zeros((3, N)), np.zeros((3, N))
    beta = np.broadcast_to(-chain.gravity[:, None], (3, N))
    W, o = np.broadcast_to(np.eye(3)[:, :, None], (3, 3, N)), np.zeros((3, N))
    Ws = np.empty((3, 3, n, N))
    out = {k: np.empty((3, n, N)) for k in ("w", "dw", "beta", "z", "o")}
    for i in range(n):
        a, R0, p0 = chain.axes[i][:, None], chain.rotations[i], chain.translations[i]
        if chain.kinds[i] == "R":
            R = np.einsum("ab,bcn->acn", R0, _rotations(chain.axes[i], q[i]))
            pos = np.broadcast_to(p0[:, None], (3, N))
            acc = beta + _cross_const(p0, w, dw)                   # in frame i−1
        else:
            R = np.broadcast_to(R0[:, :, None], (3, 3, N))
            pos = p0[:, None] + (R0 @ chain.axes[i])[:, None] * q[i]
            acc = beta + _cross(dw, pos) + _cross(w, _cross(w, pos))
        w, dw, beta = _rotate_t(R, w), _rotate_t(R, dw), _rotate_t(R, acc)
        ax = _skew(chain.axes[i])
        if chain.kinds[i] == "R":       # ω × a q̇ = −q̇ [a]× ω
            w = w + a * qd[i]
            dw = dw + a * qdd[i] - (ax @ w) * qd[i]
        else:
            beta = beta + a * qdd[i] - 2.0 * (ax @ w) * qd[i]
        o = o + _rotate(W, pos)
        W = np.einsum("abn,bcn->acn", W, R)
        Ws[:, :, i] = W
        out["w"][:, i], out["dw"][:, i], out["beta"][:, i] = w, dw, beta
        out["z"][:, i], out["o"][:, i] = _rotate(W, a), o
    return Ws, out


def pairs(n: int) -> tuple[np.ndarray, np.ndarray]:
    """(i, j) of the joint-link pairs with j ≥ i (the regressor's non-zero blocks),
    in :func:`numpy.triu_indices` order."""
    return np.triu_indices(n)


def _blocks(chain: SerialChain, q, qd, qdd) -> np.ndarray:
    """The non-zero blocks Y[i, 10 j : 10 j + 10] of one chunk of rows, (P, 10, N)
    for the :func:`pairs` (i, j), from q, q̇, q̈ (n, N); all pairs at once.

    Joint i's torque from link j's wrench (n_j, f_j) about o_j in frame j is
    u·n_j + w·f_j with u = W_jᵀ z_i, w = W_jᵀ (z_i × (o_j − o_i)) (revolute i) or
    u = 0, w = W_jᵀ z_i (prismatic i); with n_j, f_j linear in θ_j
    (f = I a + v ×* I v), the 10 columns are: m: w·β; m c: −u × β − α × w +
    ω × (ω × w); inertia: L(α)ᵀu + L(ω)ᵀ(u × ω), L(x) p = Ī x.
    """
    n, N = q.shape
    Ws, f = _forward(chain, q, qd, qdd)
    I, J = pairs(n)
    zi = f["z"][:, I]
    arm = _cross(zi, f["o"][:, J] - f["o"][:, I])
    WJ = Ws[:, :, J]
    u, v = _rotate_t(WJ, zi), _rotate_t(WJ, arm)
    pri = np.array([chain.kinds[i] == "P" for i in I], dtype=bool)
    if pri.any():
        v[:, pri], u[:, pri] = u[:, pri], 0.0
    w1, a1, b1 = f["w"][:, J], f["dw"][:, J], f["beta"][:, J]
    B = np.empty((I.size, 10, N))
    B[:, 0] = v[0] * b1[0] + v[1] * b1[1] + v[2] * b1[2]
    B[:, 1:4] = np.moveaxis(-_cross(u, b1) - _cross(a1, v)
                            + _cross(w1, _cross(w1, v)), 0, 1)
    y = _cross(u, w1)
    B[:, 4] = a1[0] * u[0] + w1[0] * y[0]
    B[:, 5] = a1[1] * u[0] + a1[0] * u[1] + w1[1] * y[0] + w1[0] * y[1]
    B[:, 6] = a1[1] * u[1] + w1[1] * y[1]
    B[:, 7] = a1[2] * u[0] + a1[0] * u[2] + w1[2] * y[0] + w1[0] * y[2]
    B[:, 8] = a1[2] * u[1] + a1[1] * u[2] + w1[2] * y[1] + w1[1] * y[2]
    B[:, 9] = a1[2] * u[2] + w1[2] * y[2]
    return B


def _checked(chain: SerialChain, q, qd, qdd):
    q, qd, qdd = (np.atleast_2d(np.asarray(x, dtype=float)) for x in (q, qd, qdd))
    if q.shape[1] != chain.n or qd.shape != q.shape or qdd.shape != q.shape:
        raise PwmpError(f"q, qd, qdd must be (rows, {chain.n}) alike, got "
                        f"{q.shape}, {qd.shape}, {qdd.shape}")
    return q, qd, qdd


def regressor_columns(chain: SerialChain, q, qd, qdd, axis: np.ndarray,
                      column: np.ndarray, chunk_rows: int = CHUNK_ROWS) -> np.ndarray:
    """Y[:, axis[k], column[k]] (N, K) without the whole (N, n, 10 n) array; every
    column must be of a link at or after its axis (column // 10 ≥ axis)."""
    q, qd, qdd = _checked(chain, q, qd, qdd)
    axis, column = np.asarray(axis, dtype=np.intp), np.asarray(column, dtype=np.intp)
    if np.any(column // 10 < axis):
        raise PwmpError("a regressor column of a link before its axis is zero")
    pair = np.full((chain.n, chain.n), -1, dtype=np.intp)
    I, J = pairs(chain.n)
    pair[I, J] = np.arange(I.size)
    pid, k = pair[axis, column // 10], column % 10
    out = np.empty((q.shape[0], axis.size))
    for s in range(0, q.shape[0], chunk_rows):
        e = min(q.shape[0], s + chunk_rows)
        out[s:e] = _blocks(chain, q[s:e].T, qd[s:e].T, qdd[s:e].T)[pid, k].T
    return out


def joint_torque_regressor(chain: SerialChain, q, qd, qdd,
                           chunk_rows: int = CHUNK_ROWS) -> np.ndarray:
    """Y (N, n, 10 n) with τ = Y θ for rows of (q, q̇, q̈) (N, n) in SI units (rad,
    rad/s, rad/s² or m, m/s, m/s²); see the module docstring for θ's order."""
    q, qd, qdd = _checked(chain, q, qd, qdd)
    N, n = q.shape
    I, J = pairs(n)
    cols = 10 * J[:, None] + np.arange(10)
    out = np.zeros((N, n, 10 * n))
    for s in range(0, N, chunk_rows):
        e = min(N, s + chunk_rows)
        B = _blocks(chain, q[s:e].T, qd[s:e].T, qdd[s:e].T)
        out[s:e, I[:, None], cols] = np.moveaxis(B, 2, 0)
    return out
