"""Feature libraries: base features g(x) and the monomials over them (eqs. 8–9).

A library maps normalised features x (n, n_x) to base features g(x) (n, n_g) and
offers every monomial Π g_l^{p_l} of total degree ≤ d as a candidate term. Polynomials
store the exponents of their active terms only, and evaluation computes only those
columns (:meth:`FeatureLibrary.evaluate`), so no dense (n × n_c) matrix of the whole
data is ever built.

- :class:`MonomialLibrary`: g(x) = x, the paper's monomials of eq. (8).
- :class:`ManipulatorLibrary`: g = (sin q, cos q of rotary joints, prismatic q, q̇, q̈,
  tanh(q̇/ε)) — the functions rigid-body dynamics and friction are made of.
"""

from __future__ import annotations

from itertools import combinations_with_replacement
from math import comb

import numpy as np

from pwmp.models.core.errors import PwmpError, check_is_fitted


def exponent_table(n_vars: int, degree: int) -> np.ndarray:
    """All exponent vectors of total degree ≤ ``degree`` in ``n_vars`` variables.

    Returns an int8 array (n_c, n_vars), graded order, constant term first; its length
    is C(n_vars + d, d) of eq. (9).
    """
    rows = [np.zeros(n_vars, dtype=np.int8)]
    for deg in range(1, degree + 1):
        for combo in combinations_with_replacement(range(n_vars), deg):
            e = np.zeros(n_vars, dtype=np.int8)
            for v in combo:
                e[v] += 1
            rows.append(e)
    table = np.array(rows, dtype=np.int8)
    if table.shape[0] != comb(n_vars + degree, degree):  # pragma: no cover - invariant
        raise AssertionError("exponent table size differs from eq. (9)")
    return table


def monomial_slots(exponents: np.ndarray, n_vars: int) -> np.ndarray:
    """Each term as the list of its variables repeated by exponent (n_t, degree).

    Slots past a term's degree point at column ``n_vars``, a column of ones, so that
    every term is the product of the same number of gathered columns.
    """
    exponents = np.asarray(exponents)
    deg = int(exponents.sum(axis=1).max(initial=0)) if exponents.size else 0
    slots = np.full((exponents.shape[0], max(deg, 1)), n_vars, dtype=np.int64)
    for j, e in enumerate(exponents):
        vars_ = np.repeat(np.arange(n_vars), e.astype(np.int64))
        slots[j, :vars_.size] = vars_
    return slots


def evaluate_monomials(G: np.ndarray, exponents: np.ndarray,
                       slots: np.ndarray | None = None) -> np.ndarray:
    """Columns Π_l G[:, l]^{p_lj} for the exponent rows ``exponents`` (n_t, n_g).

    Vectorised over terms: with a ones column appended to G, term j is the product of
    the columns named by its slots (see :func:`monomial_slots`).
    """
    G = np.asarray(G, dtype=float)
    n, n_g = G.shape
    if slots is None:
        slots = monomial_slots(exponents, n_g)
    if slots.shape[0] == 0:
        return np.ones((n, 0))
    return slot_products(np.concatenate([G, np.ones((n, 1))], axis=1), slots)


def slot_products(G1: np.ndarray, slots: np.ndarray) -> np.ndarray:
    """Term j = Π_s G1[:, slots[j, s]] (n, n_t) of a base with its ones column ``G1``
    (:func:`evaluate_monomials` once G1 is formed; ``slots`` with at least one term)."""
    out = G1[:, slots[:, 0]]
    for s in range(1, slots.shape[1]):
        out *= G1[:, slots[:, s]]
    return out


