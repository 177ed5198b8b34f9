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

from pwmp.models.core.errors import PwmpError
from pwmp.models.core.library import FeatureLibrary
from pwmp.models.core.polyset import PolynomialSet
from pwmp.models.fit.solvers import SparseSolver

MODES = ("grown", "literal")

#: relative margin of the validity boxes when they are asked for (``FitConfig.domains``)
DOMAIN_MARGIN = 0.02


def accept(residual: np.ndarray, y_ref: float, th: float, q: float = 95.0) -> bool:
    """Acceptance test of eq. (22): percentile(|e|, q) / median|y| ≤ th."""
    if residual.size == 0:
        return False
    return float(np.percentile(np.abs(residual), q)) / y_ref <= th


def reference_scale(y: np.ndarray) -> float:
    """median |y|, the scale of eq. (22); mean |y| when more than half of y is 0.

    (Real controllers log exact zeros at rest: Schunk axes hold 21–32 % of them.)
    """
    a = np.abs(np.asarray(y, dtype=float))
    a = a[np.isfinite(a)]
    med = float(np.median(a)) if a.size else 0.0
    if med > 0:
        return med
    mean = float(a.mean()) if a.size else 0.0
    if not mean > 0:
        raise PwmpError("the target is zero everywhere: nothing to model")
    return mean


def cube_radius(dist: float, rho0: float, growth: float) -> float:
    """Smallest ρ = ρ0·growth^k (k ≥ 0) with ρ ≥ dist: the paper's ρ schedule."""
    if dist <= rho0:
        return rho0
    k = math.ceil(math.log(dist / rho0) / math.log(growth) - 1e-12)
    return rho0 * growth ** k


def validate_training(library: FeatureLibrary, Xn, y, n_min: int):
    """Check a training set at the boundary: shapes, feature count, finiteness."""
    Xn = np.asarray(Xn, dtype=float)
    y = np.asarray(y, dtype=float).ravel()
    if Xn.ndim != 2 or Xn.shape[0] != y.shape[0]:
        raise PwmpError(f"features {Xn.shape} and target {y.shape} do not match")
    if Xn.shape[1] != library.n_features_in_:
        raise PwmpError(f"library expects {library.n_features_in_} features, "
                        f"got {Xn.shape[1]}")
    if not (np.isfinite(Xn).all() and np.isfinite(y).all()):
        raise PwmpError("training features and target must be finite")
    if Xn.shape[0] <= n_min:
        raise PwmpError(f"{Xn.shape[0]} training samples, need more than "
                        f"N_min = {n_min}")
    return Xn, y


