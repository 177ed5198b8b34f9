"""Joint-torque regressor of a serial chain: τ = Y(q, q̇, q̈) θ (numpy, batched).

θ_j = (m, m c_x, m c_y, m c_z, I_xx, I_xy, I_yy, I_xz, I_yz, I_zz) of link j (the body
moved by joint j), c and I about the origin of joint frame j, in that frame — the
order of Pinocchio's ``Inertia.toDynamicParameters`` and
``computeJointTorqueRegressor``. Recursive Newton–Euler in body frames (Featherstone,
*Rigid Body Dynamics Algorithms*, §5.3), with a_0 = −g so gravity enters through the
accelerations:

- forward:  v_i = X_i v_{i−1} + S_i q̇_i,  a_i = X_i a_{i−1} + S_i q̈_i + v_i ×ₘ S_i q̇_i;
- per link: f_i = A_i(v_i, a_i) θ_i, A_i the 6×10 body-force regressor of
  f = I a + v ×* I v;
- backward: Y[i, block j] = S_iᵀ X*_{i←j} A_j for j ≥ i.

O(n²) 6×10 products per row, vectorised over rows (evaluated in row chunks).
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
    """Row-wise a × b of (N, 3) arrays (np.cross is slow on small last axes)."""
    return np.stack([a[:, 1] * b[:, 2] - a[:, 2] * b[:, 1],
                     a[:, 2] * b[:, 0] - a[:, 0] * b[:, 2],
                     a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0]], axis=1)


def _skew_apply(a: np.ndarray, B: np.ndarray) -> np.ndarray:
    """a × B column by column: a (N, 3), B (N, 3, k) → (N, 3, k)."""
    a0, a1, a2 = (a[:, i, None] for i in range(3))
    return np.stack([a1 * B[:, 2] - a2 * B[:, 1], a2 * B[:, 0] - a0 * B[:, 2],
                     a0 * B[:, 1] - a1 * B[:, 0]], axis=1)


def body_regressor(w: np.ndarray, v: np.ndarray, dw: np.ndarray,
                   dv: np.ndarray) -> np.ndarray:
    """A(v, a) (N, 6, 10) with f = I a + v ×* I v = A θ (angular rows first).

    With β = dv + ω × v: the m column is (0, β); the m c columns are (−[β]×, [α]× +
    [ω]×²); the inertia columns are (L(α) + ω × L(ω), 0), L(w) p = Ī w for
    p = (I_xx, I_xy, I_yy, I_xz, I_yz, I_zz).
    """
    N = w.shape[0]
    A = np.zeros((N, 6, 10))
    beta = dv + _cross(w, v)
    A[:, 3:, 0] = beta
    eye = np.broadcast_to(np.eye(3), (N, 3, 3))
    A[:, :3, 1:4] = -_skew_apply(beta, eye)
    A[:, 3:, 1:4] = _skew_apply(dw, eye) + _skew_apply(w, _skew_apply(w, eye))
    for x, cols in ((dw, A[:, :3, 4:]), (w, None)):
        L = np.zeros((N, 3, 6))
        L[:, 0, 0], L[:, 0, 1], L[:, 0, 3] = x[:, 0], x[:, 1], x[:, 2]
        L[:, 1, 1], L[:, 1, 2], L[:, 1, 4] = x[:, 0], x[:, 1], x[:, 2]
        L[:, 2, 3], L[:, 2, 4], L[:, 2, 5] = x[:, 0], x[:, 1], x[:, 2]
        if cols is not None:
            cols += L
        else:
            A[:, :3, 4:] += _skew_apply(w, L)
    return A


def _chunk(chain: SerialChain, q, qd, qdd) -> np.ndarray:
    N, n = q.shape
    w, v = np.zeros((N, 3)), np.zeros((N, 3))
    dw = np.zeros((N, 3))
    dv = np.broadcast_to(-chain.gravity, (N, 3)).copy()
    Rs, ps, A = [], [], []
    for i in range(n):
        a, kind = chain.axes[i], chain.kinds[i]
        R0, p = chain.rotations[i], chain.translations[i]
        if kind == "R":
            R = R0 @ axis_rotation(a, q[:, i])          # frame i in frame i−1
            pos = np.broadcast_to(p, (N, 3))
        else:
            R = np.broadcast_to(R0, (N, 3, 3))
            pos = p + (R0 @ a)[None, :] * q[:, i, None]
        E = np.swapaxes(R, 1, 2)                          # coordinates i−1 → i
        # X_i: (ω, v) → (E ω, E (v + ω × p))
        w_new = np.einsum("nab,nb->na", E, w)
        v_new = np.einsum("nab,nb->na", E, v + _cross(w, pos))
        dw_new = np.einsum("nab,nb->na", E, dw)
        dv_new = np.einsum("nab,nb->na", E, dv + _cross(dw, pos))
        s_qd, s_qdd = a[None, :] * qd[:, i, None], a[None, :] * qdd[:, i, None]
        if kind == "R":     # S = (a, 0); v ×ₘ S q̇ = (ω × a q̇, v × a q̇)
            w_new = w_new + s_qd
            dw_new = dw_new + s_qdd + _cross(w_new, s_qd)
            dv_new = dv_new + _cross(v_new, s_qd)
        else:               # S = (0, a); v ×ₘ S q̇ = (0, ω × a q̇)
            v_new = v_new + s_qd
            dv_new = dv_new + s_qdd + _cross(w_new, s_qd)
        w, v, dw, dv = w_new, v_new, dw_new, dv_new
        Rs.append(R)
        ps.append(pos)
        A.append(body_regressor(w, v, dw, dv))
    Y = np.zeros((N, n, 10 * n))
    for j in range(n):
        F = A[j]                                          # (N, 6, 10) in frame j
        for i in range(j, -1, -1):
            sel = slice(0, 3) if chain.kinds[i] == "R" else slice(3, 6)
            Y[:, i, 10 * j:10 * j + 10] = np.einsum("b,nbk->nk", chain.axes[i], F[:, sel])
            if i:           # to frame i−1: (R n + p × R f, R f)
                lin = np.einsum("nab,nbk->nak", Rs[i], F[:, 3:])
                ang = np.einsum("nab,nbk->nak", Rs[i], F[:, :3]) + _skew_apply(ps[i], lin)
                F = np.concatenate([ang, lin], axis=1)
    return Y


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
        out[s:e] = _chunk(chain, q[s:e], qd[s:e], qdd[s:e])
    return out
