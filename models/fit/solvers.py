"""Sparse solvers S of eq. (16): c ← S(Φ, Y), pluggable through a registry.

Every solver standardises the columns of Φ locally (centring by the column mean and
scaling by the column standard deviation; the constant term absorbs the means), solves
on that well-conditioned problem, then maps the coefficients back to the raw monomial
basis so that P(x) = Φ(x) c. ``tol`` is a hint from the caller: the RMS error at which
the fit is good enough (Algorithm 1 sets it from th); solvers that select the sparsity
by another rule may ignore it.
"""

from __future__ import annotations

import warnings

import numpy as np
from scipy.linalg.lapack import dtrtrs

from pwmp.models.core.errors import PwmpError


def _standardise(Phi: np.ndarray, y: np.ndarray):
    mean = Phi.mean(axis=0)
    std = Phi.std(axis=0)
    live = _live(mean, std)
    Z = (Phi[:, live] - mean[live]) / std[live]
    y_mean = float(y.mean())
    return Z, y - y_mean, mean, std, live, y_mean


def _live(mean: np.ndarray, std: np.ndarray) -> np.ndarray:
    """Columns that vary (the others are constant and go to the intercept)."""
    return std > 1e-12 * np.maximum(1.0, np.abs(mean))


def _unstandardise(beta, mean, std, live, y_mean, n_terms, const_col):
    coef = np.zeros(n_terms)
    coef[np.flatnonzero(live)] = beta / std[live]
    intercept = y_mean - float(coef[live] @ mean[live])
    if const_col is None:
        if abs(intercept) > 0:
            raise PwmpError("the library has no constant term to hold the intercept")
    else:
        coef[const_col] += intercept / mean[const_col]
    return coef


def _constant_column(Phi: np.ndarray) -> int | None:
    """Index of a constant non-zero column (the monomial of degree 0), if any."""
    ptp = np.ptp(Phi, axis=0)
    cand = np.flatnonzero((ptp == 0) & (Phi[0] != 0))
    return int(cand[0]) if cand.size else None


def _least_squares_on(Z, yc, support):
    beta = np.zeros(Z.shape[1])
    if support.size:
        sol, *_ = np.linalg.lstsq(Z[:, support], yc, rcond=None)
        beta[support] = sol
    return beta


class SparseSolver:
    """Base: subclasses implement ``_solve_standardised(Z, yc, tol) -> beta``."""

    name = "abstract"

    def solve(self, Phi: np.ndarray, y: np.ndarray, tol: float | None = None,
              max_terms: int | None = None) -> np.ndarray:
        """Sparse coefficients c (n_terms,) with Φ c ≈ y (eq. 16).

        ``max_terms`` lowers the solver's own cap for this call (greedy solvers).
        """
        Phi = np.asarray(Phi, dtype=float)
        y = np.asarray(y, dtype=float).ravel()
        if Phi.ndim != 2 or Phi.shape[0] != y.shape[0]:
            raise PwmpError(f"solver got Φ {Phi.shape} and y {y.shape}")
        Z, yc, mean, std, live, y_mean = _standardise(Phi, y)
        const = _constant_column(Phi)
        if Z.shape[1] == 0 or not np.any(yc):
            beta = np.zeros(Z.shape[1])
        else:
            beta = self._solve_standardised(Z, yc, tol, max_terms)
        return _unstandardise(beta, mean, std, live, y_mean, Phi.shape[1], const)

    def _solve_standardised(self, Z, yc, tol, max_terms=None):  # pragma: no cover
        raise NotImplementedError

    #: whether :meth:`solve_gram` works (the fit then needs no rows, only GramStats)
    supports_gram = False

    def solve_gram(self, stats: GramStats, tol: float | None = None,
                   max_terms: int | None = None) -> np.ndarray:
        """As :meth:`solve`, from the statistics of the rows instead of the rows."""
        raise PwmpError(f"solver {self.name!r} needs the rows, not a Gram matrix")

    def get_params(self) -> dict:
        return {k: v for k, v in vars(self).items() if not k.endswith("_")}

    def __repr__(self):
        args = ", ".join(f"{k}={v!r}" for k, v in self.get_params().items())
        return f"{type(self).__name__}({args})"