def solve_rows(solver: SparseSolver, Phi: np.ndarray, y: np.ndarray, tol):
    """Sparse fit S of eq. (16) on the rows of Φ: (active terms, their coefficients).

    Never more terms than the rows can support (a tenth of them).
    """
    coef = solver.solve(Phi, y, tol=tol, max_terms=max(2, Phi.shape[0] // 10))
    terms = np.flatnonzero(coef)
    return terms, coef[terms]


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
    library : fitted :class:`~pwmp.models.core.library.FeatureLibrary`.
    solver : :class:`~pwmp.models.fit.solvers.SparseSolver` (S of eq. 16).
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
    domain_margin : relative margin added to each validity box (grown mode), e.g.
        :data:`DOMAIN_MARGIN`; ``None`` disables validity domains.
    neighbourhood : ``"cube"`` — the hypercube H_ρ of ≥ N_min samples around the
        centre (eq. 20, the paper); ``"window"`` — the ``n_seed`` remaining samples of
        the centre's trajectory nearest to it in time. The hidden context that makes
        the model implicit (payload, tool, set-point) is constant over a stretch of
        time, so a time window holds one context while spanning a wide region of x;
        an x-space cube mixes contexts and is too small to seed a polynomial that
        extrapolates (measured: see docs/benchmarks.md).
    n_seed : size of a ``"window"`` neighbourhood.
    n_refine : passes of hard-EM refinement after the loop (grown mode): every
        polynomial is refitted on the training samples where it is the closest.
    random_state : seed of the centre choices and subsamples.
    progress : optional callable receiving one dict per iteration.
    terms : the library terms this axis may use (``library.axis_terms``); None: all.

    The defaults are those of ``pwmp fit``: :class:`~pwmp.models.fit.fitting.FitConfig`
    reads its own from this signature (the paper's literal setting is
    ``neighbourhood="cube"``; ``"window"`` needs ``groups`` in :meth:`fit`).

    Attributes
    ----------
    polyset_ : the fitted :class:`~pwmp.models.core.polyset.PolynomialSet`.
    history_ : per-iteration dicts (Fig. 5): iteration, accepted, n_models,
        remaining_pct, n_coeffs.
    y_ref_ : median |y| of the training target, the scale of eq. (22).
    n_iter_, fit_seconds_, remaining_ : iterations run, wall time, leftover rows.
    best_rejected_m95_ : the smallest M_q of (22) among rejected fits — when no
        polynomial is accepted, the th this axis would need.
    """

    def __init__(self, library: FeatureLibrary, solver: SparseSolver, *, th: float = 0.3,
                 n_min: int = 100, rho0: float = 0.02, growth: float = 1.2,
                 q: float = 95.0, max_iter: int = 2000, max_failures: int = 60,
                 mode: str = "grown", holdout: float = 0.3, n_grow: int = 5,
                 min_gain: float = 0.01, grow_th: float = 0.5,
                 max_fit_rows: int = 2000,
                 domain_margin: float | None = None, neighbourhood: str = "window",
                 n_seed: int = 500, n_refine: int = 1, random_state: int = 0,
                 progress=None, terms=None):
        self.library = library
        self.terms = terms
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
        self.neighbourhood = neighbourhood
        self.n_seed = n_seed
        self.n_refine = n_refine
        self.random_state = random_state
        self.progress = progress

    def _validate(self, Xn, y):
        if self.mode not in MODES:
            raise PwmpError(f"unknown mode {self.mode!r} (choose from {MODES})")
        if not self.th > 0 or self.n_min < 2 or not self.growth > 1 or self.rho0 <= 0:
            raise PwmpError("need th > 0, n_min >= 2, growth > 1, rho0 > 0")
        return validate_training(self.library, Xn, y, self.n_min)

    # -- the pieces --------------------------------------------------------------
    def _fit_rows(self, Xn, y, rows, tol):
        t, c = solve_rows(self.solver, self.library.evaluate(Xn[rows], self.terms),
                          y[rows], tol)
        return (t, c) if self.terms is None else (np.asarray(self.terms)[t], c)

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

    def _refit_on(self, Xn, y, pool, terms, coefs, hold, y_ref, tol, rng):
        """One growth step: refit on the samples of ``pool`` within the growth band.

        Returns the new (terms, coefs), or None when the refit fails the acceptance test
        (22) on band samples it was not fitted on plus the seed cube's held-out ones.
        """
        err = self._errors(Xn, y, pool, terms, coefs)
        inl = pool[np.abs(err) / y_ref <= self.grow_th * self.th]
        if inl.size < self.n_min:
            return None, inl.size
        perm = rng.permutation(inl)
        n_fit = min(self.max_fit_rows, int(round((1 - self.holdout) * perm.size)))
        check = np.concatenate([perm[n_fit:n_fit + self.max_fit_rows], hold])
        new_terms, new_coefs = self._fit_rows(Xn, y, np.sort(perm[:n_fit]), tol)
        if not accept(self._errors(Xn, y, check, new_terms, new_coefs), y_ref,
                      self.th, self.q):
            return None, inl.size
        return (new_terms, new_coefs), inl.size

    def _grow(self, Xn, y, remaining_rows, terms, coefs, hold, y_ref, tol, rng):
        """Refit on the remaining samples it explains while that set keeps growing."""
        n_in = -1
        for _ in range(self.n_grow):
            pool = remaining_rows
            if pool.size > 8 * self.max_fit_rows:
                pool = np.sort(rng.choice(pool, 8 * self.max_fit_rows, replace=False))
            new, size = self._refit_on(Xn, y, pool, terms, coefs, hold, y_ref, tol, rng)
            if new is None or size <= n_in * (1.0 + self.min_gain):
                break
            n_in = size
            terms, coefs = new
        return terms, coefs

    def _refine(self, Xn, y, polys, tol, rng):
        """Hard-EM refinement: refit every polynomial on the training samples it wins.

        Each sample goes to the polynomial with the smallest |e| (the argmin of eq. 5);
        each polynomial is refitted on its samples; one that wins fewer than N_min
        samples is dropped. Measured on the simulator: held-out M95 0.23 → 0.14 and
        sensitivity 1.14 → 1.25 on axis 1 at th = 0.3 after one pass.
        """
        for _ in range(self.n_refine):
            if not polys:
                break
            rows_all = np.arange(y.size)
            if rows_all.size > 20 * self.max_fit_rows:
                rows_all = np.sort(rng.choice(rows_all, 20 * self.max_fit_rows,
                                              replace=False))
            err = np.stack([np.abs(self._errors(Xn, y, rows_all, p.terms, p.coefs))
                            for p in polys], axis=1)
            win = np.argmin(err, axis=1)
            kept = []
            for j, p in enumerate(polys):
                rows = rows_all[win == j]
                if rows.size < self.n_min:
                    continue
                if rows.size > self.max_fit_rows:
                    rows = np.sort(rng.choice(rows, self.max_fit_rows, replace=False))
                p.terms, p.coefs = self._fit_rows(Xn, y, rows, tol)
                p.info["refined_on"] = int((win == j).sum())
                kept.append(p)
            polys = kept
        return polys

    def _window(self, centre, remaining, groups, order):
        """The ``n_seed`` remaining samples of the centre's trajectory nearest in time."""
        g = groups[centre]
        rows = order[g]
        rows = rows[remaining[rows]]
        if rows.size <= self.n_seed:
            return rows
        pos = np.searchsorted(rows, centre)
        lo = int(np.clip(pos - self.n_seed // 2, 0, rows.size - self.n_seed))
        return rows[lo:lo + self.n_seed]

    # -- Algorithm 1 -------------------------------------------------------------
    def fit(self, Xn: np.ndarray, y: np.ndarray,
            groups: np.ndarray | None = None) -> PiecewisePolynomialFitter:
        """Run Algorithm 1 on normalised features ``Xn`` (n, n_x) and target ``y``.

        ``groups`` (n,) are the trajectory ids, needed by ``neighbourhood="window"``.
        """
        Xn, y = self._validate(Xn, y)
        use_window = self.neighbourhood == "window"
        groups_, order = None, None
        if use_window:
            if groups is None or np.shape(groups) != (Xn.shape[0],):
                raise PwmpError("neighbourhood='window' needs the trajectory id of "
                                "every sample (groups)")
            _, groups_ = np.unique(np.asarray(groups), return_inverse=True)
            order = [np.flatnonzero(groups_ == g) for g in range(groups_.max() + 1)]
        elif self.neighbourhood != "cube":
            raise PwmpError(f"unknown neighbourhood {self.neighbourhood!r} "
                            "(cube, window)")
        t0 = time.perf_counter()
        rng = np.random.default_rng(self.random_state)
        n = Xn.shape[0]
        y_ref = reference_scale(y)
        tol = self.th * y_ref
        remaining = np.ones(n, dtype=bool)
        nbh = _Neighbourhoods(Xn, remaining)
        polys: list[_Poly] = []
        history = []
        failures = 0
        best_rejected = float("inf")
        i = 0
        n_rem = n
        while n_rem > self.n_min and i < self.max_iter and failures < self.max_failures:
            rem_rows = np.flatnonzero(remaining)
            centre = int(rem_rows[rng.integers(rem_rows.size)])          # Step 1
            if use_window:                                                    # Step 2
                cube = self._window(centre, remaining, groups_, order)
            else:
                cube = nbh.cube(centre, remaining, self.n_min, self.rho0, self.growth)
            if self.mode == "literal":
                fit_rows = hold = cube
            else:
                perm = rng.permutation(cube)
                n_hold = max(1, int(round(self.holdout * cube.size)))
                hold, fit_rows = np.sort(perm[:n_hold]), np.sort(perm[n_hold:])
            if cube.size < self.n_min:  # a trajectory's leftovers: too few to fit
                ok = False
            else:
                terms, coefs = self._fit_rows(Xn, y, fit_rows, tol)           # Step 3
                e_hold = self._errors(Xn, y, hold, terms, coefs)
                ok = accept(e_hold, y_ref, self.th, self.q)                   # Step 4
                if not ok:
                    best_rejected = min(best_rejected, float(
                        np.percentile(np.abs(e_hold), self.q)) / y_ref)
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
        if self.mode == "grown" and self.n_refine:
            polys = self._refine(Xn, y, polys, tol, rng)
            if self.domain_margin is not None:
                for p in polys:  # the domain of the samples it explains after refit
                    err = self._errors(Xn, y, np.arange(y.size), p.terms, p.coefs)
                    p.domain = self._domain(Xn, np.flatnonzero(np.abs(err) / y_ref
                                                               <= self.th))
        domains = None
        if self.mode == "grown" and self.domain_margin is not None and polys:
            domains = np.stack([p.domain for p in polys])
        self.polyset_ = PolynomialSet(self.library, [p.terms for p in polys],
                                      [p.coefs for p in polys], domains)
        self.polys_info_ = [p.info for p in polys]
        self.history_ = history
        self.y_ref_ = y_ref
        self.n_iter_ = i
        self.best_rejected_m95_ = best_rejected
        self.remaining_ = n_rem
        self.tree_rebuilds_ = nbh.rebuilds
        self.fit_seconds_ = time.perf_counter() - t0
        return self
