"""Hidden contexts found on every axis at once: mode ``"clustered"``.

Eq. (5) takes one sub-model per hidden context (section 2). A payload or a tool is one
context for *every* axis at the same instant: it changes the inertial parameters of the
last link, which enter each τ_i. The merged mode (:mod:`~pwmp.models.fit.merging`)
looks for contexts axis by axis, between pieces of whole trajectories; where a
pick-and-place cycle grasps and releases inside a piece, every piece mixes contexts,
the merge rule stops at one polynomial that fits none of them (measured on ``ur5-1``,
rigid-body library: n_m 1 on five of six axes, held-out M95 0.19–3.4), while one
least-squares fit per true context gives 0.015–0.16, the exact dynamics' 0.005–0.36.

:class:`ContextClusterFitter` fits a mixture of linear regressions by hard EM
(k-planes) over short time *blocks*, one label per block shared by all axes:

1. each trajectory is cut into blocks of ``block_rows`` rows (a grasp or a tool change
   lands inside one block, whose rows the label then mostly fits);
2. each axis a gets its terms: ``library.axis_terms(a)`` (rigid body) or the first
   ``n_terms`` terms of a greedy path (eq. 16) on the pooled rows (a context changes
   the coefficients of the rigid-body terms, not which terms there are);
3. per block and axis the sufficient statistics G = ΦᵀΦ, h = Φᵀy, yᵀy: the squared
   error of a polynomial w on a block is yᵀy − 2wᵀh + wᵀGw, so no row is revisited;
4. the joint cost of a block under context k is Σ_a SSE_a(w_ka) / s_a², s_a² the mean
   squared error of axis a with one polynomial (every axis weighs alike); EM assigns
   each block to its least-cost context and refits each context's ridge least squares
   per axis, until no block moves;
5. K grows from 1: context K+1 is seeded by the worst-explained blocks (the worst half,
   quarter and tenth are tried; the lowest cost after EM is kept), and kept when it
   lowers the joint cost of held-out blocks (every ``check_every``-th block, not fitted,
   each assigned to its least-cost context, as eq. (5) takes the minimum) by at least
   ``min_gain``; at most ``max_contexts``;
6. the chosen K is refitted on every block; context k gives polynomial k of every axis;
7. ``per_axis``: each axis alone may then add contexts by steps 4–5 on its own cost (a
   wrist's friction drifts with warmth, which the payloads that rule the joint cost do
   not show), each kept on the same held-out gain; an axis that adds one refits its
   contexts alone.

``context_terms="payload"`` (the rigid-body library) restricts what a context changes
to what a payload and warmth change: context k's polynomial of axis a is
w_a + T_a Δθ_k + F_a φ_ka, one Δθ_k of the last link's inertial parameters shared by
every axis and φ_ka the joint's friction, fitted by one least squares over all axes
(step 4's refit); step 7 does not run (an axis alone cannot change a payload).

Eq. (22) is reported, not used to stop: a row is explained when min_k |e| / median|y|
≤ th (``FitInfo.remaining``), so a context set that explains too little of an axis is
said (:mod:`~pwmp.models.fit.coverage`). Cost: one pass over the rows to build the block
statistics (evaluating the library once), then O(n_blocks · Σ_a p_a² · K) per EM step.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from pwmp.models.core.errors import PwmpError
from pwmp.models.core.library import FeatureLibrary
from pwmp.models.core.polyset import PolynomialSet
from pwmp.models.core.records import axis_th
from pwmp.models.core.regressor import PARAMETER_NAMES
from pwmp.models.fit.algorithm import reference_scale
from pwmp.models.fit.screening import _paths, subsample_rows
from pwmp.models.fit.solvers import _constant_column

__all__ = ["ContextClusterFitter", "block_statistics", "blocks_of", "fit_inputs",
           "ridge_solve"]

#: default span of a block, in seconds (FitConfig.block_s; the fitter takes rows)
BLOCK_S = 0.25
#: rows evaluated at once when building the block statistics
CHUNK_ROWS = 20000
#: EM steps of each seed of a new context before the best seed runs on
SEED_ITER = 6
#: what a context may change (FitConfig.context_terms): every coefficient, or the last
#: link's inertial parameters and the joints' friction (ContextClusterFitter's
#: ``context_terms``, discrete contexts), or one payload mass over a continuous range
#: (:class:`~pwmp.models.fit.payload_range.PayloadRangeFitter`)
CONTEXT_TERMS = ("all", "payload", "continuous")
#: the choices of ContextClusterFitter (discrete contexts)
DISCRETE_TERMS = CONTEXT_TERMS[:2]
#: inertial parameters of a link, Δθ_n's length (regressor.PARAMETER_NAMES)
N_THETA = len(PARAMETER_NAMES)


@dataclass(frozen=True)
class _BlockStats:
    """Sufficient statistics of the axes being fitted, per block (step 3): per axis
    ``G`` (B, p, p) = ΦᵀΦ and ``h`` (B, p) = Φᵀy; ``yy`` (B, T) = yᵀy; ``counts`` (B,)
    rows per block; ``s2`` (T,) the axes' weights of step 4; ``G0``, ``w0`` per axis the
    pooled ΦᵀΦ / n and the pooled fit (the pull of :meth:`ContextClusterFitter._solve_all`;
    None before it exists); ``maps`` per axis D_a = [T_a, friction], what a context may
    change (``context_terms="payload"``; None: every coefficient)."""

    G: list
    h: list
    yy: np.ndarray
    counts: np.ndarray
    s2: np.ndarray
    G0: list | None = None
    w0: list | None = None
    maps: list | None = None

    def axis(self, k: int) -> _BlockStats:
        """The statistics of the k-th axis alone (free contexts: step 7)."""
        pooled = self.G0 is not None
        return _BlockStats([self.G[k]], [self.h[k]], self.yy[:, k:k + 1], self.counts,
                           self.s2[k:k + 1], [self.G0[k]] if pooled else None,
                           [self.w0[k]] if pooled else None)

    def pooled(self, s2, G0, w0) -> _BlockStats:
        """These statistics with the axes' weights and the pooled fit."""
        return _BlockStats(self.G, self.h, self.yy, self.counts, s2, G0, w0, self.maps)


