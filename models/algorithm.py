"""Algorithm 1: identification of the set of polynomials {P_k} of one axis.

Two modes share every step (random centre, hypercube of ≥ N_min samples, sparse fit,
acceptance test of eq. (22), removal of every remaining sample the polynomial explains):

``"literal"`` — the paper: fit on the whole cube, accept on the same samples, every
    polynomial valid everywhere.
``"grown"`` (default) — fit on part of the cube and accept on its held-out part; then
    refit on the remaining samples the polynomial explains, repeatedly while that
    inlier set keeps growing (so a polynomial becomes as global as the data allow and
    few polynomials are needed), and give each polynomial a validity domain (the box of
    the samples it explains). Fewer candidates in the min of eq. (5) means fewer ways
    for a faulty sample to be "explained" (Remark 1).

Neighbourhoods come from one k-d tree in the L∞ norm (hypercubes of eq. (20)), rebuilt
only when half of its points have been removed, never from rescanning the data.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np
from scipy.spatial import cKDTree

from models.errors import PwmpError
from models.library import FeatureLibrary
from models.polyset import PolynomialSet
from models.solvers import SparseSolver

MODES = ("grown", "literal")


def accept(residual: np.ndarray, y_ref: float, th: float, q: float = 95.0) -> bool:
    """Acceptance test of eq. (22): percentile(|e|, q) / median|y| ≤ th."""
    if residual.size == 0:
        return False
    return float(np.percentile(np.abs(residual), q)) / y_ref <= th


def cube_radius(dist: float, rho0: float, growth: float) -> float:
    """Smallest ρ = ρ0·growth^k (k ≥ 0) with ρ ≥ dist: the paper's ρ schedule."""
    if dist <= rho0:
        return rho0
    k = math.ceil(math.log(dist / rho0) / math.log(growth) - 1e-12)
    return rho0 * growth ** k


class _Neighbourhoods:
    """Hypercube queries over the remaining samples, with lazy tree rebuilds."""

    def __init__(self, Xn: np.ndarray, remaining: np.ndarray):
        self.Xn = Xn
        self.rebuilds = 0
        self._build(remaining)

    def _build(self, remaining):
        self.idx = np.flatnonzero(remaining)
        self.tree = cKDTree(self.Xn[self.idx])
        self.rebuilds += 1

    def cube(self, centre: int, remaining: np.ndarray, n_min: int, rho0: float,
             growth: float) -> np.ndarray:
        """Rows of remaining samples in H_ρ(x_centre) with card ≥ n_min (Step 2)."""
        if remaining[self.idx].sum() < 0.5 * self.idx.size:
            self._build(remaining)
        x = self.Xn[centre]
        k = min(self.idx.size, 2 * n_min)
        while True:
            dist, nb = self.tree.query(x, k=k, p=np.inf)
            rows = self.idx[np.atleast_1d(nb)]
            alive = remaining[rows]
            if alive.sum() >= n_min or k == self.idx.size:
                break
            k = min(self.idx.size, 4 * k)
        dist = np.atleast_1d(dist)[alive]
        d_nmin = dist[min(n_min, dist.size) - 1]
        rho = cube_radius(float(d_nmin), rho0, growth)
        hits = self.idx[self.tree.query_ball_point(x, rho, p=np.inf)]
        return np.sort(hits[remaining[hits]])


@dataclass
class _Poly:
    terms: np.ndarray
    coefs: np.ndarray
    domain: np.ndarray | None = None
    info: dict = field(default_factory=dict)


