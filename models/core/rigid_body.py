"""Rigid-body feature library: the joint-torque regressor's columns as base features.

A serial arm's torque is linear in its inertial parameters, τ_i = Y_i(q, q̇, q̈) θ
(:mod:`pwmp.models.core.regressor`), whatever its masses, tool or payload; only the
kinematics (:class:`~pwmp.models.core.kinematics.SerialChain`, from the URDF) is needed
to compute Y. :class:`RigidBodyLibrary` offers, for each axis i, a basis of the
functions in row i of Y (the columns that are not structurally zero and linearly
independent within the row, chosen once at :meth:`RigidBodyLibrary.fit`), plus per
joint the viscous (q̇_i), rotor-inertia (q̈_i) and friction features of
:func:`~pwmp.models.core.library.friction_into`. Its terms are the constant and each
base feature (degree 1): the sparse fit then picks, per hidden context, the linear
combination θ' of eq. (16) that a payload, tool or warmth gives.
"""

from __future__ import annotations

import functools

import numpy as np

from pwmp.models.core.errors import PwmpError, check_is_fitted
from pwmp.models.core.kinematics import SerialChain
from pwmp.models.core.library import (
    FeatureLibrary,
    WrittenInPlace,
    friction_into,
    friction_names,
    friction_scales,
)
from pwmp.models.core.regressor import (
    CHUNK_ROWS,
    PARAMETER_NAMES,
    joint_torque_regressor,
    regressor_columns,
)

__all__ = ["RigidBodyLibrary", "independent_columns", "make_rigid_body_library",
           "rigid_body_from_dict"]

#: residual norm (of unit columns) under which a regressor column is dependent
RANK_TOL = 1e-7


def independent_columns(M: np.ndarray, tol: float = RANK_TOL) -> list[int]:
    """Greedy column-pivoted Gram–Schmidt (rank-revealing QR) of M (K, m).

    Columns are scaled to unit norm (a column below 1e-10 of the largest norm is
    structurally zero); at each step the column with the largest residual norm
    joins the basis, until every residual is below ``tol``. Returns the chosen
    column indices in ascending order (deterministic: ties go to the first column).
    """
    norms = np.linalg.norm(M, axis=0)
    top = float(norms.max(initial=0.0))
    live = np.flatnonzero(norms > 1e-10 * top) if top > 0 else np.empty(0, np.intp)
    R = M[:, live] / norms[live]
    chosen: list[int] = []
    while R.shape[1] and len(chosen) < min(R.shape):
        res = np.linalg.norm(R, axis=0)
        res[chosen] = 0.0
        j = int(np.argmax(res))
        if res[j] < tol:
            break
        u = R[:, j] / res[j]
        for _ in range(2):                      # twice: re-orthogonalisation
            R = R - np.outer(u, u @ R)
        chosen.append(j)
    return sorted(int(live[j]) for j in chosen)


