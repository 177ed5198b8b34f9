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

O(n²) products of 3-vectors per row, vectorised over rows (evaluated in row chunks).
"""

from __future__ import annotations

import numpy as np

from pwmp.models.core.kinematics import SerialChain, axis_rotation

__all__ = ["joint_torque_regressor", "PARAMETER_NAMES", "CHUNK_ROWS"]

#: inertial parameter names of one link, in θ_j order
PARAMETER_NAMES = ("m", "m*c_x", "m*c_y", "m*c_z", "I_xx", "I_xy", "I_yy", "I_xz",
                   "I_yz", "I_zz")
#: rows evaluated at once (bounds the temporaries to O(CHUNK_ROWS · n · 60) floats)
CHUNK_ROWS = 4096


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """a × b over the last axis (broadcast; np.cross is slow on small last axes)."""
    a0, a1, a2 = a[..., 0], a[..., 1], a[..., 2]
    b0, b1, b2 = b[..., 0], b[..., 1], b[..., 2]
    return np.stack([a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0], axis=-1)


def _dot(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return a[..., 0] * b[..., 0] + a[..., 1] * b[..., 1] + a[..., 2] * b[..., 2]


def _apply(R: np.ndarray, x: np.ndarray) -> np.ndarray:
    """R x for rotations R (N, 3, 3) or (3, 3) and vectors x (N, 3)."""
    return np.einsum("...ab,...b->...a", R, x)


def _forward(chain: SerialChain, q, qd, qdd):
    """Body-frame ω, α and β (origin acceleration minus gravity) of each link, and
    world axis z_i and origin o_i of each joint (Featherstone §5.3, classical form)."""
    N, n = q.shape
    w, dw = np.zeros((N, 3)), np.zeros((N, 3))
    beta = np.broadcast_to(-chain.gravity, (N, 3))
    W, o = np.broadcast_to(np.eye(3), (N, 3, 3)), np.zeros((N, 3))
    body, Z, O = [], np.empty((N, n, 3)), np.empty((N, n, 3))
    for i in range(n):
        a, R0, p0 = chain.axes[i], chain.rotations[i], chain.translations[i]
        if chain.kinds[i] == "R":
            R, pos = R0 @ axis_rotation(a, q[:, i]), np.broadcast_to(p0, (N, 3))
        else:
            R, pos = R0, p0 + (R0 @ a)[None, :] * q[:, i, None]
        acc = beta + _cross(dw, pos) + _cross(w, _cross(w, pos))   # in frame i−1
        E = np.swapaxes(R, -1, -2)                                   # i−1 → i
        w, dw, beta = _apply(E, w), _apply(E, dw), _apply(E, acc)
        s = a[None, :] * qd[:, i, None]
        if chain.kinds[i] == "R":
            w = w + s
            dw = dw + a[None, :] * qdd[:, i, None] + _cross(w, s)
        else:
            beta = beta + a[None, :] * qdd[:, i, None] + 2.0 * _cross(w, s)
        o = o + _apply(W, pos)
        W = W @ R
        Z[:, i], O[:, i] = _apply(W, np.broadcast_to(a, (N, 3))), o
        body.append((W, w, dw, beta))
    return body, Z, O


def _chunk(chain: SerialChain, q, qd, qdd, Y: np.ndarray) -> None:
    """Y of one chunk of rows, written into ``Y`` (rows, n, 10 n). Joint i's torque from link j's wrench (n_j, f_j) about
    o_j in frame j is u·n_j + w·f_j with u = W_jᵀ z_i, w = W_jᵀ (z_i × (o_j − o_i))
    (revolute i) or u = 0, w = W_jᵀ z_i (prismatic i); with n_j, f_j linear in θ_j
    (f = I a + v ×* I v), the 10 columns are: m: w·β; m c: −u × β − α × w +
    ω × (ω × w); inertia: L(α)ᵀu + L(ω)ᵀ(u × ω), L(x) p = Ī x."""
    N, n = q.shape
    body, Z, O = _forward(chain, q, qd, qdd)
    rot = np.array([k == "R" for k in chain.kinds])
    Y[...] = 0.0
    for j, (W, w, dw, beta) in enumerate(body):
        zi = Z[:, :j + 1]
        arm = _cross(zi, O[:, j, None, :] - O[:, :j + 1])
        uv = np.concatenate([zi, arm], axis=1) @ W      # rows z W = (Wᵀ z)ᵀ
        u, v = uv[:, :j + 1], uv[:, j + 1:]
        pri = ~rot[:j + 1]
        if pri.any():
            v[:, pri], u[:, pri] = u[:, pri], 0.0
        w1, a1, b1 = w[:, None], dw[:, None], beta[:, None]
        blk = Y[:, :j + 1, 10 * j:10 * j + 10]
        blk[..., 0] = _dot(v, b1)
        blk[..., 1:4] = -_cross(u, b1) - _cross(a1, v) + _cross(w1, _cross(w1, v))
        y = _cross(u, w1)
        for x, t in ((a1, u), (w1, y)):
            blk[..., 4] += x[..., 0] * t[..., 0]
            blk[..., 5] += x[..., 1] * t[..., 0] + x[..., 0] * t[..., 1]
            blk[..., 6] += x[..., 1] * t[..., 1]
            blk[..., 7] += x[..., 2] * t[..., 0] + x[..., 0] * t[..., 2]
            blk[..., 8] += x[..., 2] * t[..., 1] + x[..., 1] * t[..., 2]
            blk[..., 9] += x[..., 2] * t[..., 2]


def joint_torque_regressor(chain: SerialChain, q, qd, qdd,
                           chunk_rows: int = CHUNK_ROWS) -> np.ndarray:
    """Y (N, n, 10 n) with τ = Y θ for rows of (q, q̇, q̈) (N, n) in SI units (rad,
    rad/s, rad/s² or m, m/s, m/s²); see the module docstring for θ's order."""
    q, qd, qdd = (np.atleast_2d(np.asarray(x, dtype=float)) for x in (q, qd, qdd))
    N, n = q.shape
    if n != chain.n or qd.shape != q.shape or qdd.shape != q.shape:
        raise ValueError(f"q, qd, qdd must be (N, {chain.n}) alike")
    out = np.empty((N, n, 10 * n))
    for s in range(0, N, chunk_rows):
        e = min(N, s + chunk_rows)
        _chunk(chain, q[s:e], qd[s:e], qdd[s:e], out[s:e])
    return out
