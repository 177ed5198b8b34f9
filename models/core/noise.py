"""State-dependent noise scale σ(x) of the residual, learned on healthy data.

Where no polynomial fits tightly (the low-speed friction zone, fast reversals) healthy
residuals are large, and a windowed metric of raw e is dominated by them: a fault on
the well-explained samples is drowned. Dividing e by the healthy scale of its
neighbourhood in state space — here bins of the axis' own |q̇| and |q̈| — puts every
state on the same footing before the windowed metric of eq. (1). numpy only.
"""

from __future__ import annotations

import numpy as np

from pwmp.models.core.errors import PwmpError


class NoiseScale:
    """σ_a(x): a quantile of healthy e in bins of (|q̇_a|, |q̈_a|) (normalised units).

    Parameters
    ----------
    n_bins : bins per variable (edges at quantiles of the healthy data).
    q : quantile of e taken as the scale in each bin.
    min_count : bins with fewer healthy samples use the global scale.
    floor : the scale never drops below ``floor`` × the global scale.
    """

    def __init__(self, n_bins: int = 6, q: float = 0.9, min_count: int = 50,
                 floor: float = 0.25):
        self.n_bins = n_bins
        self.q = q
        self.min_count = min_count
        self.floor = floor

    @staticmethod
    def state(Xn: np.ndarray, axis: int, n_axes: int) -> np.ndarray:
        """(n, 2) excitation of a 1-based axis: |q̇_a|, |q̈_a| (normalised)."""
        return np.abs(Xn[:, [n_axes + axis - 1, 2 * n_axes + axis - 1]])

    def fit(self, S: np.ndarray, e: np.ndarray) -> NoiseScale:
        """Learn edges and per-bin scales from healthy states S (n, 2) and residuals e."""
        ok = np.isfinite(e) & np.isfinite(S).all(axis=1)
        S, e = S[ok], e[ok]
        if e.size < self.min_count:
            raise PwmpError(f"{e.size} healthy residuals: too few for a noise scale")
        qs = np.linspace(0, 1, self.n_bins + 1)[1:-1]
        self.edges_ = [np.unique(np.quantile(S[:, j], qs)) for j in range(2)]
        self.global_ = max(float(np.quantile(e, self.q)), 1e-12)
        idx = self._index(S)
        table = np.full((len(self.edges_[0]) + 1, len(self.edges_[1]) + 1), self.global_)
        for (i, j) in {tuple(v) for v in idx}:
            m = (idx[:, 0] == i) & (idx[:, 1] == j)
            if m.sum() >= self.min_count:
                table[i, j] = float(np.quantile(e[m], self.q))
        self.table_ = _frozen(np.maximum(table, self.floor * self.global_))
        self.edges_ = [_frozen(e) for e in self.edges_]
        return self

    def _index(self, S):
        return np.stack([np.searchsorted(self.edges_[j], S[:, j], side="right")
                         for j in range(2)], axis=1)

    def scale(self, S: np.ndarray) -> np.ndarray:
        """σ for each row of S (n,); NaN rows get the global scale."""
        S = np.where(np.isfinite(S), S, 0.0)
        idx = self._index(S)
        return self.table_[idx[:, 0], idx[:, 1]]

    def to_dict(self) -> dict:
        return {"n_bins": self.n_bins, "q": self.q, "min_count": self.min_count,
                "floor": self.floor, "edges": [e.tolist() for e in self.edges_],
                "global": self.global_, "table": self.table_.tolist()}

    @classmethod
    def from_dict(cls, d: dict) -> NoiseScale:
        obj = cls(d["n_bins"], d["q"], d["min_count"], d["floor"])
        obj.edges_ = [_frozen(np.asarray(e, dtype=float)) for e in d["edges"]]
        obj.global_ = float(d["global"])
        obj.table_ = _frozen(np.asarray(d["table"], dtype=float))
        return obj


def _frozen(a: np.ndarray) -> np.ndarray:
    """The learned tables are part of a model record: read-only once learned."""
    a.setflags(write=False)
    return a