class FeatureLibrary:
    """Base class: ``fit`` learns the base-feature layout, ``evaluate`` the terms.

    Subclasses implement :meth:`base` (x → g(x)) and :meth:`_base_names`.
    """

    kind = "abstract"

    def __init__(self, degree: int = 3):
        self.degree = degree

    # -- learned layout ----------------------------------------------------------
    def fit(self, n_features: int) -> FeatureLibrary:
        """Set up the term table for x with ``n_features`` columns; returns self."""
        if self.degree < 1:
            raise PwmpError("library degree must be >= 1")
        self.n_features_in_ = int(n_features)
        self.base_names_ = self._base_names(self.n_features_in_)
        table = exponent_table(len(self.base_names_), self.degree)
        self.exponents_ = table[self._keep_terms(table)]
        self.slots_ = monomial_slots(self.exponents_, len(self.base_names_))
        return self

    def _keep_terms(self, table: np.ndarray) -> np.ndarray:
        return np.ones(table.shape[0], dtype=bool)

    @property
    def n_terms(self) -> int:
        check_is_fitted(self, "exponents_")
        return int(self.exponents_.shape[0])

    def base(self, X: np.ndarray) -> np.ndarray:  # pragma: no cover - abstract
        raise NotImplementedError

    def base_ones(self, X: np.ndarray) -> np.ndarray:
        """``base(X)`` with a column of ones appended: the ``G1`` that
        :func:`evaluate_monomials` gathers term factors from."""
        G = self.base(X)
        return np.concatenate([G, np.ones((G.shape[0], 1))], axis=1)

    def _base_names(self, n_features: int) -> list[str]:  # pragma: no cover
        raise NotImplementedError

    def evaluate(self, X: np.ndarray, terms: np.ndarray | None = None) -> np.ndarray:
        """Φ restricted to ``terms`` (indices into ``exponents_``; all when None)."""
        check_is_fitted(self, "exponents_")
        G = self.base(X)
        if terms is None:
            return evaluate_monomials(G, self.exponents_, self.slots_)
        terms = np.asarray(terms)
        return evaluate_monomials(G, self.exponents_[terms], self.slots_[terms])

    def axis_terms(self, axis: int) -> np.ndarray | None:
        """Indices into ``exponents_`` of the terms axis ``axis`` (1-based) may use;
        None: every term."""
        return None

    def term_names(self, terms=None) -> list[str]:
        check_is_fitted(self, "exponents_")
        ex = self.exponents_ if terms is None else self.exponents_[np.asarray(terms)]
        names = []
        for e in ex:
            parts = [self.base_names_[v] + (f"^{int(e[v])}" if e[v] > 1 else "")
                     for v in np.flatnonzero(e)]
            names.append("*".join(parts) if parts else "1")
        return names

    def to_dict(self) -> dict:
        check_is_fitted(self, "exponents_")
        return {"kind": self.kind, "degree": self.degree,
                "n_features_in": self.n_features_in_}

    @staticmethod
    def from_dict(d: dict) -> FeatureLibrary:
        kind = d.get("kind")
        if kind == MonomialLibrary.kind:
            lib = MonomialLibrary(degree=d["degree"])
        elif kind == ManipulatorLibrary.kind:
            lib = ManipulatorLibrary(axis_kinds=tuple(d["axis_kinds"]),
                                     degree=d["degree"],
                                     friction_eps=tuple(d["friction_eps"]),
                                     stribeck=bool(d.get("stribeck", False)),
                                     friction_degree=int(d.get("friction_degree", 1)),
                                     q_scale=tuple(d["q_scale"]))
        elif kind == "rigid_body":
            from pwmp.models.core.rigid_body import rigid_body_from_dict
            return rigid_body_from_dict(d)
        else:
            raise PwmpError(f"unknown feature library {kind!r}")
        return lib.fit(d["n_features_in"])


class MonomialLibrary(FeatureLibrary):
    """Monomials of the normalised features themselves (eq. 8): g(x) = x."""

    kind = "monomial"

    def base(self, X):
        return np.asarray(X, dtype=float)

    def _base_names(self, n_features):
        if n_features % 3:
            return [f"x{i}" for i in range(1, n_features + 1)]
        n = n_features // 3
        return ([f"q{i}" for i in range(1, n + 1)] + [f"qd{i}" for i in range(1, n + 1)]
                + [f"qdd{i}" for i in range(1, n + 1)])


class WrittenInPlace:
    """``base``/``base_ones`` of a library that writes g(X) into a preallocated array
    (``_base_into(X, out)``), so that ``base_ones`` needs no concatenation copy."""

    def base(self, X):
        X = np.asarray(X, dtype=float)
        out = np.empty((X.shape[0], len(self.base_names_)))
        self._base_into(X, out)
        return out

    def base_ones(self, X):
        X = np.asarray(X, dtype=float)
        out = np.empty((X.shape[0], len(self.base_names_) + 1))
        self._base_into(X, out)
        out[:, -1] = 1.0
        return out


