"""Continuous payload contexts: one payload mass per block, shared by every axis.

Mode ``"clustered"`` with ``context_terms="continuous"`` (the rigid-body library: a
URDF). A payload held by the last link changes its inertial parameters by Δθ_n = m·u
(:mod:`pwmp.models.core.payload`), so axis a's torque is Φ_a(x)(w_a + m·T_a u), with
T_a the coefficient change per unit Δθ_n
(:meth:`~pwmp.models.core.rigid_body.RigidBodyLibrary.context_directions`), w_a the
axis' coefficients at payload 0 and m constant over a block of ``block_rows`` rows.
Alternating least squares on the blocks' sufficient statistics
(:func:`~pwmp.models.fit.contexts.block_statistics`), every axis' squared error weighed
by 1/s_a² (its mean squared error with one polynomial):

1. u = the mass alone (u_0 = 1, a point mass at the last link's origin), m_b = 0;
2. each block's m_b, one weighted least squares over all axes (w, u fixed);
3. w_a of every axis and the shared u, one joint least squares (the m_b fixed), u
   rescaled so that u_0 = 1: m is in kilograms. With ``shared_parameters`` (the
   default) the axes' regressor coefficients are not free per axis but one set of
   inertial parameters θ of every link, w_a = L_a θ + E_a f_a
   (:meth:`~pwmp.models.core.rigid_body.RigidBodyLibrary.parameter_map`; f_a the
   axis' constant, friction and armature): a link's parameters are identified by
   every torque they enter, not by one axis' alone;
4. steps 2-3 until the joint cost changes by less than ``tol`` (at most ``max_iter``).

The lightest blocks' mass (the ``range_quantile`` of the m_b) becomes payload 0 and the
range [0, m_max] is padded by ``range_pad`` of its span on either side. Each axis gets
its two polynomials P_0 = Φ w_a and P_1 = Φ (w_a + T_a u), and the model the
:class:`~pwmp.models.core.payload.PayloadRange` whose weights are 1/σ_a², σ_a² the
axis' mean squared residual at its blocks' masses.

With ``directions=2`` a second direction v of the last link's parameters (a tool whose
centre of mass and inertia differ from a point mass's) follows step 4:

5. v = the leading principal direction of the blocks' own last-link changes beyond
   m_b·u (each block's Δθ_n by least squares over every axis, its component along u
   removed, weighed by the block's information), s_b = 0;  v carries no mass (v_0 = 0,
   its mass moved into m after every step: m stays in kilograms, s is a change of the
   centre of mass and inertia alone);
6. each block's (m_b, s_b), one weighted least squares in two unknowns;
7. w_a, θ, u and v, one joint least squares (the latents fixed); steps 6-7 until the
   joint cost changes by less than ``tol``.

The coordinate s is scaled so that its ``range_quantile`` block values are 0 and 1,
padded by ``range_pad``; each axis gets a third polynomial P_2 = Φ (w_a + T_a v).
``gain_`` is the share of the joint weighted cost the second direction removes.

With ``tools=K`` (K ≥ 2; not with ``directions=2``) the last link's change is one of K
tools', Δθ_n = c_k + m·u_k (a tool's own offset c_k, c_0 = 0, and its own payload
direction u_k, u_k0 = 1: a tool moves the centre of mass of what it holds), one tool
and one mass per block, after step 4:

5'. the blocks' own last-link changes beyond m_b·u (step 5's) split at the quantiles of
    their leading principal direction: K tools of equal share, c_k = 0, u_k = u;
6'. each block's mass along every tool (step 2 from w_a + T_a c_k), the block taking the
    tool of the least joint cost;
7'. w_a, θ, every u_k and c_k, one joint least squares (the latents fixed: m_b along
    its tool's u, 1 along its c); steps 6'-7' until the joint cost changes by less
    than ``tol``.

The tools are kept when they remove at least ``min_tool_gain`` of the joint cost of
the one-direction fit (``gain_``) and each keeps a block, else the fit stays at one
tool (``tools_`` 1). Each
tool's masses get their own range (``range_quantile``, ``range_pad``), and each axis a
pair P_a,2k = Φ(w_a + T_a(c_k + lo_k u_k)), P_a,2k+1 = P_a,2k + Φ T_a u_k per tool.
"""

from __future__ import annotations

import time

import numpy as np

from pwmp.models.core.errors import PwmpError
from pwmp.models.core.library import FeatureLibrary
from pwmp.models.core.payload import PayloadRange
from pwmp.models.core.polyset import PolynomialSet
from pwmp.models.core.records import axis_th
from pwmp.models.fit.algorithm import reference_scale
from pwmp.models.fit.contexts import (
    CHUNK_ROWS,
    N_THETA,
    _union_columns,
    block_statistics,
    blocks_of,
    fit_inputs,
    ridge_solve,
)

__all__ = ["MAX_TOOLS", "MIN_TOOL_GAIN", "MU_MAX", "PayloadRangeFitter", "describe_tools"]

