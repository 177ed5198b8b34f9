"""PolynomialSet: the sparse polynomials {P_k} of one axis and the residual of eq. (5).

Each polynomial stores the indices (into its library's exponent table) and the
coefficients of its active terms only (eq. 18). Evaluation builds the union of active
terms once and multiplies by a small coefficient matrix. A polynomial may carry a
validity domain, an axis-aligned box in normalised x; outside it the polynomial is not
a candidate, and a sample that no polynomial covers is *out of domain* (NaN residual).
"""

from __future__ import annotations

import numpy as np

from pwmp.models.core.errors import PwmpError
from pwmp.models.core.library import FeatureLibrary, evaluate_monomials
from pwmp.models.core.metrics import min_residual


class PolynomialSet:
    """The implicit model of one axis: candidates P_k(x), residual min_k |y − P_k(x)|.

    Parameters
    ----------
    library : fitted :class:`~pwmp.models.core.library.FeatureLibrary` (shared by all axes).
    terms : list of int arrays, active term indices of each polynomial.
    coefs : list of float arrays, the matching coefficients.
    domains : (n_m, n_x, 2) array of [lo, hi] boxes in normalised x, or None (every
        polynomial valid everywhere, as in the paper). An empty set (no polynomial: the
        axis is not monitored) has no domains.
    """

    def __init__(self, library: FeatureLibrary, terms=(), coefs=(), domains=None):
        if len(terms) != len(coefs):
            raise PwmpError("terms and coefs must have one entry per polynomial")
        self.library = library
        self.terms = [np.asarray(t, dtype=np.int64) for t in terms]
        self.coefs = [np.asarray(c, dtype=float) for c in coefs]
        for t, c in zip(self.terms, self.coefs):
            if t.shape != c.shape:
                raise PwmpError("a polynomial has different numbers of terms and coefs")
            if t.size and (t.min() < 0 or t.max() >= library.n_terms):
                raise PwmpError("a polynomial refers to a term outside its library")
        self.domains = None if domains is None else np.asarray(domains, dtype=float)
        if not self.terms and self.domains is not None and self.domains.size == 0:
            self.domains = None  # no polynomial, no domain (stored as [] once: (0,))
        if self.domains is not None and self.domains.shape != (
                len(self.terms), library.n_features_in_, 2):
            raise PwmpError(f"domains of shape {self.domains.shape} do not match "
                            f"{len(self.terms)} polynomials × {library.n_features_in_}")
        self._compile()

    def _compile(self):
        union = (np.unique(np.concatenate(self.terms)) if self.terms
                 else np.empty(0, dtype=np.int64))
        pos = {int(t): i for i, t in enumerate(union)}
        C = np.zeros((union.size, len(self.terms)))
        for k, (t, c) in enumerate(zip(self.terms, self.coefs)):
            for ti, ci in zip(t, c):
                C[pos[int(ti)], k] += ci
        self._union, self._C = union, C
        self._slots = self.library.slots_[union]  # the union's terms, ready to gather

    @property
    def n_models(self) -> int:
        return len(self.terms)

    @property
    def n_coeffs(self) -> int:
        """Total number of non-zero coefficients (Table 1's #coeffs)."""
        return int(sum(int(np.count_nonzero(c)) for c in self.coefs))

    def predict_all(self, Xn: np.ndarray, G: np.ndarray | None = None) -> np.ndarray:
        """Candidate values P_k(x) for every row: (n, n_m).

        ``G`` = ``library.base(Xn)`` when the caller already has it (several axes share
        one library, so their base features are computed once).
        """
        Xn = np.asarray(Xn, dtype=float)
        if self.n_models == 0:
            return np.empty((Xn.shape[0], 0))
        if G is None:
            G = self.library.base(Xn)
        return evaluate_monomials(G, None, self._slots) @ self._C

    def covers(self, Xn: np.ndarray) -> np.ndarray:
        """(n, n_m) bool: polynomial k's validity domain contains row x."""
        Xn = np.asarray(Xn, dtype=float)
        if self.domains is None:
            return np.ones((np.shape(Xn)[0], self.n_models), dtype=bool)
        lo, hi = self.domains[:, :, 0], self.domains[:, :, 1]
        return ((Xn[:, None, :] >= lo[None]) & (Xn[:, None, :] <= hi[None])).all(axis=2)

    def candidate_errors(self, Xn: np.ndarray, y: np.ndarray,
                         G: np.ndarray | None = None) -> np.ndarray:
        """|y − P_k(x)| (n, n_m), NaN where k's domain does not cover x or x is NaN."""
        y = np.asarray(y, dtype=float)
        err = np.abs(y[:, None] - self.predict_all(Xn, G))
        if self.domains is not None:
            err[~self.covers(Xn)] = np.nan
        return err

    def residual(self, Xn: np.ndarray, y: np.ndarray) -> np.ndarray:
        """e = min over covering polynomials of |y − P_k(x)| (eq. 5); NaN if none."""
        return min_candidate(self.candidate_errors(Xn, y))

    def to_dict(self) -> dict:
        return {
            "polynomials": [
                {"exponents": self.library.exponents_[t].tolist(), "coefs": c.tolist()}
                for t, c in zip(self.terms, self.coefs)
            ],
            "domains": None if self.domains is None else self.domains.tolist(),
        }

    @classmethod
    def from_dict(cls, d: dict, library: FeatureLibrary) -> PolynomialSet:
        index = {tuple(int(v) for v in e): i for i, e in enumerate(library.exponents_)}
        terms, coefs = [], []
        for poly in d["polynomials"]:
            try:
                t = [index[tuple(int(v) for v in e)] for e in poly["exponents"]]
            except KeyError:
                raise PwmpError("a polynomial uses a monomial its library lacks")
            terms.append(np.asarray(t, dtype=np.int64))
            coefs.append(np.asarray(poly["coefs"], dtype=float))
        return cls(library, terms, coefs, d.get("domains"))


def min_candidate(err: np.ndarray) -> np.ndarray:
    """Row-wise min ignoring NaN; NaN where a row has no candidate (eq. 5).

    The residual of :func:`pwmp.models.core.metrics.min_residual` (one definition for the fit,
    the evaluation and the detector)."""
    return min_residual(err)[0]