class OMPSolver(SparseSolver):
    """Orthogonal matching pursuit with a tolerance stop and a cap on terms.

    Terms are added greedily (each step a least-squares refit on the support) until the
    RMS error reaches ``tol_factor · tol`` or ``max_terms`` terms are in.
    """

    name = "omp"

    def __init__(self, max_terms: int = 40, tol_factor: float = 0.25):
        self.max_terms = max_terms
        self.tol_factor = tol_factor

    def _limits(self, tol, max_terms, n: int) -> tuple[float | None, int]:
        """(RSS target, term cap) of a solve on n rows."""
        target = None if tol is None else (self.tol_factor * tol) ** 2 * n
        cap = self.max_terms if max_terms is None else min(self.max_terms, max_terms)
        return target, max(1, cap - 1)  # the constant term is added back after the solve

    def _solve_standardised(self, Z, yc, tol, max_terms=None):
        target, cap = self._limits(tol, max_terms, Z.shape[0])
        return omp(Z, yc, cap, target)

    supports_gram = True

    def solve_gram(self, stats, tol=None, max_terms=None):
        std = np.sqrt(np.maximum(np.diag(stats.G), 0.0) / stats.n)
        live = _live(stats.mean, std)
        idx = np.flatnonzero(live)
        scale = std[idx]
        bz = stats.b[idx] / scale
        norms = np.diag(stats.G)[idx] / scale ** 2
        target, cap = self._limits(tol, max_terms, stats.n)
        cap = min(cap, max(1, stats.n - 1))  # as omp() on the rows

        def column(j):  # a column of the standardised Gram matrix, formed on demand
            return stats.G[idx[j], idx] / (scale * scale[j])  # G is symmetric: a row

        beta = (np.zeros(idx.size) if idx.size == 0 or stats.yy <= 0 else
                omp_core(column, bz, norms, stats.yy, cap, target))
        return _unstandardise(beta, stats.mean, std, live, stats.y_mean,
                              stats.mean.size, stats.const_col)


def omp(Z: np.ndarray, y: np.ndarray, max_terms: int, rss_target: float | None):
    """Orthogonal matching pursuit (Cholesky-updated) on the rows (Z, y), stopping at
    ``max_terms`` terms or when the residual sum of squares reaches ``rss_target``."""
    return omp_core(lambda j: Z.T @ Z[:, j], Z.T @ y, np.einsum("ij,ij->j", Z, Z),
                    float(y @ y), min(max_terms, max(1, Z.shape[0] - 1)), rss_target)


def _trsv(L: np.ndarray, b: np.ndarray, trans: int = 0) -> np.ndarray:
    """Solve L x = b (trans=0) or Lᵀ x = b (trans=1), L lower triangular (LAPACK
    dtrtrs directly: the OMP loop calls it ~10⁵ times per fit, so wrapper costs show)."""
    x, info = dtrtrs(L, b, lower=1, trans=trans)
    if info != 0:
        raise PwmpError(f"triangular solve failed (LAPACK info {info})")
    return x


class OmpPath:
    """The state of one OMP run from inner products (Zᵀy, ‖z_j‖², yᵀy), one step at a
    time: :meth:`choose` names the next columns, :meth:`add` takes their Zᵀz_j.

    The greedy choice is corr = Zᵀy − Zᵀz_S β, rss = yᵀy − (Zᵀy)_S·β at the
    least-squares β of the support (Cholesky-updated), so it runs on rows or on a Gram
    matrix, and several paths over the same Z can share the columns they ask for
    (:func:`omp_supports`).
    """

    def __init__(self, Zty: np.ndarray, norms: np.ndarray, yy: float, max_terms: int,
                 rss_target: float | None):
        self.Zty, self.norms, self.yy, self.rss_target = Zty, norms, yy, rss_target
        p = Zty.size
        self.k_max = int(min(max_terms, p))
        self.usable = norms > 0
        self.support: list[int] = []
        self._sup = np.zeros(self.k_max, dtype=np.intp)  # the support as an array
        self.L = np.zeros((self.k_max, self.k_max), order="F")  # as LAPACK wants it
        self.Ct = np.zeros((self.k_max, p))  # row k: Zᵀz_j of the k-th support column
        self.corr_ = np.empty(p)
        self.beta_s = np.zeros(0)
        self.rss = yy
        self.done = self.k_max == 0

    def choose(self, n_best: int = 1) -> list[int]:
        """The next ``n_best`` columns by correlation with the residual (OMP: 1);
        empty (and ``done``) when the path stops."""
        k = len(self.support)
        if self.done or k >= self.k_max or (self.rss_target is not None
                                            and self.rss <= self.rss_target):
            self.done = True
            return []
        corr = self.corr_
        if k:
            np.subtract(self.Zty, self.beta_s @ self.Ct[:k], out=corr)
        else:
            corr[:] = self.Zty
        np.abs(corr, out=corr)
        corr[~self.usable] = -1.0
        corr[self._sup[:k]] = -1.0
        n_best = min(n_best, self.k_max - k)
        best = (np.argsort(-corr, kind="stable")[:n_best] if n_best > 1
                else [int(np.argmax(corr))])
        out = [int(j) for j in best
               if corr[j] > 1e-12 * np.sqrt(self.norms[j] * max(self.yy, 1e-300))]
        self.done = not out
        return out

    def add(self, j: int, cj: np.ndarray) -> bool:
        """Put column j (``cj`` = Zᵀz_j) in the support; False (nothing changes) when
        it is collinear with the support."""
        k, L, support = len(self.support), self.L, self.support
        sup = self._sup[:k]
        if k:
            w = _trsv(L[:k, :k], cj[sup])
            d2 = self.norms[j] - w @ w
            if d2 <= 1e-10 * self.norms[j]:  # collinear with the support
                return False
            L[k, :k] = w
            L[k, k] = np.sqrt(d2)
        else:
            L[0, 0] = np.sqrt(self.norms[j])
        support.append(j)
        self._sup[k] = j
        self.Ct[k] = cj
        Lk = L[:k + 1, :k + 1]
        zs = self.Zty[self._sup[:k + 1]]
        self.beta_s = _trsv(Lk, _trsv(Lk, zs), trans=1)
        self.rss = self.yy - float(zs @ self.beta_s)
        return True

    def beta(self) -> np.ndarray:
        beta = np.zeros(self.Zty.size)
        if self.support:
            beta[self.support] = self.beta_s
        return beta