class RigidBodyLibrary(WrittenInPlace, FeatureLibrary):
    """Joint-torque regressor columns and joint friction of a serial chain (degree 1).

    Parameters
    ----------
    chain : SerialChain (or its dict)
    friction_eps : scales ε_k of the friction dictionary (normalised velocity units)
    stribeck : add the Stribeck humps tanh(q̇/ε_1)·exp(−(q̇/ε_k)²)
    x_scale : normalisation scale of the 3n features (q, q̇, q̈); None: x is physical
    armature : add q̈_i (rotor inertia) per joint
    viscous : add q̇_i (viscous friction) per joint
    columns : (axis, link, parameter) triples (0-based) of regressor columns to use;
        None: chosen at :meth:`fit` by :func:`independent_columns`
    random_state : seed of the states the columns and dependences are probed on

    Attributes
    ----------
    columns_ : ndarray (n_reg, 3) of the kept regressor columns
    feature_axis_ : ndarray (n_g,), the 1-based axis each base feature belongs to
    dependence_ : ndarray (n_g, n_x) bool, the features each base feature reads (measured
        on first use)
    """

    kind = "rigid_body"

    def __init__(self, chain, friction_eps=(0.003, 0.01, 0.03, 0.1), stribeck=True,
                 x_scale=None, armature=True, viscous=True, columns=None,
                 random_state=0):
        super().__init__(degree=1)
        self.chain = chain
        self.friction_eps = friction_eps
        self.stribeck = stribeck
        self.x_scale = x_scale
        self.armature = armature
        self.viscous = viscous
        self.columns = columns
        self.random_state = random_state

    # -- fit -------------------------------------------------------------------------
    def fit(self, n_features: int) -> RigidBodyLibrary:
        chain = self.chain if isinstance(self.chain, SerialChain) else \
            SerialChain.from_dict(self.chain)
        n = chain.n
        if int(n_features) != 3 * n:
            raise PwmpError(f"the rigid-body library of a {n}-axis chain needs {3 * n} "
                            f"features (q, qd, qdd), got {n_features}")
        scale = np.ones(3 * n) if self.x_scale is None else \
            np.asarray(self.x_scale, dtype=float).reshape(-1)
        if scale.shape != (3 * n,) or not np.all(np.isfinite(scale) & (scale > 0)):
            raise PwmpError(f"x_scale must hold {3 * n} positive scales")
        eps = self._eps()
        if not eps or min(eps) <= 0:
            raise PwmpError("friction_eps must hold positive scales")
        self.chain_, self.x_scale_ = chain, scale
        self._eps_col = np.array(eps, dtype=float)[:, None]
        self.__dict__.pop("dependence_", None)   # a refit measures it again
        if self.columns is None:
            Y = joint_torque_regressor(chain, *self._probe_states())
            cols = [(i, c // 10, c % 10) for i in range(n)
                    for c in independent_columns(Y[:, i, :])]
        else:
            cols = [tuple(int(v) for v in c) for c in self.columns]
            if any(len(c) != 3 or not (0 <= c[0] <= c[1] < n and 0 <= c[2] < 10)
                   for c in cols):
                raise PwmpError(f"regressor columns must be (axis, link, parameter) "
                                f"with axis <= link < {n}, parameter < 10")
        self.columns_ = np.array(cols, dtype=np.int64).reshape(-1, 3)
        n_fric = len(friction_names(n, eps, self.stribeck))
        per_joint = np.arange(1, n + 1)
        self.feature_axis_ = np.concatenate(
            [self.columns_[:, 0] + 1, *([per_joint] * (bool(self.viscous)
                                                      + bool(self.armature))),
             np.tile(per_joint, n_fric // n)]).astype(np.int64)
        return super().fit(n_features)

    @functools.cached_property
    def dependence_(self) -> np.ndarray:
        """(n_g, n_x) bool, measured on first use (:meth:`_dependence`): only the
        domain rule of a fit and model files without domain features read it, so a
        loaded model does not pay for it at start-up."""
        check_is_fitted(self, "columns_")
        return self._dependence(self._probe_states())

    def _eps(self) -> tuple[float, ...]:
        return friction_scales(self.friction_eps)

    def _probe_states(self) -> tuple[np.ndarray, ...]:
        """4·max(60, 10 n) seeded random (q, q̇, q̈) rows of the chain: q within the
        limits (and ±π), q̇, q̈ in ±1."""
        chain = self.chain_
        k = 4 * max(60, 10 * chain.n)
        rng = np.random.default_rng(self.random_state)
        lo, hi = chain.lower.copy(), chain.upper.copy()
        rot = np.array([c == "R" for c in chain.kinds])
        lo[rot], hi[rot] = np.maximum(lo[rot], -np.pi), np.minimum(hi[rot], np.pi)
        q = rng.uniform(lo, hi, (k, chain.n))
        return q, rng.uniform(-1, 1, (k, chain.n)), rng.uniform(-1, 1, (k, chain.n))

    def _dependence(self, states) -> np.ndarray:
        """(n_g, n_x): a base feature reads feature k when redrawing column k of the
        probe states changes it (regressor columns), or by definition (friction)."""
        n = self.chain_.n
        n_reg = self.columns_.shape[0]
        n_g = self.feature_axis_.shape[0]
        dep = np.zeros((n_g, 3 * n), dtype=bool)
        rng = np.random.default_rng([int(self.random_state), 1])
        base = self._regressor_columns(*states)
        tol = 1e-9 * max(1.0, float(np.abs(base).max(initial=0.0)))
        for k in range(3 * n):
            moved = [s.copy() for s in states]
            col = moved[k // n][:, k % n]
            moved[k // n][:, k % n] = col + rng.uniform(0.5, 1.5, col.shape)
            diff = np.abs(self._regressor_columns(*moved) - base).max(axis=0)
            dep[:n_reg, k] = diff > tol
        j = n_reg
        if self.viscous:
            dep[j:j + n, n:2 * n] = np.eye(n, dtype=bool)
            j += n
        if self.armature:
            dep[j:j + n, 2 * n:] = np.eye(n, dtype=bool)
            j += n
        for r in range(j, n_g):
            dep[r, n + (r - j) % n] = True
        return dep

    def _regressor_columns(self, q, qd, qdd) -> np.ndarray:
        c = self.columns_
        return regressor_columns(self.chain_, q, qd, qdd, c[:, 0],
                                 10 * c[:, 1] + c[:, 2])

    # -- names, terms ----------------------------------------------------------------
    def _base_names(self, n_features):
        n = n_features // 3
        names = [f"Y{a + 1}[link{lk + 1}.{PARAMETER_NAMES[p]}]"
                 for a, lk, p in self.columns_]
        if self.viscous:
            names += [f"qd{i}" for i in range(1, n + 1)]
        if self.armature:
            names += [f"qdd{i}" for i in range(1, n + 1)]
        return names + friction_names(n, self._eps(), self.stribeck)

    def axis_terms(self, axis: int) -> np.ndarray:
        """The constant, axis ``axis``'s own regressor columns and its joint's
        friction and armature terms (indices into ``exponents_``)."""
        check_is_fitted(self, "exponents_")
        used = self.exponents_ > 0
        own = self.feature_axis_ == int(axis)
        return np.flatnonzero(~(used & ~own[None, :]).any(axis=1))

    def _own_rows(self, axis: int, terms):
        """Of ``terms``: the base feature of each term (−1: not a single feature), the
        terms that are ``axis``'s own features, those of them that are regressor
        columns, and on the probe states row ``axis`` of the full regressor with the
        columns of those terms."""
        check_is_fitted(self, "exponents_")
        terms = np.asarray(terms, dtype=np.int64)
        n_reg = self.columns_.shape[0]
        base = np.where(self.exponents_[terms].sum(axis=1) == 1,
                        np.argmax(self.exponents_[terms], axis=1), -1)
        own = (base >= 0) & (self.feature_axis_[np.maximum(base, 0)] == int(axis))
        reg = np.flatnonzero(own & (base < n_reg))
        Y = joint_torque_regressor(self.chain_, *self._probe_states())[:, int(axis) - 1, :]
        c = self.columns_[base[reg]]
        return base, own, reg, Y, Y[:, 10 * c[:, 1] + c[:, 2]]

    def context_directions(self, axis: int, terms) -> tuple[np.ndarray, np.ndarray]:
        """What a hidden context may change in axis ``axis``'s coefficients on ``terms``
        (mode ``"clustered"``, ``context_terms="payload"``).

        A payload or a tool changes the last link's inertial parameters θ_n alone, the
        same Δθ_n in every τ_i = Y_i θ (eq. 16's θ' of a context); warmth changes each
        joint's own friction. Returns ``T`` (p, 10), the coefficient change per unit Δθ_n
        (a last-link column the library dropped as dependent is written in the kept
        columns of that row, by least squares on the probe states), and the positions in
        ``terms`` of the joint's viscous and friction features.
        """
        base, own, reg, Y, kept = self._own_rows(axis, terms)
        n, n_reg = self.chain_.n, self.columns_.shape[0]
        last = Y[:, 10 * (n - 1):]
        T = np.zeros((base.size, 10))
        T[reg] = np.linalg.lstsq(kept, last, rcond=None)[0]
        miss = np.linalg.norm(last - kept @ T[reg]) / max(np.linalg.norm(last), 1e-300)
        if miss > 1e-6:
            raise PwmpError(f"axis {axis}: its terms do not span the last link's "
                            f"regressor columns (relative miss {miss:.1e})")
        arm = n_reg + n * bool(self.viscous)           # armature features, if any
        rotor = (base >= arm) & (base < arm + n * bool(self.armature))
        return T, np.flatnonzero(own & (base >= n_reg) & ~rotor)

    def parameter_map(self, axis: int, terms) -> tuple[np.ndarray, np.ndarray]:
        """How the inertial parameters θ of every link (10 n, Pinocchio's order per
        link) enter axis ``axis``'s coefficients on ``terms``: ``L`` (p, 10 n) with
        coefficients = L θ on the axis' regressor terms (τ_a = Y_a θ written in the
        columns the library kept, by least squares on the probe states), and the
        positions of the other terms (constant, friction, armature), which θ does not
        set. One θ for every axis is what makes the fit of all axes one identification
        (:class:`~pwmp.models.fit.payload_range.PayloadRangeFitter`)."""
        base, _, reg, Y, kept = self._own_rows(axis, terms)
        L = np.zeros((base.size, Y.shape[1]))
        L[reg] = np.linalg.lstsq(kept, Y, rcond=None)[0]
        miss = np.linalg.norm(Y - kept @ L[reg]) / max(np.linalg.norm(Y), 1e-300)
        if miss > 1e-6:
            raise PwmpError(f"axis {axis}: its terms do not span its regressor row "
                            f"(relative miss {miss:.1e}); fit with --no-shared-parameters")
        return L, np.setdiff1d(np.arange(base.size), reg)

    def periodic_columns(self) -> dict[int, float]:
        """Feature column → radians per normalised unit of each rotary joint (its
        angle enters through rotations, i.e. sin and cos, only)."""
        check_is_fitted(self, "x_scale_")
        return {i: float(self.x_scale_[i]) for i, k in enumerate(self.chain_.kinds)
                if k == "R"}

    # -- evaluation ------------------------------------------------------------------
    def _base_into(self, X: np.ndarray, out: np.ndarray) -> None:
        """g(X) into the first columns of ``out``, in row chunks of
        :data:`~pwmp.models.core.regressor.CHUNK_ROWS` (each row's values do not
        depend on the chunking)."""
        check_is_fitted(self, "exponents_")
        n = self.chain_.n
        if X.ndim != 2 or X.shape[1] != 3 * n:
            raise PwmpError(f"expected features of shape (rows, {3 * n}), got "
                            f"{X.shape}")
        n_reg = self.columns_.shape[0]
        # chunked here too, not only in regressor_columns: its result is a new array,
        # and on all rows at once that is a second output-sized copy (+90–140 MB peak
        # on 160 k rows, benchmarks/rigid_body_benchmark.py)
        for s in range(0, X.shape[0], CHUNK_ROWS):
            P = X[s:s + CHUNK_ROWS] * self.x_scale_
            out[s:s + CHUNK_ROWS, :n_reg] = self._regressor_columns(
                P[:, :n], P[:, n:2 * n], P[:, 2 * n:])
        c = n_reg
        if self.viscous:
            out[:, c:c + n] = X[:, n:2 * n]
            c += n
        if self.armature:
            out[:, c:c + n] = X[:, 2 * n:]
            c += n
        friction_into(X[:, n:2 * n], self._eps_col, self.stribeck, out[:, c:])

    # -- persistence -----------------------------------------------------------------
    def to_dict(self):
        d = super().to_dict()
        d.update(chain=self.chain_.to_dict(), columns=self.columns_.tolist(),
                 friction_eps=list(self._eps()), stribeck=bool(self.stribeck),
                 x_scale=self.x_scale_.tolist(), armature=bool(self.armature),
                 viscous=bool(self.viscous), random_state=int(self.random_state))
        return d


def rigid_body_from_dict(d: dict) -> RigidBodyLibrary:
    """The library of :meth:`RigidBodyLibrary.to_dict` (the same columns, fitted)."""
    try:
        lib = RigidBodyLibrary(SerialChain.from_dict(d["chain"]),
                               friction_eps=tuple(d["friction_eps"]),
                               stribeck=bool(d["stribeck"]), x_scale=list(d["x_scale"]),
                               armature=bool(d["armature"]), viscous=bool(d["viscous"]),
                               columns=[list(c) for c in d["columns"]],
                               random_state=int(d.get("random_state", 0)))
        n_features = int(d["n_features_in"])
    except (KeyError, TypeError, ValueError) as exc:
        raise PwmpError(f"not a rigid-body library ({exc!r})") from None
    return lib.fit(n_features)


def make_rigid_body_library(*, n_features: int, chain=None, axis_kinds=None,
                            **params) -> RigidBodyLibrary:
    """:class:`RigidBodyLibrary` fitted to ``n_features`` (``make_library``'s
    ``"rigid_body"``); ``axis_kinds``, when given, must be the chain's kinds."""
    if chain is None:
        raise PwmpError("the rigid_body library needs the arm's kinematic chain "
                        "(a URDF)")
    if not isinstance(chain, SerialChain):
        chain = SerialChain.from_dict(chain)
    if axis_kinds is not None and "".join(axis_kinds) != chain.kinds:
        raise PwmpError(f"axis kinds {''.join(axis_kinds)!r} differ from the URDF "
                        f"chain's {chain.kinds!r}")
    return RigidBodyLibrary(chain, **params).fit(n_features)