#: the largest load-friction coefficient μ_a (:mod:`pwmp.models.core.load_friction`),
#: a tenth of the load; μ_a ≥ 0 (friction grows with the load). Unbounded, the wrists'
#: μ went to −1.3 and 0.25 on the development arms (panda-3, ur5-1), their held-out M
#: 18 and 1.2 times the oracle's.
MU_MAX = 0.1
#: the most tools of a fit (``tools``): each costs 20 unknowns and a pair of polynomials
MAX_TOOLS = 4
#: least share of the one-direction fit's joint cost the tools must remove to be kept:
#: a check on the user's declaration, not a detector (benchmarks/tool_gain_benchmark.py
#: on the development arms: 8-22 % with two tools, 12-21 % with one; docs/modelling.md
#: §2k)
MIN_TOOL_GAIN = 0.08

def describe_tools(fit: dict) -> str:
    """One line on the tools of a fit's ``payload_fit`` record (tools asked): kept, with
    their shares of the rows, or why one tool stays."""
    gain = 100.0 * fit["second_gain"]
    if fit.get("tools", 1) > 1:
        shares = " / ".join(f"{100.0 * x:.0f}" for x in fit["tool_shares"])
        return (f"{fit['tools']} kept (they remove {gain:.1f} % of the fit's cost; "
                f"{shares} % of the rows)")
    return (f"1 kept: {fit['tools_asked']} removed {gain:.1f} % of the fit's cost, under "
            f"the {100.0 * fit.get('min_tool_gain', MIN_TOOL_GAIN):g} % that keeps them")