def _union_columns(terms):
    """The union of the axes' terms (what the library evaluates once per chunk of rows)
    and each axis' positions in it."""
    union = np.unique(np.concatenate(terms))
    return union, [np.searchsorted(union, t) for t in terms]


def _change_layout(maps) -> tuple[int, list]:
    """Where a context's change v = (Δθ_n, φ_1, …, φ_T) keeps each axis' part
    (``context_terms="payload"``): its length and, per axis a, the positions of
    (Δθ_n, φ_a) in v, the columns of D_a = ``maps[a]`` in order."""
    idx, at = [], N_THETA
    for D in maps:
        f = D.shape[1] - N_THETA
        idx.append(np.concatenate([np.arange(N_THETA), np.arange(at, at + f)]))
        at += f
    return at, idx


def _sse(Ga, ha, yy_a, W) -> np.ndarray:
    """Squared error (B, K) of the polynomials W (K, p) of one axis on every block:
    yᵀy − 2wᵀh + wᵀGw, with wᵀG_b w = vec(G_b)·vec(w wᵀ) one matrix product for all
    blocks."""
    outer = np.einsum("ki,kj->ijk", W, W).reshape(-1, W.shape[0])
    sse = yy_a[:, None] - 2.0 * ha @ W.T + Ga.reshape(Ga.shape[0], -1) @ outer
    return np.maximum(sse, 0.0)