def omp_core(column, Zty: np.ndarray, norms: np.ndarray, yy: float, max_terms: int,
             rss_target: float | None) -> np.ndarray:
    """OMP from inner products only: ``column(j)`` = Zᵀz_j, Zᵀy, ‖z_j‖², yᵀy
    (:class:`OmpPath` run to its end; a collinear column stops it)."""
    path = OmpPath(Zty, norms, yy, max_terms, rss_target)
    while (j := path.choose()) and path.add(j[0], column(j[0])):
        pass
    return path.beta()


def omp_supports(Z: np.ndarray, Y: np.ndarray, max_terms: int,
                 per_step: int = 1) -> list[np.ndarray]:
    """Supports of one greedy path per column of ``Y`` (n, T) on the same
    standardised ``Z`` (n, p), run in lockstep.

    Each step of a path adds its ``per_step`` columns most correlated with its
    residual (generalised OMP, Wang, Kwon & Shim 2012; ``per_step`` = 1 is the path of
    :func:`omp`), a collinear one skipped. The columns Zᵀz_j that the paths ask for in
    one step are computed in one product (one pass over Z, not one per column), and a
    column asked for twice is computed once: the cost is about
    (max_terms / per_step) passes over Z.
    """
    ZtY = Z.T @ Y
    norms = np.einsum("ij,ij->j", Z, Z)
    cap = min(max_terms, max(1, Z.shape[0] - 1))
    paths = [OmpPath(ZtY[:, t], norms, float(Y[:, t] @ Y[:, t]), cap, None)
             for t in range(Y.shape[1])]
    cache: dict[int, np.ndarray] = {}
    while True:
        want = [(path, path.choose(per_step)) for path in paths if not path.done]
        want = [(path, js) for path, js in want if js]
        if not want:
            break
        new = sorted({j for _, js in want for j in js if j not in cache})
        if new:
            cols = Z[:, new].T @ Z  # (len(new), p): row i is Zᵀz_new[i]
            cache.update((j, cols[i]) for i, j in enumerate(new))
        for path, js in want:
            added = [path.add(j, cache[j]) for j in js]
            path.done = path.done or not any(added)
    return [np.asarray(sorted(path.support), dtype=np.int64) for path in paths]


