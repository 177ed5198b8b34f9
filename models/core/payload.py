"""A continuous payload range: the hidden context as one payload mass shared by every axis.

A payload (or a tool) held by the last link changes its inertial parameters by
Δθ_n = m·u, a mass m along one direction u (a point of fixed centre of mass scales its
first moments and inertia with m), and enters every axis' torque τ_i = Y_i θ at once.
Mode ``"clustered"`` with ``context_terms="continuous"`` stores, per axis a, two
polynomials: P_a0 (payload 0) and P_a1 (one kilogram more), so that

    P_a(x; m) = P_a0(x) + m·(P_a1(x) − P_a0(x)),    0 ≤ m ≤ m_max.

Each row estimates its own m from all axes at once, by the weighted least squares of
the two-polynomial residuals, clipped to the trained range:

    m̂ = clip(Σ_a w_a r_a g_a / Σ_a w_a g_a², m_lo, m_hi),   r_a = y_a − P_a0, g_a = P_a1 − P_a0,

and the residual of axis a is e_a = |r_a − m̂·g_a|, the role of eq. (5)'s min over
the polynomials. One mass for every axis: a fault on one axis moves m̂ only by that
axis' share of the weights Σ_a w_a g_a², where the min of eq. (5) lets each axis pick
its own polynomial. The weights w_a = 1/σ_a² are the axes' healthy residual variances.
Rows out of an axis' domain leave that axis out of m̂ (NaN, as in eq. 5); a row with
no axis left has m̂ NaN. Stateless: every row is estimated on its own (the streaming
agent needs no buffer for it).

A second direction (``second``, the range [s_lo, s_hi] of its coordinate): a tool
change moves the last link's parameters along a direction of its own, Δθ_n = m·u + s·v,
and each axis holds a third polynomial P_a2 (s one unit more), g2_a = P_a2 − P_a0. Each
row then estimates (m̂, ŝ) by the same weighted least squares in two unknowns over the
box [m_lo, m_hi] × [s_lo, s_hi] (a convex quadratic: its minimum is the free solution
when it lies inside, else the best of the four edges' clipped one-dimensional ones),
and e_a = |r_a − m̂·g_a − ŝ·g2_a|.

Tools (``tools``, the mass ranges of tools 1 … K−1; tool 0's is [``lo``, ``hi``]): a
robot that changes tools changes the last link's parameters by a tool's own offset c_k
and carries the payload along the tool's own direction u_k, Δθ_n = c_k + m·u_k (a tool
moves the centre of mass of what it holds). Each axis holds the pair P_a,2k (tool k,
payload 0) and P_a,2k+1 (one kilogram more) per tool, and each row picks the tool whose
clipped mass m̂_k (the formula above on its pair) leaves the least weighted squared
error Σ_a w_a e_a² over every axis at once, the role of eq. (5)'s min over the contexts
(one tool for every axis: a fault on one axis cannot pick its own tool).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from pwmp.models.core.errors import PwmpError

__all__ = ["PayloadRange"]


@dataclass(frozen=True)
class PayloadRange:
    """The trained payload range [``lo``, ``hi``] (kg), each axis' weight 1/σ_a²
    (``weights``, in the model's axis order) and, with a second direction, the range
    ``second`` = (s_lo, s_hi) of its coordinate, or with tools the mass ranges
    ``tools`` of tools 1 … K−1, of a model whose axes hold the polynomials P_a0, P_a1
    (and P_a2, or a pair per tool) of the module docstring."""

    lo: float
    hi: float
    weights: tuple[float, ...]
    second: tuple[float, float] | None = None
    tools: tuple[tuple[float, float], ...] | None = None

    def __post_init__(self):
        w = np.asarray(self.weights, dtype=float)
        if not (np.isfinite(self.lo) and np.isfinite(self.hi) and self.lo <= self.hi):
            raise PwmpError(f"payload range [{self.lo}, {self.hi}] kg is not a range")
        if w.ndim != 1 or w.size == 0 or not np.all(np.isfinite(w)) or np.any(w <= 0):
            raise PwmpError("payload range weights must be positive, one per axis")
        if self.second is not None:
            s = tuple(self.second)
            if len(s) != 2 or not (np.isfinite(s[0]) and np.isfinite(s[1])
                                   and s[0] <= s[1]):
                raise PwmpError(f"payload range: second direction {self.second} is not "
                                "a range")
        if self.tools is not None:
            if self.second is not None:
                raise PwmpError("payload range: tools and a second direction do not mix")
            if len(self.tools) == 0 or any(
                    len(r) != 2 or not (np.isfinite(r[0]) and np.isfinite(r[1])
                                        and r[0] <= r[1]) for r in self.tools):
                raise PwmpError(f"payload range: tool ranges {self.tools} are not "
                                "ranges, one per tool after the first")

    @property
    def n_directions(self) -> int:
        """Directions of the last link's parameters each row estimates (1 or 2; 1 with
        tools: one per tool, the row's tool chosen)."""
        return 1 if self.second is None else 2

    @property
    def n_tools(self) -> int:
        """Tools K: each has its pair of polynomials (1 without ``tools``)."""
        return 1 if self.tools is None else 1 + len(self.tools)

    @property
    def n_polynomials(self) -> int:
        """Polynomials per axis: P_0, P_1 (and P_2), or a pair per tool."""
        return 2 * self.n_tools if self.tools is not None else 1 + self.n_directions

    def mass(self, r: np.ndarray, g: np.ndarray) -> np.ndarray:
        """m̂ per row of the residuals at payload 0 ``r`` and the per-kilogram changes
        ``g`` (both (n, A), NaN on an axis out of its domain): the module's formula."""
        return _clipped_mass(r, g, self.weights, self.lo, self.hi)

    def latents(self, r: np.ndarray, g: np.ndarray,
                g2: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(m̂, ŝ) per row with a second direction: the box-constrained weighted least
        squares of the module docstring (``g2`` the changes per unit of s); NaN on a row
        with no axis in its domain."""
        if self.second is None:
            raise PwmpError("payload range: no second direction")
        ok = np.isfinite(r) & np.isfinite(g) & np.isfinite(g2)
        n = r.shape[0]
        n11, n12, n22, b1, b2 = (np.zeros(n) for _ in range(5))
        for a, w in enumerate(self.weights):   # fixed order: row and batch agree
            ra = np.where(ok[:, a], r[:, a], 0.0)
            ga = np.where(ok[:, a], g[:, a], 0.0)
            ha = np.where(ok[:, a], g2[:, a], 0.0)
            n11 += ga * ga * w
            n12 += ga * ha * w
            n22 += ha * ha * w
            b1 += ra * ga * w
            b2 += ra * ha * w
        (m_lo, m_hi), (s_lo, s_hi) = (self.lo, self.hi), self.second

        def cost(m, s):   # the weighted squared error less Σ w r² (the same per row)
            return m * (m * n11 - 2.0 * b1) + s * (s * n22 - 2.0 * b2) + 2.0 * m * s * n12

        def along_m(s):   # the best m at a fixed s, in the range
            with np.errstate(divide="ignore", invalid="ignore"):
                return np.clip(np.where(n11 > 0, (b1 - n12 * s) / n11, m_lo), m_lo, m_hi)

        def along_s(m):
            with np.errstate(divide="ignore", invalid="ignore"):
                return np.clip(np.where(n22 > 0, (b2 - n12 * m) / n22, s_lo), s_lo, s_hi)

        det = n11 * n22 - n12 * n12
        free = det > 1e-12 * n11 * n22
        with np.errstate(divide="ignore", invalid="ignore"):
            m0 = np.where(free, (n22 * b1 - n12 * b2) / det, m_lo)
            s0 = np.where(free, (n11 * b2 - n12 * b1) / det, s_lo)
        inside = free & (m0 >= m_lo) & (m0 <= m_hi) & (s0 >= s_lo) & (s0 <= s_hi)
        m, s = m0, s0
        best = np.where(inside, cost(m0, s0), np.inf)
        for mc, sc in ((along_m(s_lo), np.full(n, s_lo)), (along_m(s_hi), np.full(n, s_hi)),
                       (np.full(n, m_lo), along_s(m_lo)), (np.full(n, m_hi), along_s(m_hi))):
            c = cost(mc, sc)
            better = c < best
            m, s, best = np.where(better, mc, m), np.where(better, sc, s), np.minimum(c, best)
        empty = ~ok.any(axis=1)
        m[empty] = np.nan
        s[empty] = np.nan
        return m, s

    def errors(self, d0: np.ndarray, d1: np.ndarray, d2: np.ndarray | None = None,
               *more: np.ndarray) -> np.ndarray:
        """e_a = |r_a − m̂·g_a (− ŝ·g2_a)| (n, A) from the signed residuals of the
        polynomials, ``d0`` = y − P_0, ``d1`` = y − P_1 and with a second direction
        ``d2`` = y − P_2 (n, A) (so r = d0, g = d0 − d1, g2 = d0 − d2); with tools one
        y − P_j per polynomial (``more``: those after the third)."""
        return np.abs(self.signed(d0, d1, d2, *more))

    def signed(self, d0: np.ndarray, d1: np.ndarray, d2: np.ndarray | None = None,
               *more: np.ndarray) -> np.ndarray:
        """r_a − m̂·g_a (− ŝ·g2_a) (n, A): :meth:`errors` before the absolute value;
        with tools ``d`` holds y − P_j of every polynomial (:meth:`tool_signed`)."""
        if self.tools is not None:
            return self.tool_signed(d0, d1, *(() if d2 is None else (d2,)), *more)
        g = d0 - d1
        if self.second is None:
            m = self.mass(d0, g)
            return d0 - m[:, None] * g
        if d2 is None:
            raise PwmpError("payload range with a second direction needs P_2's residual")
        g2 = d0 - d2
        m, s = self.latents(d0, g, g2)
        return d0 - m[:, None] * g - s[:, None] * g2

    def tool_signed(self, *d: np.ndarray) -> np.ndarray:
        """r_a − m̂_k·g_a of the tool k each row picks (module docstring): ``d`` the
        y − P_j (n, A) of every polynomial, tool k's pair at 2k and 2k + 1; NaN on a
        row with no axis left."""
        return self._tool_choice(d)[1]

    def tool_of(self, *d: np.ndarray) -> np.ndarray:
        """The tool (0 … K−1) each row picks, from the y − P_j of :meth:`tool_signed`."""
        return self._tool_choice(d)[0]

    def _tool_choice(self, d) -> tuple[np.ndarray, np.ndarray]:
        """(tool per row, its signed residual): the first tool of the least weighted
        squared error over the axes in their domain."""
        if self.tools is None or len(d) != self.n_polynomials:
            raise PwmpError(f"payload range: {len(d)} residuals for "
                            f"{self.n_polynomials} polynomials")
        best = out = tool = None
        for k, (lo, hi) in enumerate(((self.lo, self.hi), *self.tools)):
            r = d[2 * k]
            g = r - d[2 * k + 1]
            e = r - _clipped_mass(r, g, self.weights, lo, hi)[:, None] * g
            cost = np.zeros(r.shape[0])
            for a, wa in enumerate(self.weights):   # fixed order: row and batch agree
                cost += np.where(np.isfinite(e[:, a]), e[:, a] * e[:, a], 0.0) * wa
            if out is None:
                best, out, tool = cost, e, np.zeros(r.shape[0], dtype=np.int64)
            else:
                better = cost < best
                out = np.where(better[:, None], e, out)
                tool = np.where(better, k, tool)
                best = np.where(better, cost, best)
        return tool, out

    def to_dict(self) -> dict:
        return {"lo": float(self.lo), "hi": float(self.hi),
                "weights": [float(w) for w in self.weights],
                **({} if self.second is None
                   else {"second": [float(v) for v in self.second]}),
                **({} if self.tools is None
                   else {"tools": [[float(v) for v in r] for r in self.tools]})}

    @classmethod
    def from_dict(cls, d: dict) -> PayloadRange:
        try:
            second, tools = d.get("second"), d.get("tools")
            return cls(float(d["lo"]), float(d["hi"]),
                       tuple(float(w) for w in d["weights"]),
                       None if second is None else tuple(float(v) for v in second),
                       None if tools is None else tuple(tuple(float(v) for v in r)
                                                        for r in tools))
        except (KeyError, TypeError, ValueError) as exc:
            raise PwmpError(f"payload range: {exc}") from None


def _clipped_mass(r: np.ndarray, g: np.ndarray, weights, lo: float, hi: float
                  ) -> np.ndarray:
    """m̂ = clip(Σ_a w_a r_a g_a / Σ_a w_a g_a², lo, hi) per row over the axes in their
    domain (NaN where none is), axis by axis in a fixed order: one row and a batch give
    the same bits."""
    ok = np.isfinite(r) & np.isfinite(g)
    rg = np.zeros(r.shape[0])
    gg = np.zeros(r.shape[0])
    for a, w in enumerate(weights):
        rg += np.where(ok[:, a], r[:, a] * g[:, a], 0.0) * w
        gg += np.where(ok[:, a], g[:, a] * g[:, a], 0.0) * w
    with np.errstate(divide="ignore", invalid="ignore"):
        m = np.where(gg > 0, rg / gg, lo)
    m = np.clip(m, lo, hi)
    m[~ok.any(axis=1)] = np.nan
    return m