class ManipulatorLibrary(WrittenInPlace, FeatureLibrary):
    """Base functions of manipulator dynamics, then monomials of degree ≤ d over them.

    Kinematic base features: for rotary joint i, sin q_i and cos q_i (q in rad,
    recovered from the normalised x with ``q_scale``); for prismatic joint i, q_i
    (normalised); for every joint q̇_i and q̈_i (normalised). Rigid-body dynamics are
    polynomials of degree ≤ 3 in these (e.g. cos q2 · q̈1, sin q2 · q̇1 · q̇2).
    Friction dictionary, per joint and scale ε_k (normalised velocity units): the smooth
    sign tanh(q̇_i/ε_k) and, with ``stribeck``, the Stribeck hump
    tanh(q̇_i/ε_1) · exp(−(q̇_i/ε_k)²). Friction terms enter in products of total
    degree ≤ ``friction_degree`` only (1: additively, as joint friction does).
    Terms with cos² are dropped (cos² = 1 − sin² is collinear with the constant).

    Parameters
    ----------
    axis_kinds : one of "R" (rotary) / "P" (prismatic) per axis.
    degree : maximum total degree of the kinematic products.
    friction_eps : scales ε_k of the friction dictionary (a number or a tuple).
    stribeck : add the Stribeck hump features.
    friction_degree : maximum total degree of a term holding a friction feature.
    q_scale : normalisation scale of each q column (to recover radians).
    """

    kind = "manipulator"

    def __init__(self, axis_kinds=("R", "R", "P", "R"), degree: int = 3,
                 friction_eps=(0.003, 0.01, 0.03, 0.1), stribeck: bool = True,
                 friction_degree: int = 1, q_scale=None):
        super().__init__(degree=degree)
        self.axis_kinds = tuple(axis_kinds)
        self.friction_eps = friction_eps
        self.stribeck = stribeck
        self.friction_degree = friction_degree
        self.q_scale = None if q_scale is None else tuple(float(s) for s in q_scale)

    def fit(self, n_features):
        n = n_features // 3
        if n_features % 3 or len(self.axis_kinds) != n or any(
                k not in ("R", "P") for k in self.axis_kinds):
            raise PwmpError(
                f"axis_kinds must give R or P for each of the {n} axes, "
                f"got {self.axis_kinds!r}")
        if self.q_scale is None or len(self.q_scale) != n:
            raise PwmpError("ManipulatorLibrary needs q_scale for every axis")
        if not self._eps() or min(self._eps()) <= 0:
            raise PwmpError("friction_eps must hold positive scales")
        return super().fit(n_features)

    def _eps(self) -> tuple[float, ...]:
        return friction_scales(self.friction_eps)

    def periodic_columns(self) -> dict[int, float]:
        """Feature column → radians per normalised unit of each rotary joint (it
        enters through sin and cos only)."""
        return {i: float(self.q_scale[i]) for i, k in enumerate(self.axis_kinds)
                if k == "R"}

    def _n_kinematic(self, n: int) -> int:
        return sum(2 if k == "R" else 1 for k in self.axis_kinds) + 2 * n

    def _base_names(self, n_features):
        n = n_features // 3
        names = []
        for i, k in enumerate(self.axis_kinds, start=1):
            names += [f"sin(q{i})", f"cos(q{i})"] if k == "R" else [f"q{i}"]
        names += [f"qd{i}" for i in range(1, n + 1)]
        names += [f"qdd{i}" for i in range(1, n + 1)]
        return names + friction_names(n, self._eps(), self.stribeck)

    def _keep_terms(self, table):
        keep = np.ones(table.shape[0], dtype=bool)
        cos_cols = [j for j, nm in enumerate(self.base_names_) if nm.startswith("cos")]
        if cos_cols:
            keep &= ~(table[:, cos_cols] >= 2).any(axis=1)
        n_kin = self._n_kinematic(self.n_features_in_ // 3)
        has_friction = table[:, n_kin:].sum(axis=1) > 0
        keep &= ~has_friction | (table.sum(axis=1) <= self.friction_degree)
        return keep

    def _layout(self) -> dict:
        """Where each block of base features goes (built once per configuration)."""
        key = (self.axis_kinds, self.q_scale, self.friction_eps, self.stribeck,
               self.n_features_in_)
        cached = self.__dict__.get("_layout_cache")
        if cached is not None and cached[0] == key:
            return cached[1]
        n = self.n_features_in_ // 3
        rot = [i for i, k in enumerate(self.axis_kinds) if k == "R"]
        pri = [i for i, k in enumerate(self.axis_kinds) if k != "R"]
        col, sin_c, cos_c, pri_c = 0, [], [], []
        for k in self.axis_kinds:
            if k == "R":
                sin_c.append(col)
                cos_c.append(col + 1)
                col += 2
            else:
                pri_c.append(col)
                col += 1
        eps = self._eps()
        layout = {"n": n, "rot": _index(rot), "pri": _index(pri),
                  "q_scale": np.array([self.q_scale[i] for i in rot], dtype=float),
                  "sin": _index(sin_c), "cos": _index(cos_c), "pri_cols": _index(pri_c),
                  "kin": col, "eps": np.array(eps, dtype=float)[:, None],
                  "n_eps": len(eps)}
        self.__dict__["_layout_cache"] = (key, layout)
        return layout

    def _base_into(self, X: np.ndarray, out: np.ndarray) -> None:
        """Write g(X) into the first columns of ``out`` (rows of X).

        Block-wise, but each value is the very operation of the column-by-column
        definition (sin/cos of q·q_scale, tanh(q̇/ε), tanh(q̇/ε₁)·exp(−(q̇/ε)²)), so the
        result does not depend on how many rows are evaluated at once.
        """
        L = self._layout()
        n = L["n"]
        if L["q_scale"].size:
            ang = X[:, L["rot"]] * L["q_scale"]
            out[:, L["sin"]] = np.sin(ang)
            out[:, L["cos"]] = np.cos(ang)
        if L["pri"] is not None:
            out[:, L["pri_cols"]] = X[:, L["pri"]]
        c = L["kin"]
        out[:, c:c + 2 * n] = X[:, n:3 * n]             # q̇ then q̈
        c += 2 * n
        friction_into(X[:, n:2 * n], L["eps"], self.stribeck, out[:, c:])

    def to_dict(self):
        d = super().to_dict()
        d.update(axis_kinds=list(self.axis_kinds), friction_eps=list(self._eps()),
                 stribeck=self.stribeck, friction_degree=self.friction_degree,
                 q_scale=list(self.q_scale))
        return d


def friction_scales(eps) -> tuple[float, ...]:
    """The scales ε_k of a ``friction_eps`` setting (a number or a sequence)."""
    if isinstance(eps, (tuple, list)):
        return tuple(float(v) for v in eps)
    return (float(eps),)


def friction_names(n: int, eps, stribeck: bool) -> list[str]:
    """Names of :func:`friction_into`'s columns for joints 1..n: tanh(qd_i/ε_k) for
    each scale (scale-major), then with ``stribeck`` the humps
    tanh(qd_i/ε_1)·exp(−(qd_i/ε_k)²)."""
    names = [f"tanh(qd{i}/{e:g})" for e in eps for i in range(1, n + 1)]
    if stribeck:
        names += [f"tanh(qd{i}/{eps[0]:g})*exp(-(qd{i}/{e:g})^2)"
                  for e in eps for i in range(1, n + 1)]
    return names


def friction_into(vel: np.ndarray, eps: np.ndarray, stribeck: bool,
                  out: np.ndarray) -> None:
    """The friction dictionary of normalised velocities ``vel`` (rows, n) written
    into the first columns of ``out``, in :func:`friction_names` order: the smooth sign
    tanh(q̇_i/ε_k) and the Stribeck hump tanh(q̇_i/ε_1)·exp(−(q̇_i/ε_k)²); ``eps`` is
    the (n_eps, 1) column of scales."""
    rows, n = vel.shape
    m = eps.shape[0] * n
    ratio = vel[:, None, :] / eps                   # (rows, n_eps, n): q̇_i / ε_k
    sign = np.tanh(ratio)
    out[:, :m] = sign.reshape(rows, m)
    if stribeck:
        hump = sign[:, :1, :] * np.exp(-(ratio ** 2))  # tanh(q̇/ε₁)·exp(−(q̇/ε_k)²)
        out[:, m:2 * m] = hump.reshape(rows, m)


def _index(cols: list[int]):
    """Column selector: a slice when the columns are evenly spaced (cheaper to index
    with than an integer array), else an index array; None when there are none."""
    if not cols:
        return None
    step = cols[1] - cols[0] if len(cols) > 1 else 1
    if step > 0 and all(b - a == step for a, b in zip(cols, cols[1:])):
        return slice(cols[0], cols[-1] + 1, step)
    return np.array(cols, dtype=np.intp)


def make_library(name: str, *, degree: int, n_features: int, q_scale=None,
                 axis_kinds=None, **params) -> FeatureLibrary:
    """Library by name (``"monomial"``, ``"manipulator"`` or ``"rigid_body"``), fitted
    to n_features.

    ``params`` go to the manipulator library (friction_eps, stribeck, friction_degree)
    or to :class:`~pwmp.models.core.rigid_body.RigidBodyLibrary` (chain, a
    SerialChain or its dict, required; x_scale, friction_eps, stribeck, armature,
    viscous). The rigid-body library ignores ``degree`` and ``q_scale`` (its terms are
    its base features, exact at degree 1; x_scale carries the scales of q).
    """
    if name == "rigid_body":
        from pwmp.models.core.rigid_body import make_rigid_body_library
        return make_rigid_body_library(n_features=n_features, axis_kinds=axis_kinds,
                                       **params)
    if name == "monomial":
        return MonomialLibrary(degree=degree).fit(n_features)
    if name == "manipulator":
        n = n_features // 3
        kinds = tuple(axis_kinds) if axis_kinds else ("R",) * n
        return ManipulatorLibrary(axis_kinds=kinds, degree=degree, q_scale=q_scale,
                                  **params).fit(n_features)
    raise PwmpError(f"unknown feature library {name!r} (monomial, manipulator, "
                    "rigid_body)")