class GramStats:
    """Centred sufficient statistics of Φc ≈ y over a block of rows.

    n, column means m, centred Gram (Φ−m)ᵀ(Φ−m), centred Φᵀy, ȳ, centred yᵀy and the
    constant column. Blocks combine exactly (the pairwise update of Chan et al.), so
    the least-squares problem of a union of blocks is solved without its rows: a fit on
    k segments costs k·p² additions instead of a pass over their rows.
    """

    __slots__ = ("n", "mean", "G", "y_mean", "b", "yy", "const_col")

    def __init__(self, n, mean, G, y_mean, b, yy, const_col):
        self.n, self.mean, self.G = n, mean, G
        self.y_mean, self.b, self.yy, self.const_col = y_mean, b, yy, const_col

    @classmethod
    def of(cls, Phi: np.ndarray, y: np.ndarray) -> GramStats:
        return cls.of_targets(Phi, np.asarray(y, dtype=float).reshape(-1, 1))[0]

    @classmethod
    def of_targets(cls, Phi: np.ndarray, Y: np.ndarray) -> list[GramStats]:
        """One GramStats per column of Y (n, T); they share one Gram matrix."""
        Phi = np.asarray(Phi, dtype=float)
        Y = np.asarray(Y, dtype=float)
        mean, y_mean = Phi.mean(axis=0), Y.mean(axis=0)
        Pc, Yc = Phi - mean, Y - y_mean
        G, B, const = Pc.T @ Pc, Pc.T @ Yc, _constant_column(Phi)
        return [cls(Y.shape[0], mean, G, float(y_mean[k]), B[:, k],
                    float(Yc[:, k] @ Yc[:, k]), const) for k in range(Y.shape[1])]

    def residual(self, coef: np.ndarray) -> GramStats:
        """The statistics of the target y − Φ·coef (same rows): fits an offset."""
        Gc = self.G @ coef
        return GramStats(self.n, self.mean, self.G, self.y_mean - float(self.mean @ coef),
                         self.b - Gc, float(self.yy - 2 * coef @ self.b + coef @ Gc),
                         self.const_col)

    @classmethod
    def combine(cls, blocks) -> GramStats:
        blocks = list(blocks)
        if len(blocks) == 1:
            return blocks[0]
        n = sum(b.n for b in blocks)
        mean = sum(b.n * b.mean for b in blocks) / n
        y_mean = sum(b.n * b.y_mean for b in blocks) / n
        G = np.add(blocks[0].G, blocks[1].G)  # as copy + add, without the copy
        for b in blocks[2:]:
            G += b.G
        w = np.sqrt([float(b.n) for b in blocks])
        D = np.stack([b.mean - mean for b in blocks]) * w[:, None]   # (k, p)
        dy = np.array([b.y_mean - y_mean for b in blocks]) * w       # (k,)
        G += D.T @ D
        xb = sum(b.b for b in blocks) + D.T @ dy
        yy = sum(b.yy for b in blocks) + float(dy @ dy)
        const = {b.const_col for b in blocks}
        return cls(n, mean, G, y_mean, xb, yy, const.pop() if len(const) == 1 else None)


class LassoLarsCVSolver(SparseSolver):
    """scikit-learn's LassoLarsCV, the paper's reference solver (section 2)."""

    name = "lassolarscv"

    def __init__(self, cv: int = 5, max_iter: int = 500, debias: bool = False):
        self.cv = cv
        self.max_iter = max_iter
        self.debias = debias

    def _solve_standardised(self, Z, yc, tol, max_terms=None):
        from sklearn.linear_model import LassoLarsCV

        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            m = LassoLarsCV(fit_intercept=False, cv=self.cv, max_iter=self.max_iter)
            beta = m.fit(Z, yc).coef_
        if self.debias:
            beta = _least_squares_on(Z, yc, np.flatnonzero(beta))
        return beta


class LassoLarsICSolver(SparseSolver):
    """LassoLarsIC (BIC) with the noise variance set from ``tol`` (needed when p ≥ n)."""

    name = "lassolarsic"

    def __init__(self, criterion: str = "bic", max_terms: int = 40, debias: bool = True):
        self.criterion = criterion
        self.max_terms = max_terms
        self.debias = debias

    def _solve_standardised(self, Z, yc, tol, max_terms=None):
        from sklearn.linear_model import LassoLarsIC

        noise = None if tol is None else max((0.5 * tol) ** 2, 1e-18)
        if noise is None and Z.shape[0] <= Z.shape[1] + 1:
            noise = max(float(np.var(yc)) * 1e-4, 1e-18)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            m = LassoLarsIC(criterion=self.criterion, fit_intercept=False,
                            noise_variance=noise, max_iter=self.max_terms)
            beta = m.fit(Z, yc).coef_
        if self.debias:
            beta = _least_squares_on(Z, yc, np.flatnonzero(beta))
        return beta


SOLVERS = {cls.name: cls for cls in (OMPSolver, LassoLarsCVSolver, LassoLarsICSolver)}


def make_solver(name: str, **params) -> SparseSolver:
    """Solver by registry name: ``omp`` (default), ``lassolarscv``, ``lassolarsic``."""
    try:
        cls = SOLVERS[name]
    except KeyError:
        raise PwmpError(f"unknown solver {name!r} (choose from {sorted(SOLVERS)})")
    try:
        return cls(**params)
    except TypeError as exc:
        raise PwmpError(f"solver {name!r}: {exc}")