class PayloadRangeFitter:
    """One payload mass per block over a continuous range, shared by every axis.

    Parameters
    ----------
    library : fitted rigid-body library (``context_directions``)
    th : precision threshold of eq. (22), one or one per axis (reported: the rows
        explained within it)
    block_rows : rows of a block (one payload mass)
    max_iter : most alternating steps
    tol : relative change of the joint cost that stops them
    ridge : ridge of each least squares, relative to its diagonal
    range_quantile : quantile of the block masses taken as the range's ends
    range_pad : padding of the range on either side, as a share of its span
    shared_parameters : one θ of every link for all axes (step 3), else free
        regressor coefficients per axis
    directions : 1 (a payload mass) or 2 (and a second direction, steps 5-7)
    tools : K, the tools of steps 5'-7' (1: none)
    min_tool_gain : least share of the joint cost the tools must remove to be kept
    progress : ``progress(axis, record)`` (Fig.-5 records, as the other fitters)

    Attributes
    ----------
    polysets_ : {axis: PolynomialSet} of P_a0, P_a1 (, P_a2)
    payload_ : the :class:`~pwmp.models.core.payload.PayloadRange`
    direction_ : u (10,), Δθ_n per kilogram
    second_direction_ : v (10,), Δθ_n per unit of s (None with one direction)
    gain_ : share of the joint weighted cost removed by v, or by the tools (0 with
        one direction and one tool)
    tools_ : tools kept (1 when ``tools`` is 1 or their gain is under ``min_tool_gain``)
    tool_shares_ : share of the rows of each kept tool's blocks
    tool_of_ : the tool of every row's block (None with one tool)
    converged_ : every alternation of the last fit stopped on ``tol``, not on
        ``max_iter``
    parameters_ : θ (10 n,) at payload 0, in the library's units (None without
        ``shared_parameters``); directions no torque excites stay near 0 (the ridge)
    masses_ : the block mass of every row (kg)
    second_ : the block coordinate s of every row (None with one direction)
    remaining_ : {axis: rows not explained within th}
    extra_coefs_ : (T,) coefficients of ``fit``'s ``extra`` columns (None without)
    """

    def __init__(self, library: FeatureLibrary, *, th: float = 0.3,
                 block_rows: int = 62, max_iter: int = 50, tol: float = 1e-7,
                 ridge: float = 1e-9, range_quantile: float = 0.005,
                 range_pad: float = 0.1, shared_parameters: bool = True,
                 directions: int = 1, tools: int = 1, min_tool_gain: float = MIN_TOOL_GAIN,
                 progress=None):
        self.library = library
        self.th = th
        self.block_rows = block_rows
        self.max_iter = max_iter
        self.tol = tol
        self.ridge = ridge
        self.range_quantile = range_quantile
        self.range_pad = range_pad
        self.shared_parameters = shared_parameters
        self.directions = directions
        self.tools = tools
        self.min_tool_gain = min_tool_gain
        self.progress = progress

    def _validate(self, Xn, Y, groups, axes, y_scale):
        if not hasattr(self.library, "context_directions"):
            raise PwmpError("context_terms 'continuous' needs the rigid_body library (a "
                            "URDF): only it knows the last link's parameters")
        if self.block_rows < 1 or self.max_iter < 1 or not 0 <= self.range_quantile < 0.5:
            raise PwmpError("continuous payload fit needs block_rows >= 1, max_iter >= 1 "
                            "and 0 <= range_quantile < 0.5")
        if self.directions not in (1, 2):
            raise PwmpError(f"continuous payload fit: directions is 1 or 2 (got "
                            f"{self.directions!r})")
        if (isinstance(self.tools, bool) or not isinstance(self.tools, (int, np.integer))
                or not 1 <= self.tools <= MAX_TOOLS):
            raise PwmpError(f"continuous payload fit: tools is an integer in 1..{MAX_TOOLS} "
                            f"(got {self.tools!r})")
        if self.tools > 1 and self.directions != 1:
            raise PwmpError("continuous payload fit: tools need one payload direction "
                            "(directions 1)")
        if not 0 <= self.min_tool_gain < 1:
            raise PwmpError(f"continuous payload fit: min_tool_gain must be in [0, 1) "
                            f"(got {self.min_tool_gain!r})")
        return fit_inputs(Xn, Y, groups, axes, y_scale, "continuous payload fit")

    def fit(self, Xn: np.ndarray, Y: np.ndarray, groups: np.ndarray | None = None,
            axes=None, y_scale=None, extra=None) -> PayloadRangeFitter:
        """Fit the payload range of every column of ``Y`` (n, T), ``axes`` their
        1-based axis numbers, ``groups`` a trajectory id per row, ``y_scale`` the
        torque each column's unit stands for (the masses are in kilograms).
        ``extra(p0, rows)``: one more regressor column per axis outside the library,
        from the first fit's P_0 ``p0`` (k, T) on the rows ``rows`` (a slice), e.g. the
        load-friction column (:func:`~pwmp.models.core.load_friction.load_column`).
        After the fit the library is evaluated once more to add them (on its P_0 at
        the lightest blocks), and the fit runs again, the columns' coefficients
        (``extra_coefs_``, the same in every context) bounded to [0, :data:`MU_MAX`];
        the polynomials then model Y less that term."""
        t0 = time.perf_counter()
        Xn, Y, groups, axes, y_scale = self._validate(Xn, Y, groups, axes, y_scale)
        self._k_x = 0
        terms = [np.asarray(self.library.axis_terms(a), dtype=np.int64) for a in axes]
        T = [self.library.context_directions(a, t)[0] / s for a, t, s
             in zip(axes, terms, y_scale)]
        maps, n_th = self._parameter_maps(axes, terms, y_scale)
        blocks = blocks_of(groups, self.block_rows)
        # with extra columns Φ is needed twice more: kept, not evaluated again (about
        # 8·n·|union| bytes: 250 MB at 160 k rows of a 6-axis arm)
        chunks = None if extra is None else []
        G, h, yy, counts = block_statistics(self.library, Xn, Y, blocks, terms, chunks)
        if counts.size < 2:
            raise PwmpError(f"continuous payload fit: {counts.size} block of "
                            f"{self.block_rows} rows; record more data")
        self._solve(G, h, yy, counts, T, maps, n_th, axes, terms, blocks)
        if extra is not None:   # the extra columns on P_0 at the lightest blocks, again
            self._k_x = 1
            w0 = [self.polysets_[a].coefs[0] for a in axes]
            G, h = self._with_extra(chunks, Y, G, h, w0, extra)
            T = [np.vstack([Ta, np.zeros((1, N_THETA))]) for Ta in T]
            maps, n_th = self._parameter_maps(axes, terms, y_scale, 1)
            self._solve(G, h, yy, counts, T, maps, n_th, axes, terms, blocks,
                        n_iter=self.n_iter_)   # the progress counts on
        self.y_ref_ = {a: reference_scale(Y[:, k]) for k, a in enumerate(axes)}
        self.remaining_ = dict(zip(axes, self._unexplained(Xn, Y, extra, chunks)))
        self.fit_seconds_ = time.perf_counter() - t0
        return self

    def _solve(self, G, h, yy, counts, T, maps, n_th, axes, terms, blocks,
               n_iter=0) -> None:
        """Steps 1-7 on the blocks' statistics, and the attributes of the fit (all but
        ``y_ref_``, ``remaining_`` and ``fit_seconds_``); ``n_iter_`` counts on from
        ``n_iter``."""
        n = float(counts.sum())
        # s_a²: each axis' mean squared error with one polynomial (the joint weights)
        S0 = [g.sum(axis=0) for g in G]
        H0 = [v.sum(axis=0) for v in h]
        w = [ridge_solve(A.copy(), b, self.ridge) for A, b in zip(S0, H0)]
        s2 = np.array([max(self._sse(G[a], h[a], yy[:, a], w[a], 0.0).sum() / n, 1e-300)
                       for a in range(len(axes))])
        u = np.zeros(N_THETA)
        u[0] = 1.0
        self.n_iter_ = n_iter
        self.converged_ = True
        w, u, theta = self._one_direction(G, h, yy, S0, H0, T, s2, maps, n_th, w, u,
                                          axes, terms)
        m = self._masses(G, h, w, T, u, s2)
        v = s = second = None
        self.gain_ = 0.0
        self.tools_, self.tool_shares_, self.tool_of_ = 1, [1.0], None
        if self.directions == 2:
            w, u, v, m, s, theta, self.gain_ = self._second(G, h, yy, S0, H0, T, w, u, m,
                                                            s2, maps, n_th)
        elif self.tools > 1:
            fit = self._tool_fit(G, h, yy, S0, H0, T, w, u, m, s2, maps, n_th, axes,
                                 terms)
            if fit[-1] >= self.min_tool_gain and np.unique(fit[4]).size == self.tools:
                self._finish_tools(G, h, yy, counts, T, blocks, axes, terms, n_th, *fit)
                return
            self.gain_ = fit[-1]
        lo, hi = np.quantile(m, [self.range_quantile, 1.0 - self.range_quantile])
        pad = self.range_pad * (hi - lo)
        w = [wa + lo * (Ta @ u) for wa, Ta in zip(w, T)]   # the lightest blocks: 0 kg
        m = m - lo
        if v is not None:   # s: its range quantiles at 0 and 1
            s_lo, s_hi = np.quantile(s, [self.range_quantile, 1.0 - self.range_quantile])
            span = s_hi - s_lo if s_hi > s_lo else 1.0
            w = [wa + s_lo * (Ta @ v) for wa, Ta in zip(w, T)]
            shift_theta = s_lo * v
            v, s = v * span, (s - s_lo) / span
            second = (-self.range_pad, 1.0 + self.range_pad)
        var = np.array([max(self._sse(G[a], h[a], yy[:, a], w[a], m, T[a] @ u,
                                      None if v is None else (s, T[a] @ v)).sum() / n,
                            1e-300) for a in range(len(axes))])
        self.payload_ = PayloadRange(lo=float(-pad), hi=float(hi - lo + pad),
                                     weights=tuple(float(x) for x in 1.0 / var),
                                     second=second)
        self.direction_ = u
        self.second_direction_ = v
        if n_th:   # θ at payload 0: the lightest blocks' mass moved into θ_n
            theta = theta.copy()
            theta[-N_THETA:] += lo * u
            if v is not None:
                theta[-N_THETA:] += shift_theta
        self.second_ = None if s is None else s[blocks]
        self._set_fit(theta, n_th, m, blocks, counts, axes, terms, w,
                      [[wa, wa + Ta @ u] + ([] if v is None else [wa + Ta @ v])
                       for wa, Ta in zip(w, T)])

    def _set_fit(self, theta, n_th, m, blocks, counts, axes, terms, w, coefs) -> None:
        """The attributes every fit sets: θ, the rows' masses, the polynomials (``coefs``
        per axis: its P_j's coefficients, the extra columns' after the terms)."""
        self.parameters_ = theta if n_th else None
        self.masses_ = m[blocks]
        self.n_blocks_ = int(counts.size)
        self.axes_ = axes
        self.terms_ = terms
        p = [t.size for t in terms]
        self.polysets_ = {a: PolynomialSet(self.library, [t] * len(c), [ck[:pa] for ck in c])
                          for a, t, c, pa in zip(axes, terms, coefs, p)}
        self.extra_coefs_ = (np.array([wa[pa] for wa, pa in zip(w, p)]) if self._k_x
                             else None)

    # -- the alternating steps ------------------------------------------------------
    def _one_direction(self, G, h, yy, S0, H0, T, s2, maps, n_th, w, u, axes, terms):
        """Steps 2-4 from (w, u): (w, u, θ), ``n_iter_`` counting on."""
        cost, theta = np.inf, None
        for _ in range(self.max_iter):
            self.n_iter_ += 1
            m = self._masses(G, h, w, T, u, s2)
            w, (u,), theta = self._joint(G, h, S0, H0, T, [m], s2, maps, n_th)
            scale = u[0] if abs(u[0]) > 1e-9 * np.linalg.norm(u) else np.linalg.norm(u)
            u, m = u / scale, m * scale
            new = self._cost(G, h, yy, T, s2, w, u, m)
            if self.progress is not None:
                self._report(axes, terms)
            if abs(cost - new) <= self.tol * max(abs(new), 1e-300):
                break
            cost = new
        else:
            self.converged_ = False
        return w, u, theta

    @staticmethod
    def _with_extra(chunks, Y, G, h, w, extra):
        """G, h of every axis with its ``extra`` column after its terms (p + 1), the
        column computed from P_0 = Φ w_a of each of the ``chunks`` kept by
        :func:`block_statistics`."""
        Gx = [np.zeros((g.shape[0], g.shape[1] + 1, g.shape[1] + 1)) for g in G]
        hx = [np.zeros((v.shape[0], v.shape[1] + 1)) for v in h]
        for a in range(len(G)):
            Gx[a][:, :-1, :-1], hx[a][:, :-1] = G[a], h[a]
        for rows, Phi_u, pos, parts in chunks:
            p0 = np.column_stack([Phi_u[:, p] @ wa for p, wa in zip(pos, w)])
            c = extra(p0, rows)
            if c.shape != p0.shape or not np.all(np.isfinite(c)):
                raise PwmpError("continuous payload fit: the extra columns must be "
                                "finite, one per axis")
            for b, r in parts:
                for k, p in enumerate(pos):
                    ck = c[r, k]
                    Gx[k][b, :-1, -1] = Gx[k][b, -1, :-1] = Phi_u[r][:, p].T @ ck
                    Gx[k][b, -1, -1] = ck @ ck
                    hx[k][b, -1] = ck @ Y[rows][r, k]
        return Gx, hx

    @staticmethod
    def _sse(Ga, ha, yy_a, wa, m, ga=None, second=None) -> np.ndarray:
        """Squared error (B,) of axis a's blocks at their masses m (ga = T_a u) and,
        with ``second`` = (s, T_a v), their coordinates s."""
        c = wa[None, :] + (0.0 if ga is None else np.outer(np.broadcast_to(m, ha.shape[:1]),
                                                           ga))
        if second is not None:
            c = c + np.outer(second[0], second[1])
        quad = np.einsum("bp,bp->b", np.matmul(Ga, c[:, :, None])[:, :, 0], c)
        return np.maximum(yy_a - 2.0 * np.einsum("bp,bp->b", ha, c) + quad, 0.0)

    @classmethod
    def _cost(cls, G, h, yy, T, s2, w, u, m, v=None, s=None) -> float:
        """The joint cost: Σ_a of axis a's squared error at the blocks' masses m (and
        coordinates s along v) over s_a²."""
        return sum(float(cls._sse(G[a], h[a], yy[:, a], w[a], m, T[a] @ u,
                                  None if v is None else (s, T[a] @ v)).sum()) / s2[a]
                   for a in range(len(G)))

    @staticmethod
    def _masses(G, h, w, T, u, s2) -> np.ndarray:
        """Step 2: m_b = Σ_a gᵀ(h_ab − G_ab w_a)/s_a² / Σ_a gᵀG_ab g/s_a², g = T_a u."""
        num = np.zeros(G[0].shape[0])
        den = np.zeros_like(num)
        for Ga, ha, wa, Ta, s in zip(G, h, w, T, s2):
            g = Ta @ u
            Gg = Ga @ g
            num += (ha @ g - Gg @ wa) / s
            den += (Gg @ g) / s
        return np.where(den > 0, num / np.where(den > 0, den, 1.0), 0.0)

    def _parameter_maps(self, axes, terms, y_scale, k_x=0) -> tuple[list, int]:
        """(per axis M_a = [L_a | E_a] (p_a + k_x, n_θ + f_a), n_θ), w_a = M_a (θ, f_a)
        (step 3): L_a the coefficients per unit θ (in units of the axis' scale), E_a the
        columns of the identity at the terms θ does not set and at the ``k_x`` extra
        columns after the terms; without ``shared_parameters`` n_θ = 0 and M_a = I
        (every coefficient free)."""
        if not self.shared_parameters:
            return [np.eye(t.size + k_x) for t in terms], 0
        maps = []
        for a, t, s in zip(axes, terms, y_scale):
            L, free = self.library.parameter_map(a, t)
            free = np.concatenate([free, t.size + np.arange(k_x)])
            E = np.zeros((t.size + k_x, free.size))
            E[free, np.arange(free.size)] = 1.0
            maps.append(np.hstack([np.vstack([L / s, np.zeros((k_x, L.shape[1]))]), E]))
        return maps, L.shape[1]

    def _joint(self, G, h, S0, H0, T, ms, s2, maps, n_th):
        """Steps 3 and 7: (w_a of every axis, the directions, θ) of the joint least
        squares at the latents ``ms`` (one (B,) array per direction, the masses first),
        in the unknowns z = (θ, f_1, …, f_A, u (, v)) of :meth:`_parameter_maps`;
        ``S0``, ``H0`` the per-axis sums of G and h over the blocks (the same at every
        step)."""
        at = n_th + np.concatenate([[0], np.cumsum([M.shape[1] - n_th for M in maps])])
        at = at.astype(int)
        K = len(ms)
        dim = at[-1] + K * N_THETA
        N, r = np.zeros((dim, dim)), np.zeros(dim)
        uu = [np.arange(at[-1] + k * N_THETA, at[-1] + (k + 1) * N_THETA)
              for k in range(K)]
        for a, (Ga, ha, Sa, Ha, Ta, s, M) in enumerate(zip(G, h, S0, H0, T, s2, maps)):
            z = np.concatenate([np.arange(n_th), np.arange(at[a], at[a + 1])])
            N[np.ix_(z, z)] += M.T @ Sa @ M / s
            r[z] += M.T @ Ha / s
            for k, mk in enumerate(ms):
                S1 = M.T @ np.tensordot(mk, Ga, axes=1) @ Ta
                N[np.ix_(z, uu[k])] += S1 / s
                N[np.ix_(uu[k], z)] += S1.T / s
                for j in range(k, K):
                    C = Ta.T @ np.tensordot(mk * ms[j], Ga, axes=1) @ Ta / s
                    N[np.ix_(uu[k], uu[j])] += C
                    if j != k:
                        N[np.ix_(uu[j], uu[k])] += C.T
                r[uu[k]] += Ta.T @ (mk @ ha) / s
        if self._k_x:   # μ_a, the last free unknown of each axis, bounded
            z = self._bounded_solve(N, r, at[1:] - 1)
        else:
            z = ridge_solve(N, r, self.ridge)
        return ([M @ np.concatenate([z[:n_th], z[at[a]:at[a + 1]]])
                 for a, M in enumerate(maps)], [z[k] for k in uu], z[:n_th])

    def _bounded_solve(self, N, r, idx) -> np.ndarray:
        """The ridge least squares N z = r with the unknowns ``idx`` (the load-friction
        coefficients μ_a) in [0, :data:`MU_MAX`]: those outside are fixed at the bound
        they crossed and the others solved again, until none crosses (at most
        ``len(idx)`` times)."""
        z = ridge_solve(N.copy(), r, self.ridge)
        fixed = np.zeros(N.shape[0], dtype=bool)
        for _ in range(len(idx)):
            out = idx[(z[idx] < 0.0) | (z[idx] > MU_MAX)]
            if out.size == 0:
                break
            z[out] = np.clip(z[out], 0.0, MU_MAX)
            fixed[out] = True
            free = ~fixed
            z[free] = ridge_solve(N[np.ix_(free, free)].copy(),
                                  r[free] - N[np.ix_(free, fixed)] @ z[fixed], self.ridge)
        return z

    # -- the second direction (steps 5-7) ---------------------------------------------
    def _second(self, G, h, yy, S0, H0, T, w, u, m, s2, maps, n_th):
        """Steps 5-7 from the one-direction fit (w, u, m): (w, u, v, m, s, θ, gain)."""
        one = self._cost(G, h, yy, T, s2, w, u, m)
        v = self._initial_second(G, h, w, T, u, m, s2)
        theta, old = None, np.inf
        for _ in range(self.max_iter):
            self.n_iter_ += 1
            m, s = self._latents2(G, h, w, T, u, v, s2)
            w, (u, v), theta = self._joint(G, h, S0, H0, T, [m, s], s2, maps, n_th)
            scale = u[0] if abs(u[0]) > 1e-9 * np.linalg.norm(u) else np.linalg.norm(u)
            u, m = u / scale, m * scale
            u, v, m, s = self._massless(u, v, m, s)
            new = self._cost(G, h, yy, T, s2, w, u, m, v, s)
            if abs(old - new) <= self.tol * max(abs(new), 1e-300):
                break
            old = new
        else:
            self.converged_ = False
        m, s = self._latents2(G, h, w, T, u, v, s2)
        return w, u, v, m, s, theta, float(
            1.0 - self._cost(G, h, yy, T, s2, w, u, m, v, s) / max(one, 1e-300))

    @staticmethod
    def _massless(u, v, m, s):
        """The same torques m·u + s·v with v carrying no mass (v_0 = 0, u_0 = 1: m stays
        in kilograms, s is a change of the centre of mass and inertia alone) and v of
        unit norm: v → v − v_0·u, m → m + v_0·s, then v, s rescaled."""
        c = v[0] / u[0]
        v, m = v - c * u, m + c * s
        norm = float(np.linalg.norm(v)) or 1.0
        return u, v / norm, m, s * norm

    def _initial_second(self, G, h, w, T, u, m, s2) -> np.ndarray:
        """Step 5: v (10,), unit norm, the leading principal direction of the blocks'
        last-link changes beyond m_b·u, their component along u removed."""
        return self._leading_change(*self._block_changes(G, h, w, T, u, m, s2), u)

    def _leading_change(self, D, info, u) -> np.ndarray:
        """v (10,), unit norm, no mass: the information-weighted leading principal
        direction of the blocks' own changes ``D`` (B, 10) with their component along u
        and their mean removed (step 5 on :meth:`_block_changes`)."""
        un = u / np.linalg.norm(u)
        D = D - np.outer(D @ un, un)
        D = D - np.average(D, axis=0, weights=info)
        _, vecs = np.linalg.eigh((D * info[:, None]).T @ D)
        v = vecs[:, -1]
        return self._massless(u, v, np.zeros(1), np.zeros(1))[1]

    @staticmethod
    def _latents2(G, h, w, T, u, v, s2) -> tuple[np.ndarray, np.ndarray]:
        """Step 6: every block's (m_b, s_b), the weighted least squares of
        :meth:`_masses` in two unknowns (m_b alone where the two directions are not
        separable in the block)."""
        n11, n12, n22, b1, b2 = (np.zeros(G[0].shape[0]) for _ in range(5))
        for Ga, ha, wa, Ta, sa in zip(G, h, w, T, s2):
            g, k = Ta @ u, Ta @ v
            Gg, Gk = Ga @ g, Ga @ k
            res = ha - Ga @ wa
            n11 += Gg @ g / sa
            n12 += Gg @ k / sa
            n22 += Gk @ k / sa
            b1 += res @ g / sa
            b2 += res @ k / sa
        det = n11 * n22 - n12 * n12
        free = det > 1e-12 * np.maximum(n11 * n22, 1e-300)
        safe = np.where(free, det, 1.0)
        alone = np.where(n11 > 0, b1 / np.where(n11 > 0, n11, 1.0), 0.0)
        return (np.where(free, (n22 * b1 - n12 * b2) / safe, alone),
                np.where(free, (n11 * b2 - n12 * b1) / safe, 0.0))

    # -- tools (steps 5'-7') ----------------------------------------------------------
    def _tool_fit(self, G, h, yy, S0, H0, T, w, u, m, s2, maps, n_th, axes, terms):
        """Steps 5'-7' from the one-direction fit (w, u, m): (w, U, C, m, labels, θ,
        gain), U and C the tools' directions and offsets (C[0] = 0)."""
        K, B = self.tools, G[0].shape[0]
        one = self._cost(G, h, yy, T, s2, w, u, m)
        D, info = self._block_changes(G, h, w, T, u, m, s2)
        proj = D @ self._leading_change(D, info, u)
        lab = np.searchsorted(np.quantile(proj, np.linspace(0, 1, K + 1)[1:-1]), proj)
        U = [u.copy() for _ in range(K)]
        C = [np.zeros(N_THETA) for _ in range(K)]
        theta, old, new = None, np.inf, one
        for it in range(self.max_iter):
            self.n_iter_ += 1
            if it:   # step 6' (the first pass keeps step 5''s split and masses)
                costs, ms = self._tool_latents(G, h, yy, T, w, U, C, s2)
                lab = costs.argmin(axis=0)
                m = ms[lab, np.arange(B)]
            lat = ([np.where(lab == k, m, 0.0) for k in range(K)]
                   + [(lab == k).astype(float) for k in range(1, K)])
            w, dirs, theta = self._joint(G, h, S0, H0, T, lat, s2, maps, n_th)
            U, C = list(dirs[:K]), [np.zeros(N_THETA), *dirs[K:]]
            for k in range(K):   # u_k0 = 1: m in kilograms along every tool
                norm = float(np.linalg.norm(U[k]))
                if not (lab == k).any() or not norm > 0:
                    U[k] = U[0] if k else u
                    continue
                scale = U[k][0] if abs(U[k][0]) > 1e-9 * norm else norm
                U[k] = U[k] / scale
                m = np.where(lab == k, m * scale, m)
            new = self._tool_cost(G, h, yy, T, s2, w, U, C, m, lab)
            if self.progress is not None:
                self._report(axes, terms, 2 * K)
            if abs(old - new) <= self.tol * max(abs(new), 1e-300):
                break
            old = new
        else:
            self.converged_ = False
        return w, U, C, m, lab, theta, float(1.0 - new / max(one, 1e-300))

    @staticmethod
    def _block_changes(G, h, w, T, u, m, s2) -> tuple[np.ndarray, np.ndarray]:
        """(B, 10): each block's own Δθ_n beyond m_b·u, by least squares over every axis
        (a small ridge on each block's information), and that information (B,) (the
        trace of its normal matrix)."""
        Nb = sum(np.einsum("pi,bpq,qj->bij", Ta, Ga, Ta) / sa
                 for Ga, Ta, sa in zip(G, T, s2))
        rb = sum(np.einsum("pi,bp->bi", Ta, ha - np.einsum("bpq,q->bp", Ga, wa)
                           - m[:, None] * (Ga @ (Ta @ u))) / sa
                 for Ga, ha, wa, Ta, sa in zip(G, h, w, T, s2))
        info = np.trace(Nb, axis1=1, axis2=2)
        ridge = 1e-6 * np.maximum(info, 1e-300) / N_THETA
        return np.linalg.solve(Nb + ridge[:, None, None] * np.eye(N_THETA),
                               rb[..., None])[..., 0], info

    def _tool_latents(self, G, h, yy, T, w, U, C, s2) -> tuple[np.ndarray, np.ndarray]:
        """Step 6': (K, B) joint costs and masses of every block along every tool."""
        costs, ms = [], []
        for Uk, Ck in zip(U, C):
            base = [wa + Ta @ Ck for wa, Ta in zip(w, T)]
            mk = self._masses(G, h, base, T, Uk, s2)
            ms.append(mk)
            costs.append(sum(self._sse(G[a], h[a], yy[:, a], base[a], mk, T[a] @ Uk) / s2[a]
                             for a in range(len(G))))
        return np.array(costs), np.array(ms)

    @classmethod
    def _tool_cost(cls, G, h, yy, T, s2, w, U, C, m, lab) -> float:
        """The joint cost of the blocks at their tools and masses."""
        total = 0.0
        for k, (Uk, Ck) in enumerate(zip(U, C)):
            sel = lab == k
            if sel.any():
                total += sum(float(cls._sse(G[a][sel], h[a][sel], yy[sel, a],
                                            w[a] + T[a] @ Ck, m[sel], T[a] @ Uk).sum())
                             / s2[a] for a in range(len(G)))
        return total

    def _finish_tools(self, G, h, yy, counts, T, blocks, axes, terms, n_th,
                      w, U, C, m, lab, theta, gain) -> None:
        """The attributes of a fit that kept its tools: each tool's range from its own
        blocks' masses, its pair of polynomials, and the weights 1/σ_a² at the blocks'
        tools and masses."""
        K, n = len(U), float(counts.sum())
        ranges, lows, coefs = [], [], [[] for _ in axes]
        sse = np.zeros(len(axes))
        for k in range(K):
            sel = lab == k
            mk = m[sel] if sel.any() else np.zeros(1)
            lo, hi = np.quantile(mk, [self.range_quantile, 1.0 - self.range_quantile])
            pad = self.range_pad * (hi - lo)
            ranges.append((float(-pad), float(hi - lo + pad)))
            lows.append(lo)
            m = np.where(sel, m - lo, m)
            for a, (wa, Ta) in enumerate(zip(w, T)):
                base = wa + Ta @ (C[k] + lo * U[k])
                coefs[a] += [base, base + Ta @ U[k]]
                if sel.any():
                    sse[a] += self._sse(G[a][sel], h[a][sel], yy[sel, a], base, m[sel],
                                        Ta @ U[k]).sum()
        var = np.maximum(sse / n, 1e-300)
        if n_th:   # θ with tool 0 at its lightest blocks' mass
            theta = theta.copy()
            theta[-N_THETA:] += lows[0] * U[0]
        self.payload_ = PayloadRange(lo=ranges[0][0], hi=ranges[0][1],
                                     weights=tuple(float(x) for x in 1.0 / var),
                                     tools=tuple(ranges[1:]))
        self.gain_, self.tools_ = gain, K
        self.tool_shares_ = [float(counts[lab == k].sum() / n) for k in range(K)]
        self.tool_of_ = lab[blocks]
        self.direction_, self.second_direction_, self.second_ = U[0], None, None
        self._set_fit(theta, n_th, m, blocks, counts, axes, terms, w, coefs)

    # -- reports ----------------------------------------------------------------------
    def _unexplained(self, Xn, Y, extra=None, chunks=None) -> list[int]:
        """Rows of each axis not predicted within th (eq. 22 row by row) at the mass each
        row estimates (:meth:`PayloadRange.errors`), every P_j offset by the extra
        columns' term on the final P_0 (as the model computes it); on the ``chunks``
        of :func:`block_statistics` when kept."""
        union, pos = _union_columns(self.terms_)
        y_ref = np.array([self.y_ref_[a] for a in self.axes_])
        th = np.array([axis_th(self.th, a) for a in self.axes_])
        W = [np.stack(self.polysets_[a].coefs, axis=1) for a in self.axes_]
        bad = np.zeros(len(self.axes_), dtype=np.int64)
        if chunks is None:
            chunks = ((sl, self.library.evaluate(Xn[sl], union)) for sl in
                      (slice(lo, min(Xn.shape[0], lo + CHUNK_ROWS))
                       for lo in range(0, Xn.shape[0], CHUNK_ROWS)))
        for sl, Phi_u, *_ in chunks:
            P = [Phi_u[:, p] @ Wa for p, Wa in zip(pos, W)]
            y = Y[sl]
            if extra is not None:
                y = y - self.extra_coefs_ * extra(np.column_stack([Pk[:, 0] for Pk in P]),
                                                  sl)
            e = self.payload_.errors(*(np.column_stack([y[:, k] - Pk[:, j]
                                                        for k, Pk in enumerate(P)])
                                       for j in range(self.payload_.n_polynomials)))
            bad += (e / y_ref > th).sum(axis=0)
        return [int(b) for b in bad]

    def _report(self, axes, terms, n_models=None):
        n_models = n_models or 1 + self.directions
        for k, a in enumerate(axes):
            self.progress(a, {"accepted": True, "iteration": self.n_iter_,
                              "n_models": n_models, "remaining_pct": float("nan"),
                              "n_coeffs": int(n_models * terms[k].size)})