def blocks_of(groups: np.ndarray, block_rows: int) -> np.ndarray:
    """Block id of every row: consecutive runs of ``block_rows`` rows of one group
    (trajectory); a group's last run keeps its remainder when that is at least half a
    block, else joins the run before."""
    groups = np.asarray(groups)
    n = groups.size
    out = np.empty(n, dtype=np.int64)
    if n == 0:
        return out
    edges = np.flatnonzero(np.diff(groups) != 0) + 1
    starts = np.concatenate([[0], edges])
    stops = np.concatenate([edges, [n]])
    nxt = 0
    for lo, hi in zip(starts, stops):
        m = hi - lo
        k = max(1, m // block_rows + int(2 * (m % block_rows) >= block_rows))
        out[lo:hi] = nxt + np.minimum(np.arange(m) // block_rows, k - 1)
        nxt += k
    return out


def fit_inputs(Xn, Y, groups, axes, y_scale, what: str):
    """The inputs of a fitter of every axis at once, checked (one-line errors naming
    ``what``): Xn (n, n_x) and Y (n, T) finite, ``groups`` one id per row (default one
    group), ``axes`` one 1-based number per column (default 1..T), ``y_scale`` one
    positive torque scale per column (default 1)."""
    Xn = np.asarray(Xn, dtype=float)
    Y = np.asarray(Y, dtype=float)
    Y = Y.reshape(Y.shape[0], -1)
    if Xn.ndim != 2 or Xn.shape[0] != Y.shape[0]:
        raise PwmpError(f"{what} got X {Xn.shape} and Y {Y.shape}")
    if not (np.isfinite(Xn).all() and np.isfinite(Y).all()):
        raise PwmpError(f"{what}: X and y must be finite")
    groups = (np.zeros(Y.shape[0], np.int64) if groups is None
              else np.asarray(groups))
    if groups.shape != (Y.shape[0],):
        raise PwmpError("groups must give one id per row")
    axes = list(range(1, Y.shape[1] + 1)) if axes is None else list(axes)
    if len(axes) != Y.shape[1]:
        raise PwmpError("axes must give one axis number per column of Y")
    y_scale = (np.ones(Y.shape[1]) if y_scale is None
               else np.asarray(y_scale, dtype=float).reshape(-1))
    if y_scale.shape != (Y.shape[1],) or not np.all(y_scale > 0):
        raise PwmpError("y_scale must give one positive scale per column of Y")
    return Xn, Y, groups, axes, y_scale


def ridge_solve(A, b, ridge: float):
    """(A + ``ridge``·diag(A)) x = b, the ridge of every least squares of the fitters of
    all axes at once (A is changed in place); a diagonal entry below 1e-12 of the
    largest counts as that floor, a singular system falls back to least squares."""
    d = np.diag(A).copy()
    scale = max(float(d.max(initial=0.0)), 1e-300)
    A[np.diag_indices_from(A)] += ridge * np.maximum(d, 1e-12 * scale)
    try:
        return np.linalg.solve(A, b)
    except np.linalg.LinAlgError:
        return np.linalg.lstsq(A, b, rcond=None)[0]


def block_chunks(library, Xn, blocks, terms):
    """Whole blocks about :data:`CHUNK_ROWS` rows at a time: (rows, Φ of the union of
    the axes' ``terms`` on them, each axis' positions in that union, [(block, its
    rows within the chunk)]); ``blocks`` ascending in row order (:func:`blocks_of`)."""
    counts = np.bincount(blocks)
    stops = np.cumsum(counts)
    union, pos = _union_columns(terms)
    b0 = 0
    while b0 < counts.size:
        lo = stops[b0] - counts[b0]
        b1 = max(b0 + 1, int(np.searchsorted(stops, lo + CHUNK_ROWS, "right")))
        hi = stops[b1 - 1]
        yield (slice(lo, hi), library.evaluate(Xn[lo:hi], union), pos,
               [(b, slice(stops[b] - counts[b] - lo, stops[b] - lo))
                for b in range(b0, b1)])
        b0 = b1


def block_statistics(library, Xn, Y, blocks, terms, keep=None):
    """Per axis (G (B, p, p), h (B, p)), yy (B, T) and rows per block (step 3) of the
    columns of ``Y`` on their ``terms`` of ``library``; ``blocks`` ascending in row
    order (:func:`blocks_of`). The library is evaluated once per chunk of about
    :data:`CHUNK_ROWS` rows (:func:`block_chunks`), on the union of the axes' terms;
    ``keep`` (a list): each chunk appended to it, for a caller that needs Φ again."""
    counts = np.bincount(blocks)
    n_b = counts.size
    G = [np.empty((n_b, t.size, t.size)) for t in terms]
    h = [np.empty((n_b, t.size)) for t in terms]
    yy = np.empty((n_b, Y.shape[1]))
    for chunk in block_chunks(library, Xn, blocks, terms):
        if keep is not None:
            keep.append(chunk)
        rows, Phi_u, pos, parts = chunk
        for b, r in parts:
            yb = Y[rows][r]
            yy[b] = (yb ** 2).sum(axis=0)
            for k, p in enumerate(pos):
                Phi = Phi_u[r][:, p]
                G[k][b] = Phi.T @ Phi
                h[k][b] = Phi.T @ yb[:, k]
    return G, h, yy, counts


class ContextClusterFitter:
    """Mixture of per-context polynomials, one label per time block on every axis.

    Parameters
    ----------
    library : fitted FeatureLibrary (all axes)
    th : precision threshold of eq. (22), one or one per axis (reported: the rows
        explained within it)
    q : percentile of eq. (22)
    block_rows : rows of a block (one context label; :data:`BLOCK_S` seconds in a fit)
    max_contexts : largest K
    min_gain : least relative drop of the held-out joint cost that adds a context
    check_every : every this-th block is held out to choose K (≥ 2)
    n_terms : terms per axis when the library does not give each axis its own
    ridge : ridge of each least-squares fit, relative to diag(ΦᵀΦ)
    min_share : least share of the blocks a context keeps (a smaller one is dropped:
        it holds the blocks a grasp cuts in two, not a context)
    shrink : weight of the pull of each context's polynomial towards the pooled one
    per_axis : after the joint contexts, let each axis add contexts of its own (step 7;
        ``context_terms="all"`` only)
    context_terms : what a context may change: ``"all"``, every coefficient of every
        axis; ``"payload"``, the last link's inertial parameters (one change Δθ_n shared
        by all axes) and each joint's friction, all else common
        (:meth:`~pwmp.models.core.rigid_body.RigidBodyLibrary.context_directions`; the
        rigid-body library)
    n_seeds : time-window seeds tried for each new context (beside three cost seeds)
    seed_blocks : blocks either side of a seed window's centre
    max_iter : most EM steps per K
    screen_rows : rows of the pooled greedy path that chooses the terms
    random_state : seed of the row subsample of the term path
    progress : ``progress(axis, record)`` (Fig.-5 records, as the other fitters)
    """

    def __init__(self, library: FeatureLibrary, *, th: float = 0.3, q: float = 95.0,
                 block_rows: int = 125, max_contexts: int = 8, min_gain: float = 0.1,
                 check_every: int = 4, n_terms: int = 60, ridge: float = 1e-6,
                 min_share: float = 0.03, shrink: float = 0.01, per_axis: bool = True,
                 context_terms: str = "all",
                 n_seeds: int = 6, seed_blocks: int = 4,
                 max_iter: int = 30, screen_rows: int = 6000,
                 random_state: int = 0, progress=None):
        self.library = library
        self.th = th
        self.q = q
        self.block_rows = block_rows
        self.max_contexts = max_contexts
        self.min_gain = min_gain
        self.check_every = check_every
        self.n_terms = n_terms
        self.ridge = ridge
        self.min_share = min_share
        self.shrink = shrink
        self.n_seeds = n_seeds
        self.per_axis = per_axis
        self.context_terms = context_terms
        self.seed_blocks = seed_blocks
        self.max_iter = max_iter
        self.screen_rows = screen_rows
        self.random_state = random_state
        self.progress = progress

    # -- set-up -------------------------------------------------------------------
    def _validate(self, Xn, Y, groups, axes, y_scale):
        if self.block_rows < 1 or self.max_contexts < 1 or self.check_every < 2:
            raise PwmpError("clustered fit needs block_rows >= 1, max_contexts >= 1 and "
                            "check_every >= 2")
        if not 0 <= self.min_gain < 1:
            raise PwmpError(f"min_gain must be in [0, 1) (got {self.min_gain})")
        if self.context_terms not in DISCRETE_TERMS:
            raise PwmpError(f"context_terms must be one of {', '.join(DISCRETE_TERMS)} "
                            f"(got {self.context_terms!r})")
        if (self.context_terms == "payload"
                and not hasattr(self.library, "context_directions")):
            raise PwmpError("context_terms 'payload' needs the rigid_body library (a "
                            "URDF): only it knows the last link's parameters")
        return fit_inputs(Xn, Y, groups, axes, y_scale, "clustered fit")

    def _axis_terms(self, Xn, Y, axes, blocks):
        """Terms of each axis (step 2)."""
        own = [self.library.axis_terms(a) for a in axes]
        if all(t is not None for t in own):
            return [np.asarray(t, dtype=np.int64) for t in own]
        rng = np.random.default_rng(self.random_state)
        # blocks are ascending runs of rows (blocks_of): split at their starts
        segs = np.split(np.arange(blocks.size), np.flatnonzero(np.diff(blocks)) + 1)
        rows, _ = subsample_rows(segs, self.screen_rows, rng)
        Phi = self.library.evaluate(Xn[rows])
        const = _constant_column(Phi)
        out = []
        for k in range(Y.shape[1]):
            path = list(dict.fromkeys(_paths(Phi, Y[rows, k:k + 1], self.n_terms,
                                             10)))[:self.n_terms]
            if const is not None:   # the intercept of every context's fit
                path.append(const)
            out.append(np.unique(np.asarray(path, dtype=np.int64)))
        return out

    # -- EM -----------------------------------------------------------------------
    def _solve(self, st, members, pull=False):
        """Least squares of each axis on the blocks ``members`` (:meth:`_solve_all`)."""
        Z = np.zeros((st.counts.size, 1))
        Z[members, 0] = 1.0
        return self._solve_all(st, Z, pull)[0]

    def _solve_all(self, st, Z, pull=False):
        """Per context k (column of the block weights Z (B, K)), least squares of each
        axis on its blocks, shrunk towards the pooled fit w₀ once ``st`` has it: +
        ``shrink``·n_k·(w − w₀)ᵀ(G₀/n₀)(w − w₀), the mean squared difference of the two
        polynomials over the pooled rows, so a direction the context's blocks do not
        excite keeps the pooled value instead of extrapolating (``pull``: a seed of a
        few blocks, pulled with weight 1); plus a ridge ``ridge``·diag(ΦᵀΦ). Returns
        ``[[w_k,axis, ...], ...]``."""
        K = Z.shape[1]
        n_k = None if st.G0 is None else Z.T @ st.counts
        shrink = max(self.shrink, 1.0 if pull else 0.0)
        if st.maps is not None:
            return ([self._solve_change(st, Z[:, 0], shrink)] if pull and st.w0
                    is not None else self._solve_shared(st, Z, n_k, shrink))
        out = [[] for _ in range(K)]
        for a, (Ga, ha) in enumerate(zip(st.G, st.h)):
            A = np.tensordot(Z.T, Ga, axes=1)                 # (K, p, p)
            b = Z.T @ ha                                       # (K, p)
            if n_k is not None and shrink > 0:
                A = A + (shrink * n_k)[:, None, None] * st.G0[a]
                b = b + (shrink * n_k)[:, None] * (st.G0[a] @ st.w0[a])
            for k in range(K):
                out[k].append(self._ridge_solve(A[k], b[k]))
        return out

    def _solve_shared(self, st, Z, n_k, shrink):
        """``context_terms="payload"``: one least squares of the common polynomial
        w_a of every axis and, per context k ≥ 1, its change v_k = (Δθ_n, φ_k1, …)
        (w_ka = w_a + D_a v_ka, D_a = [T_a, friction] of
        :meth:`~pwmp.models.core.rigid_body.RigidBodyLibrary.context_directions`),
        every axis' squared error weighed by 1/s_a² (the joint cost of step 4); the pull
        of a context is ``shrink``·n_k·(D_a v)ᵀG₀(D_a v)."""
        K = Z.shape[1]
        w_at = np.concatenate([[0], np.cumsum([G.shape[1] for G in st.G])])
        per_k, parts = _change_layout(st.maps)
        # context k >= 1 keeps its change after the common polynomials
        v_at = [int(w_at[-1]) + (k - 1) * per_k for k in range(K)]
        dim = int(w_at[-1]) + (K - 1) * per_k
        N, r = np.zeros((dim, dim)), np.zeros(dim)
        for a, (Ga, ha, D) in enumerate(zip(st.G, st.h, st.maps)):
            Gk = np.tensordot(Z.T, Ga, axes=1)
            hk = Z.T @ ha
            wa = np.arange(w_at[a], w_at[a + 1])
            N[np.ix_(wa, wa)] += Gk.sum(axis=0) / st.s2[a]
            r[wa] += hk.sum(axis=0) / st.s2[a]
            for k in range(1, K):
                v = v_at[k] + parts[a]
                GD = Gk[k] @ D
                A = D.T @ GD
                if st.G0 is not None and shrink > 0:
                    A = A + shrink * n_k[k] * (D.T @ st.G0[a] @ D)
                N[np.ix_(wa, v)] += GD / st.s2[a]
                N[np.ix_(v, wa)] += GD.T / st.s2[a]
                N[np.ix_(v, v)] += A / st.s2[a]
                r[v] += D.T @ hk[k] / st.s2[a]
        u = self._ridge_solve(N, r)
        return [[u[w_at[a]:w_at[a + 1]] + (0.0 if k == 0 else D @ u[v_at[k] + parts[a]])
                 for a, D in enumerate(st.maps)] for k in range(K)]

    def _solve_change(self, st, z, shrink):
        """A seed's context (``context_terms="payload"``): the change v of the pooled
        polynomials w₀ that fits the blocks of weight ``z``, pulled towards w₀ with
        weight ``shrink`` (:meth:`_solve_shared`'s terms, w fixed)."""
        size, parts = _change_layout(st.maps)
        n_s = float(z @ st.counts)
        N, r = np.zeros((size, size)), np.zeros(size)
        for a, (Ga, ha, D, v) in enumerate(zip(st.G, st.h, st.maps, parts)):
            Gs = np.tensordot(z, Ga, axes=1)
            N[np.ix_(v, v)] += D.T @ (Gs + shrink * n_s * st.G0[a]) @ D / st.s2[a]
            r[v] += D.T @ (z @ ha - Gs @ st.w0[a]) / st.s2[a]
        u = self._ridge_solve(N, r)
        return [w0 + D @ u[v] for w0, D, v in zip(st.w0, st.maps, parts)]

    def _ridge_solve(self, A, b):
        """:func:`ridge_solve` with this fitter's ``ridge``."""
        return ridge_solve(A, b, self.ridge)

    @staticmethod
    def _costs(W_all, st):
        """Joint cost (B, K) of every block under every context (step 4)."""
        C = np.zeros((st.yy.shape[0], len(W_all)))
        for a, (Ga, ha) in enumerate(zip(st.G, st.h)):
            W = np.stack([Wk[a] for Wk in W_all])             # (K, p)
            C += _sse(Ga, ha, st.yy[:, a], W) / st.s2[a]
        return C

    def _em(self, W_all, st, fit_b, min_blocks, max_iter=None):
        """Hard EM from ``W_all`` on the blocks ``fit_b``: (contexts, labels, cost)."""
        labels = None
        steps = 0
        for steps in range(1, (max_iter or self.max_iter) + 1):
            C = self._costs(W_all, st)[fit_b]
            new = np.argmin(C, axis=1)
            # a context that keeps too few blocks to fit its terms is dropped
            sizes = np.bincount(new, minlength=len(W_all))
            live = np.flatnonzero(sizes >= min_blocks)
            if live.size == 0:   # every context too small: the largest stays
                live = np.array([int(np.argmax(sizes))])
            if live.size < len(W_all):
                W_all = [W_all[k] for k in live]
                labels = None
                continue
            if labels is not None and np.array_equal(new, labels):
                break
            labels = new
            Z = np.zeros((st.counts.size, len(W_all)))
            Z[fit_b, labels] = 1.0
            W_all = self._solve_all(st, Z)
        C = self._costs(W_all, st)[fit_b]
        labels = np.argmin(C, axis=1)
        self.n_iter_ += steps
        return W_all, labels, float(C[np.arange(labels.size), labels].sum())

    def _grow(self, W_all, st, fit_b, min_blocks, block_traj, rng):
        """Context K+1 (step 5): seeded by the worst half, quarter and tenth of the
        blocks and by ``n_seeds`` time windows (``seed_blocks`` blocks either side in
        one trajectory) centred on blocks drawn with probability ∝ their cost (as
        k-means++ seeds); each seed runs EM, the lowest cost is kept. None when no
        seed keeps K+1 contexts."""
        C = self._costs(W_all, st)[fit_b]
        best_cost = C.min(axis=1)
        worst = np.argsort(-best_cost, kind="stable")
        seeds = [fit_b[worst[:max(min_blocks, round(share * worst.size))]]
                 for share in (0.5, 0.25, 0.1)]
        p = best_cost / best_cost.sum() if best_cost.sum() > 0 else None
        for c in rng.choice(fit_b.size, size=self.n_seeds, replace=True, p=p):
            centre = fit_b[c]
            near = fit_b[(np.abs(fit_b - centre) <= self.seed_blocks)
                         & (block_traj[fit_b] == block_traj[centre])]
            if near.size >= 1:
                seeds.append(near)
        best = None
        for seed in seeds:  # a short EM each, the best one run to convergence
            start = W_all + [self._solve(st, seed, pull=True)]
            res = self._em(start, st, fit_b, min_blocks, SEED_ITER)
            if len(res[0]) == len(start) and (best is None or res[2] < best[2]):
                best = res
        if best is None:
            return None
        best = self._em(best[0], st, fit_b, min_blocks)
        return best if len(best[0]) == len(W_all) + 1 else None

    def _select(self, W_all, st, fit_b, chk_b, min_blocks, block_traj, rng,
                report=None):
        """Contexts grown from ``W_all`` while the held-out cost falls by
        ``min_gain`` (step 5): (contexts, held-out cost of each K tried)."""
        held = self._held_out(W_all, st, chk_b)
        costs = [held]
        if report is not None:
            report(W_all)
        while len(W_all) < self.max_contexts:
            grown = self._grow(W_all, st, fit_b, min_blocks, block_traj, rng)
            if grown is None:
                break
            cost = self._held_out(grown[0], st, chk_b)
            costs.append(cost)
            if not cost <= (1.0 - self.min_gain) * held:
                break
            W_all, held = grown[0], cost
            if report is not None:
                report(W_all)
        return W_all, costs

    def _held_out(self, W_all, st, chk_b) -> float:
        """Joint cost of the held-out blocks, each under its least-cost context."""
        return float(self._costs(W_all, st)[chk_b].min(axis=1).sum())

    # -- fit ----------------------------------------------------------------------
    def fit(self, Xn: np.ndarray, Y: np.ndarray, groups: np.ndarray | None = None,
            axes=None, y_scale=None) -> ContextClusterFitter:
        """Fit the contexts of every column of ``Y`` (n, T), ``axes`` their 1-based
        axis numbers (default 1..T), ``groups`` a trajectory id per row; ``y_scale``
        the torque each column's unit stands for (default 1: ``Y`` is the torque; a
        payload changes the torques, so ``context_terms="payload"`` needs them)."""
        t0 = time.perf_counter()
        Xn, Y, groups, axes, y_scale = self._validate(Xn, Y, groups, axes, y_scale)
        blocks = blocks_of(groups, self.block_rows)
        terms = self._axis_terms(Xn, Y, axes, blocks)
        G, h, yy, counts = block_statistics(self.library, Xn, Y, blocks, terms)
        n_b = counts.size
        block_traj = groups[np.cumsum(counts) - 1]
        rng = np.random.default_rng(self.random_state)
        p_max = max(t.size for t in terms)
        min_blocks = max(2, int(np.ceil(2 * p_max / max(1, self.block_rows))),
                         int(np.ceil(self.min_share * n_b)))
        ids = np.arange(n_b)
        chk_b = ids[self.check_every - 1::self.check_every]
        fit_b = np.setdiff1d(ids, chk_b)
        if fit_b.size < 2 * min_blocks or chk_b.size == 0:
            raise PwmpError(f"clustered fit: {n_b} blocks of {self.block_rows} rows are "
                            f"too few for {p_max} terms; record more data")
        self.n_iter_ = 0
        maps = None
        if self.context_terms == "payload":
            maps = []
            for t, a, s_a in zip(terms, axes, y_scale):
                T, fric = self.library.context_directions(a, t)
                T = T / s_a   # Δθ_n in physical units, column a in units of s_a
                F = np.zeros((t.size, fric.size))
                F[fric, np.arange(fric.size)] = 1.0
                maps.append(np.hstack([T, F]))
        st = _BlockStats(G, h, yy, counts, np.ones(Y.shape[1]), maps=maps)
        one = self._solve(st, fit_b)
        n0 = float(counts[fit_b].sum())
        # s_a²: mean squared error of axis a with one polynomial (step 4)
        s2 = np.array([max(float(_sse(G[a], h[a], yy[:, a], one[a][None])[fit_b].sum())
                           / n0, 1e-300) for a in range(Y.shape[1])])
        st = st.pooled(s2, [Ga[fit_b].sum(axis=0) / n0 for Ga in G], one)
        W_all, self.held_out_costs_ = self._select(
            [one], st, fit_b, chk_b, min_blocks, block_traj, rng,
            lambda W: self._report(axes, W, terms))
        # step 6: the chosen K on every block
        W_all, labels, _ = self._em(W_all, st, ids, min_blocks)
        # step 7: contexts of one axis alone (a wrist's friction), added on held-out gain
        self.axis_contexts_ = {}
        per_axis = [[W[k] for W in W_all] for k in range(Y.shape[1])]
        for k, a in enumerate(axes if self.per_axis and maps is None else ()):
            st_k = st.axis(k)
            Wa, _ = self._select([[w] for w in per_axis[k]], st_k, fit_b, chk_b,
                                 min_blocks, block_traj, rng)
            if len(Wa) > len(per_axis[k]):
                per_axis[k] = [W[0] for W in self._em(Wa, st_k, ids, min_blocks)[0]]
            self.axis_contexts_[a] = len(per_axis[k])
        self.payload_changes_ = (None if maps is None
                                 else self._payload_changes(W_all, maps))
        self.labels_ = labels[blocks]
        self.payload_ = None   # discrete contexts: eq. (5)'s min over them
        self.n_contexts_ = len(W_all)
        self.terms_ = terms
        self.n_blocks_ = n_b
        self.axes_ = axes
        self.polysets_ = {a: PolynomialSet(self.library, [terms[k]] * len(per_axis[k]),
                                           per_axis[k])
                          for k, a in enumerate(axes)}
        self.y_ref_ = {a: reference_scale(Y[:, k]) for k, a in enumerate(axes)}
        self.remaining_ = dict(zip(axes, self._unexplained(Xn, Y, terms, per_axis)))
        self.fit_seconds_ = time.perf_counter() - t0
        return self

    @staticmethod
    def _payload_changes(W_all, maps) -> np.ndarray:
        """(K, N_THETA): each context's Δθ_n from context 0's polynomials, the shared part
        of w_ka − w_0a = T_a Δθ_n + friction (one least squares over all axes)."""
        size, parts = _change_layout(maps)
        rows = np.concatenate([[0], np.cumsum([D.shape[0] for D in maps])])
        A = np.zeros((int(rows[-1]), size))
        for a, (D, v) in enumerate(zip(maps, parts)):
            A[rows[a]:rows[a + 1], v] = D
        out = np.zeros((len(W_all), N_THETA))
        for k in range(1, len(W_all)):
            d = np.concatenate([w - w0 for w, w0 in zip(W_all[k], W_all[0])])
            out[k] = np.linalg.lstsq(A, d, rcond=None)[0][:N_THETA]
        return out

    def _unexplained(self, Xn, Y, terms, per_axis) -> list[int]:
        """Rows of each axis no polynomial predicts within th (eq. 22 row by row); the
        library evaluated once per chunk of rows for all axes."""
        union, pos = _union_columns(terms)
        y_ref = [self.y_ref_[a] for a in self.axes_]
        th = [axis_th(self.th, a) for a in self.axes_]
        bad = [0] * len(terms)
        for lo in range(0, Xn.shape[0], CHUNK_ROWS):
            sl = slice(lo, min(Xn.shape[0], lo + CHUNK_ROWS))
            Phi_u = self.library.evaluate(Xn[sl], union)
            for a, p in enumerate(pos):
                W = np.stack(per_axis[a])
                e = np.abs(Y[sl, a:a + 1] - Phi_u[:, p] @ W.T).min(axis=1)
                bad[a] += int((e / y_ref[a] > th[a]).sum())
        return bad

    def _report(self, axes, W_all, terms):
        if self.progress is None:
            return
        for k, a in enumerate(axes):
            self.progress(a, {"accepted": True, "iteration": len(W_all),
                              "n_models": len(W_all), "remaining_pct": float("nan"),
                              "n_coeffs": int(terms[k].size * len(W_all))})