class PiecewisePolynomialFitter:
    """Algorithm 1 with a pluggable feature library and sparse solver (PySINDy split).

    Parameters
    ----------
    library : fitted :class:`~models.library.FeatureLibrary`.
    solver : :class:`~models.solvers.SparseSolver` (S of eq. 16).
    th : precision threshold of eq. (22) (acceptance and removal).
    n_min, rho0, growth : hypercube of ≥ N_min samples, initial size, growth rate.
    q : percentile of the acceptance test (22).
    max_iter : iterations of the while loop (accepted or not).
    max_failures : stop after this many consecutive rejections (an addition to the
        paper: the leftovers are samples no polynomial of the library explains).
    mode : ``"grown"`` or ``"literal"`` (see module docstring).
    holdout : fraction of the cube held out for the acceptance test (grown mode).
    n_grow : maximum refits on the growing inlier set (grown mode).
    min_gain : stop growing when the inlier set grows by less than this fraction.
    grow_th : the refits use the samples within ``grow_th · th`` (a tighter band than
        removal's th, so that a polynomial converges on one consistent regime instead
        of bending to absorb neighbouring ones).
    max_fit_rows : rows subsampled for each refit (bounds memory and time).
    domain_margin : relative margin added to each validity box (grown mode);
        ``None`` disables validity domains.
    random_state : seed of the centre choices and subsamples.
    progress : optional callable receiving one dict per iteration.

    Attributes
    ----------
    polyset_ : the fitted :class:`~models.polyset.PolynomialSet`.
    history_ : per-iteration dicts (Fig. 5): iteration, accepted, n_models,
        remaining_pct, n_coeffs.
    y_ref_ : median |y| of the training target, the scale of eq. (22).
    n_iter_, fit_seconds_, remaining_ : iterations run, wall time, leftover rows.
    """

    def __init__(self, library: FeatureLibrary, solver: SparseSolver, *, th: float = 0.3,
                 n_min: int = 100, rho0: float = 0.02, growth: float = 1.2,
                 q: float = 95.0, max_iter: int = 2000, max_failures: int = 60,
                 mode: str = "grown", holdout: float = 0.3, n_grow: int = 8,
                 min_gain: float = 0.01, grow_th: float = 0.5,
                 max_fit_rows: int = 3000,
                 domain_margin: float | None = 0.02, random_state: int = 0,
                 progress=None):
        self.library = library
        self.solver = solver
        self.th = th
        self.n_min = n_min
        self.rho0 = rho0
        self.growth = growth
        self.q = q
        self.max_iter = max_iter
        self.max_failures = max_failures
        self.mode = mode
        self.holdout = holdout
        self.n_grow = n_grow
        self.min_gain = min_gain
        self.grow_th = grow_th
        self.max_fit_rows = max_fit_rows
        self.domain_margin = domain_margin
        self.random_state = random_state
        self.progress = progress

    def _validate(self, Xn, y):
        Xn = np.asarray(Xn, dtype=float)
        y = np.asarray(y, dtype=float).ravel()
        if Xn.ndim != 2 or Xn.shape[0] != y.shape[0]:
            raise PwmpError(f"features {Xn.shape} and target {y.shape} do not match")
        if Xn.shape[1] != self.library.n_features_in_:
            raise PwmpError(f"library expects {self.library.n_features_in_} features, "
                            f"got {Xn.shape[1]}")
        if not (np.isfinite(Xn).all() and np.isfinite(y).all()):
            raise PwmpError("training features and target must be finite")
        if self.mode not in MODES:
            raise PwmpError(f"unknown mode {self.mode!r} (choose from {MODES})")
        if not self.th > 0 or self.n_min < 2 or not self.growth > 1 or self.rho0 <= 0:
            raise PwmpError("need th > 0, n_min >= 2, growth > 1, rho0 > 0")
        if Xn.shape[0] <= self.n_min:
            raise PwmpError(f"{Xn.shape[0]} training samples, need more than "
                            f"N_min = {self.n_min}")
        return Xn, y

    # -- the pieces --------------------------------------------------------------
    def _fit_rows(self, Xn, y, rows, tol):
        Phi = self.library.evaluate(Xn[rows])
        coef = self.solver.solve(Phi, y[rows], tol=tol)
        terms = np.flatnonzero(coef)
        return terms, coef[terms]

    def _errors(self, Xn, y, rows, terms, coefs):
        if terms.size == 0:
            return y[rows].copy()
        return y[rows] - self.library.evaluate(Xn[rows], terms) @ coefs

    def _domain(self, Xn, rows):
        if self.domain_margin is None or rows.size == 0:
            return None
        lo, hi = Xn[rows].min(axis=0), Xn[rows].max(axis=0)
        pad = self.domain_margin * np.maximum(hi - lo, 1e-6)
        return np.stack([lo - pad, hi + pad], axis=1)

    def _grow(self, Xn, y, remaining_rows, terms, coefs, hold, y_ref, tol, rng):
        """Refit on the remaining samples it explains while that set keeps growing.

        Each refit is fitted on a subsample of the current inliers and must pass the
        acceptance test (22) on inliers it was not fitted on and on the seed cube's
        held-out samples; otherwise growth stops at the previous polynomial.
        """
        n_in = -1
        for _ in range(self.n_grow):
            err = self._errors(Xn, y, remaining_rows, terms, coefs)
            inl = remaining_rows[np.abs(err) / y_ref <= self.grow_th * self.th]
            if inl.size <= n_in * (1.0 + self.min_gain):
                break
            n_in = inl.size
            perm = rng.permutation(inl)
            n_fit = min(self.max_fit_rows, int(round((1 - self.holdout) * perm.size)))
            fit_rows = np.sort(perm[:n_fit])
            check = np.concatenate([perm[n_fit:n_fit + self.max_fit_rows], hold])
            new_terms, new_coefs = self._fit_rows(Xn, y, fit_rows, tol)
            if not accept(self._errors(Xn, y, check, new_terms, new_coefs), y_ref,
                          self.th, self.q):
                break
            terms, coefs = new_terms, new_coefs
        return terms, coefs

    # -- Algorithm 1 -------------------------------------------------------------
    def fit(self, Xn: np.ndarray, y: np.ndarray) -> PiecewisePolynomialFitter:
        """Run Algorithm 1 on normalised features ``Xn`` (n, n_x) and target ``y``."""
        Xn, y = self._validate(Xn, y)
        t0 = time.perf_counter()
        rng = np.random.default_rng(self.random_state)
        n = Xn.shape[0]
        y_ref = float(np.median(np.abs(y)))
        if not y_ref > 0:
            raise PwmpError("median |y| of the training target is zero")
        tol = self.th * y_ref
        remaining = np.ones(n, dtype=bool)
        nbh = _Neighbourhoods(Xn, remaining)
        polys: list[_Poly] = []
        history = []
        failures = 0
        i = 0
        n_rem = n
        while n_rem > self.n_min and i < self.max_iter and failures < self.max_failures:
            rem_rows = np.flatnonzero(remaining)
            centre = int(rem_rows[rng.integers(rem_rows.size)])          # Step 1
            cube = nbh.cube(centre, remaining, self.n_min, self.rho0, self.growth)  # 2
            if self.mode == "literal":
                fit_rows = hold = cube
            else:
                perm = rng.permutation(cube)
                n_hold = max(1, int(round(self.holdout * cube.size)))
                hold, fit_rows = np.sort(perm[:n_hold]), np.sort(perm[n_hold:])
            terms, coefs = self._fit_rows(Xn, y, fit_rows, tol)               # Step 3
            ok = accept(self._errors(Xn, y, hold, terms, coefs), y_ref, self.th,
                        self.q)                                               # Step 4
            if ok:
                if self.mode == "grown":
                    terms, coefs = self._grow(Xn, y, rem_rows, terms, coefs, hold,
                                              y_ref, tol, rng)
                err = self._errors(Xn, y, rem_rows, terms, coefs)
                explained = rem_rows[np.abs(err) / y_ref <= self.th]          # Step 5
                domain = None if self.mode == "literal" else self._domain(Xn, explained)
                polys.append(_Poly(terms, coefs, domain,
                                   {"centre": centre, "cube": int(cube.size),
                                    "explained": int(explained.size)}))
                remaining[explained] = False
                n_rem = int(remaining.sum())
                failures = 0
            else:
                failures += 1
            i += 1
            rec = {"iteration": i, "accepted": bool(ok), "n_models": len(polys),
                   "remaining_pct": 100.0 * n_rem / n,
                   "n_coeffs": int(sum(p.terms.size for p in polys))}
            history.append(rec)
            if self.progress is not None:
                self.progress(rec)
        domains = None
        if self.mode == "grown" and self.domain_margin is not None and polys:
            domains = np.stack([p.domain for p in polys])
        self.polyset_ = PolynomialSet(self.library, [p.terms for p in polys],
                                      [p.coefs for p in polys], domains)
        self.polys_info_ = [p.info for p in polys]
        self.history_ = history
        self.y_ref_ = y_ref
        self.n_iter_ = i
        self.remaining_ = n_rem
        self.tree_rebuilds_ = nbh.rebuilds
        self.fit_seconds_ = time.perf_counter() - t0
        return self
