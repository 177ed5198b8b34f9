"""Algorithm 1 over segments: polynomials grown by merging whole stretches of one context.

The model is implicit because a hidden context (payload, tool, set-point) changes the
torque for the same x (section 2). That context is constant over a stretch of time (a
trajectory, a cycle), so the natural unit of Algorithm 1's neighbourhood is such a
*segment*, not an x-space hypercube: a cube mixes contexts and is too small to seed a
polynomial that extrapolates; a time window is one context but the band refits of the
``"grown"`` mode still mix contexts where they are indistinguishable (docs/modelling.md).

:class:`SegmentMergingFitter` (mode ``"merged"``) keeps Algorithm 1's parts — sparse fit
(eq. 16), acceptance of eq. (22) on held-out samples, a precision threshold th — and
replaces the random centre and the growing cube by an agglomeration of segments:

1. every segment gets a sparse polynomial fitted on part of its rows (its *fit rows*)
   and scored, by M_q of eq. (22), on the rest (its *check rows*);
2. the pair of clusters whose *joint* polynomial has the smallest M_q on the check rows
   of both is merged, if that M_q is ≤ th (eq. 22) and ≤ ``merge_ratio`` × the larger
   M_q of the two parts (a merge that mixes two contexts inflates the error of both:
   measured 0.013 → 0.30 on the simulator's prismatic axis, while merges within one
   payload stay within ±15 %);
3. repeat until no admissible merge is left; each cluster that passes eq. (22) becomes
   one polynomial;
4. *shared base*: the largest cluster's polynomial P_0 is the best covered; every other
   cluster k is offered P_0 + Δ_k, with Δ_k a sparse fit of ≤ ``offset_terms`` terms on
   its residual y − P_0(x) (a payload changes a few inertia, gravity and Coriolis
   terms, not the whole dynamics), and keeps whichever of its own polynomial and the
   offset one predicts its trajectories better when each trajectory is held out in turn
   (a single trajectory keeps the offset unless its own check M_q is worse by more
   than ``merge_ratio``); a cluster whose own polynomial failed eq. (22) is kept when
   its offset one passes. Measured on the simulator: the 2 kg payload, 2 of 15 training
   trajectories, held-out M95 0.29 with its own polynomial, 0.043 with the offset one.

Only the ``n_candidates`` partners with the smallest cross-prediction error are fitted
jointly for each cluster (the others are never the minimum in practice), so the cost is
O(S · n_candidates) joint fits for S segments instead of O(S²). Before the segment
fits the library is screened to a few hundred candidate terms for all targets
(:mod:`~pwmp.models.fit.screening`), so each Gram matrix and each OMP step costs
p_s² resp. p_s for those p_s terms, not for the whole library (docs/modelling.md §2c).

Measured on the simulator (15 training trajectories, 3 hidden payloads, th = 0.3): the
clusters are exactly the payload classes on every axis, n_m = 3–4 instead of 5–26, and
the held-out M95 and the sensitivity of ``pwmp evaluate`` come within 1.1–1.4× of the
exact dynamics (docs/modelling.md, section 2).
"""

from __future__ import annotations

import time

import numpy as np

from pwmp.models.fit.algorithm import reference_scale, validate_training
from pwmp.models.core.errors import PwmpError
from pwmp.models.core.library import FeatureLibrary
from pwmp.models.core.polyset import PolynomialSet
from pwmp.models.fit.screening import screen_terms, subsample_rows
from pwmp.models.fit.solvers import GramStats, SparseSolver


def segments_of(groups: np.ndarray | None, n: int, segment_rows: int) -> list[np.ndarray]:
    """Row indices of each segment: a trajectory, cut into pieces of ≤ segment_rows.

    Rows of a trajectory need not be contiguous; they are taken in row order.
    """
    if groups is None:
        groups = np.zeros(n, dtype=np.int64)
    groups = np.asarray(groups)
    if groups.shape != (n,):
        raise PwmpError(f"groups of shape {groups.shape} for {n} samples")
    out = []
    for g in np.unique(groups):
        rows = np.flatnonzero(groups == g)
        n_pieces = max(1, int(np.ceil(rows.size / segment_rows)))
        out.extend(np.array_split(rows, n_pieces))
    return out


class SegmentDesign:
    """What the fits of every axis share: segments, their fit and check rows, the
    library on the check rows and, on the fit rows, Gram statistics (one Gram matrix
    per segment for all targets) or the library itself.

    Built once for all axes (:meth:`build`), so that the library is evaluated and the
    Gram matrices computed once, not once per axis. Rows are split by ``random_state``
    alone: every axis sees the same split.
    """

    def __init__(self, library, Y, segments, fit_idx, chk_idx, Pc, stats, Pf,
                 terms=None):
        self.library, self.Y = library, Y
        #: library indices of the design's columns (all terms when not screened)
        self.terms = np.arange(library.n_terms) if terms is None else terms
        self.segments, self.fit_idx, self.chk_idx = segments, fit_idx, chk_idx
        self.Pc, self.stats, self.Pf = Pc, stats, Pf

    @property
    def uses_gram(self) -> bool:
        return self.stats is not None

    @classmethod
    def build(cls, library: FeatureLibrary, Xn: np.ndarray, Y: np.ndarray,
              groups, *, n_min: int, segment_rows: int, holdout: float, fit_rows: int,
              check_rows: int, gram: bool, gram_bytes: int, random_state: int,
              jobs: int = 1, screen: int = 0, screen_rows: int = 0,
              terms: np.ndarray | None = None) -> SegmentDesign:
        """Cut (Xn, Y) into segments and evaluate what the fits need.

        ``Y`` (n, T): the targets (one per axis). ``gram``: whether the solver can fit
        from Gram statistics; they are used when the segments' matrices fit in
        ``gram_bytes``. ``jobs`` threads evaluate the segments (each with its own rows,
        so the result does not depend on ``jobs``). ``screen`` > 0: the columns are
        the terms :func:`~pwmp.models.fit.screening.screen_terms` keeps with
        ``screen`` terms per target on ``screen_rows`` fit rows drawn evenly over the
        segments (seeded by ``random_state``). ``terms``: the candidate library terms
        (the columns, no screening; None: the whole library or the screened terms).
        The other parameters are those of
        :class:`SegmentMergingFitter`, whose :meth:`~SegmentMergingFitter.build_design`
        passes them.
        """
        Y = np.asarray(Y, dtype=float)
        Y = Y.reshape(-1, 1) if Y.ndim == 1 else Y
        Xn, _ = validate_training(library, Xn, Y[:, 0], n_min)
        if not np.isfinite(Y).all() or Y.shape[0] != Xn.shape[0]:
            raise PwmpError("targets must be finite, one row per feature row")
        rng = np.random.default_rng(random_state)
        segs = [r for r in segments_of(groups, Xn.shape[0], segment_rows)
                if r.size >= n_min]
        if not segs:
            raise PwmpError(f"no segment has N_min = {n_min} rows")
        fit_idx, chk_idx = [], []
        for rows in segs:
            perm = rng.permutation(rows)
            n_chk = max(1, int(round(holdout * rows.size)))
            chk_idx.append(np.sort(perm[:min(n_chk, check_rows)]))
            fit_idx.append(np.sort(perm[n_chk:][:fit_rows]))
        if terms is not None:
            terms = np.asarray(terms, dtype=np.int64)
        elif screen > 0:
            pick, piece = subsample_rows(fit_idx, screen_rows, np.random.default_rng(
                [random_state, 1]))
            terms = screen_terms(library, Xn[pick], Y[pick], screen, groups=piece)
        p = library.n_terms if terms is None else terms.size
        use_gram = gram and len(segs) * p ** 2 * 8 <= gram_bytes

        def one(k):
            Pf = library.evaluate(Xn[fit_idx[k]], terms)
            Pc = library.evaluate(Xn[chk_idx[k]], terms)
            return Pc, (GramStats.of_targets(Pf, Y[fit_idx[k]]) if use_gram else Pf)

        if jobs > 1:
            from concurrent.futures import ThreadPoolExecutor

            with ThreadPoolExecutor(jobs) as ex:
                done = list(ex.map(one, range(len(segs))))
        else:
            done = [one(k) for k in range(len(segs))]
        Pc = [d[0] for d in done]
        return cls(library, Y, segs, fit_idx, chk_idx, Pc,
                   [d[1] for d in done] if use_gram else None,
                   None if use_gram else [d[1] for d in done], terms)


class SegmentMergingFitter:
    """Polynomials of one axis by agglomerating segments of one hidden context.

    Parameters
    ----------
    library : fitted :class:`~pwmp.models.core.library.FeatureLibrary`.
    solver : :class:`~pwmp.models.fit.solvers.SparseSolver` (S of eq. 16).
    th : precision threshold of eq. (22): a cluster is a polynomial only if its M_q on
        held-out rows is ≤ th, and no merge may exceed it.
    q : percentile of the acceptance test (22).
    n_min : segments with fewer rows are not fitted (their rows stay unexplained).
    merge_ratio : a merge is admissible only if its M_q is ≤ merge_ratio × the larger
        M_q of the two clusters it joins.
    n_candidates : partners fitted jointly per cluster (smallest cross-prediction M_q).
    segment_rows : longest segment (rows); longer trajectories are cut.
    holdout : fraction of each segment's rows kept for checking.
    fit_rows, check_rows : rows per segment used for fitting / checking (caps).
    max_fit_rows : rows of one joint fit (subsampled evenly over its segments) when
        the fit runs on rows.
    final_rows : rows of the final refit of each accepted cluster (on rows).
    screen_terms : > 0: before the segment fits, the library is screened to the union
        over targets of ``screen_terms`` OMP terms each, on ``screen_rows`` pooled
        rows (:mod:`~pwmp.models.fit.screening`); every fit then chooses among those
        columns (the polynomials keep indices into the whole library). 0: the whole
        library.
    screen_rows : rows of the screening (drawn evenly over the segments).
    screen_above : screen only a library of more than this many terms. Screening
        pays on arms (2 823 terms for 6 axes: 4.8x less CPU) but saves nothing on a
        4-axis library (933 terms) and cost the built-in SCARA's axis 4 precision
        (held-out M95 0.105 -> 0.145; docs/modelling.md section 2c).
    gram_bytes : when the solver supports it (OMP) and the segments' Gram matrices
        fit in this many bytes, every fit uses the sufficient statistics of *all* the
        fit rows of its segments (:class:`~pwmp.models.fit.solvers.GramStats`), at a cost
        independent of the rows; else fits run on subsampled rows.
    offset_terms : terms of each offset Δ_k of step 4 (0: no shared base).
    fit_tol : OMP tolerance as a fraction of th · median|y| (most fits stop at the
        solver's term cap; the tolerance stops exact data early, Definition 1).
    random_state : seed of every subsample.
    progress : optional callable receiving one dict per merge (Fig. 5 analogue).
    terms : the library terms this target may use (e.g. an axis' own regressor row,
        ``library.axis_terms``); None: every term (screened above ``screen_above``).

    Attributes
    ----------
    polyset_, history_, y_ref_, n_iter_, fit_seconds_, best_rejected_m95_ : as
        :class:`~pwmp.models.fit.algorithm.PiecewisePolynomialFitter`.
    remaining_ : rows no polynomial explains (min_k |e| / median|y| > th), estimated on
        the check rows.
    polys_info_ : per polynomial: its segments, their rows and the M_q it was accepted
        with.
    n_segments_ : segments the data were cut into.
    """

    def __init__(self, library: FeatureLibrary, solver: SparseSolver, *, th: float = 0.3,
                 q: float = 95.0, n_min: int = 100, merge_ratio: float = 1.5,
                 n_candidates: int = 6, segment_rows: int = 7500, holdout: float = 0.3,
                 fit_rows: int = 5000, check_rows: int = 1000,
                 max_fit_rows: int = 8000, final_rows: int = 16000,
                 screen_terms: int = 150, screen_rows: int = 6000,
                 screen_above: int = 1500, gram_bytes: int = 2 ** 30, offset_terms: int = 10,
                 fit_tol: float = 0.05,
                 random_state: int = 0, progress=None, terms=None):
        self.library = library
        self.solver = solver
        self.th = th
        self.q = q
        self.n_min = n_min
        self.terms = terms
        self.merge_ratio = merge_ratio
        self.n_candidates = n_candidates
        self.segment_rows = segment_rows
        self.holdout = holdout
        self.fit_rows = fit_rows
        self.check_rows = check_rows
        self.max_fit_rows = max_fit_rows
        self.final_rows = final_rows
        self.screen_terms = screen_terms
        self.screen_rows = screen_rows
        self.screen_above = screen_above
        self.gram_bytes = gram_bytes
        self.offset_terms = offset_terms
        self.fit_tol = fit_tol
        self.random_state = random_state
        self.progress = progress

    # -- pieces -------------------------------------------------------------------
    def _mq(self, coef_terms, segs):
        """M_q of eq. (22) of one polynomial over the check rows of ``segs``."""
        terms, coefs = coef_terms
        e = np.concatenate([np.abs(self._yc[s] - self._Pc[s][:, terms] @ coefs)
                            for s in segs])
        return float(np.percentile(e, self.q)) / self._y_ref

    def _fit(self, segs, rng, n_rows=None, stats=None, base=None, max_terms=None):
        """Joint sparse fit on the fit rows of ``segs`` (evenly subsampled on rows), or
        from their combined ``stats`` (Gram path). With ``base`` (a full coefficient
        vector) the fit is an offset on y − Φ·base and the result is base + offset."""
        if stats is not None:
            if base is not None:
                stats = stats.residual(base)
            cap = max(2, stats.n // 10) if max_terms is None else max_terms
            coef = self.solver.solve_gram(stats, self._tol, cap)
        else:
            n_rows = self.max_fit_rows if n_rows is None else n_rows
            per = max(1, n_rows // len(segs))
            Phi, y = [], []
            for s in segs:
                k = self._yf[s].size
                pick = (slice(None) if k <= per else
                        np.sort(rng.choice(k, per, replace=False)))
                Phi.append(self._Pf[s][pick])
                y.append(self._yf[s][pick])
            Phi, y = np.vstack(Phi), np.concatenate(y)
            if base is not None:
                y = y - Phi @ base
            cap = max(2, Phi.shape[0] // 10) if max_terms is None else max_terms
            coef = self.solver.solve(Phi, y, tol=self._tol, max_terms=cap)
        if base is not None:
            coef = coef + base
        terms = np.flatnonzero(coef)
        return terms, coef[terms]

    def _held_out_mq(self, segs, rng, stats_of, base=None):
        """M_q of eq. (22) over the check rows of each segment of ``segs`` when the
        polynomial is fitted on the others (leave one trajectory out)."""
        errs = []
        for s in segs:
            rest = [r for r in segs if r != s]
            st = stats_of(rest)
            p = self._fit(rest, rng, stats=st, base=base,
                          max_terms=None if base is None else self.offset_terms)
            terms, coefs = p
            errs.append(np.abs(self._yc[s] - self._Pc[s][:, terms] @ coefs))
        return float(np.percentile(np.concatenate(errs), self.q)) / self._y_ref

    def _shared_base(self, accepted, rejected, rng, stats_of):
        """Step 4: offer every cluster but the largest the offset P_0 + Δ_k; a cluster
        whose own polynomial failed eq. (22) is kept if its offset one passes.

        Returns the polynomials (segments, (terms, coefs), M_q, "own" | "offset") and
        the M_q of the clusters still rejected.
        """
        if self.offset_terms <= 0 or not accepted:
            return [c + ("own",) for c in accepted], [m for _, _, m in rejected]
        _, p0, _ = accepted[0]
        base = np.zeros(self._n_cols)
        base[p0[0]] = p0[1]
        out, still = [accepted[0] + ("own",)], []
        for segs, p, m in accepted[1:] + rejected:
            off = self._fit(list(segs), rng, stats=stats_of(segs), base=base,
                            max_terms=self.offset_terms)
            m_off = self._mq(off, segs)
            if m > self.th:
                use = m_off <= self.th
            elif len(segs) >= 2:
                use = (self._held_out_mq(segs, rng, stats_of, base)
                       < self._held_out_mq(segs, rng, stats_of))
            else:
                use = m_off <= self.merge_ratio * m
            use = use and m_off <= self.th
            if use:
                out.append((segs, off, m_off, "offset"))
            elif m <= self.th:
                out.append((segs, p, m, "own"))
            else:
                still.append(min(m, m_off))
        return out, still

    # -- fit ----------------------------------------------------------------------
    def fit(self, Xn: np.ndarray, y: np.ndarray,
            groups: np.ndarray | None = None) -> SegmentMergingFitter:
        """Fit on normalised features ``Xn`` (n, n_x), target ``y``, trajectory ids."""
        design = self.build_design(Xn, np.asarray(y, dtype=float).ravel(), groups)
        return self.fit_design(design, 0)

    def build_design(self, Xn: np.ndarray, Y: np.ndarray, groups=None, *,
                     random_state: int | None = None, jobs: int = 1) -> SegmentDesign:
        """The :class:`SegmentDesign` of this fitter's parameters for targets ``Y``
        (n, T); one design serves the :meth:`fit_design` of every target.
        ``random_state`` (default: the fitter's) splits the rows."""
        return SegmentDesign.build(
            self.library, Xn, Y, groups, n_min=self.n_min,
            segment_rows=self.segment_rows, holdout=self.holdout,
            fit_rows=self.fit_rows, check_rows=self.check_rows,
            gram=self.solver.supports_gram, gram_bytes=self.gram_bytes,
            random_state=self.random_state if random_state is None else random_state,
            jobs=jobs, screen=(self.screen_terms
                               if self.library.n_terms > self.screen_above else 0),
            screen_rows=self.screen_rows, terms=self.terms)

    def fit_design(self, design: SegmentDesign, target: int = 0) -> SegmentMergingFitter:
        """Fit target column ``target`` of a :class:`SegmentDesign` (shared by axes)."""
        if design.library is not self.library:
            raise PwmpError("the design was built with another library")
        if not self.th > 0 or not self.merge_ratio >= 1 or self.n_candidates < 1:
            raise PwmpError("need th > 0, merge_ratio >= 1, n_candidates >= 1")
        t0 = time.perf_counter()
        rng = np.random.default_rng(self.random_state)
        y = design.Y[:, target]
        n = y.size
        self._y_ref = y_ref = reference_scale(y)
        self._tol = self.fit_tol * self.th * y_ref
        segs_rows = design.segments
        lib = self.library
        S = len(segs_rows)
        use_gram = design.uses_gram
        self._stats = [st[target] for st in design.stats] if use_gram else None
        self._Pf = design.Pf
        self._yf = None if use_gram else [y[r] for r in design.fit_idx]
        self._Pc = design.Pc
        self._n_cols = design.terms.size
        self._yc = [y[r] for r in design.chk_idx]
        # clusters: id -> (segments, (terms, coefs), M_q)
        clusters = {}
        cstats = {}  # Gram path: the combined statistics of each cluster
        for s in range(S):
            if use_gram:
                cstats[s] = self._stats[s]
            p = self._fit([s], rng, stats=cstats.get(s))
            clusters[s] = ((s,), p, self._mq(p, (s,)))

        def joint_stats(a, b):
            return GramStats.combine([cstats[a], cstats[b]]) if use_gram else None
        pair_fits: dict[tuple[int, int], tuple] = {}

        def proxy(a, b):  # cross-prediction: a's polynomial on b's rows and back
            (sa, pa, _), (sb, pb, _) = clusters[a], clusters[b]
            return max(self._mq(pa, sb), self._mq(pb, sa))

        def add_candidates(a):
            others = [k for k in clusters if k != a]
            scores = np.array([proxy(a, k) for k in others])
            for j in np.argsort(scores, kind="stable")[:self.n_candidates]:
                key = (min(a, others[j]), max(a, others[j]))
                if key not in pair_fits:
                    segs = clusters[key[0]][0] + clusters[key[1]][0]
                    p = self._fit(segs, rng, stats=joint_stats(*key))
                    pair_fits[key] = (p, self._mq(p, segs))

        for a in list(clusters):
            add_candidates(a)
        history = []
        next_id = S
        n_iter = 0

        def record(merged):
            acc = [c for c in clusters.values() if c[2] <= self.th]
            covered = sum(segs_rows[s].size for c in acc for s in c[0])
            rec = {"iteration": n_iter, "accepted": merged, "n_models": len(acc),
                   "remaining_pct": 100.0 * (n - covered) / n,
                   "n_coeffs": int(sum(c[1][0].size for c in acc))}
            history.append(rec)
            if self.progress is not None:
                self.progress(rec)

        record(False)
        while len(clusters) > 1:
            best = None
            for key, (p, m) in pair_fits.items():
                if m <= self.th and m <= self.merge_ratio * max(clusters[key[0]][2],
                                                                clusters[key[1]][2]):
                    if best is None or m < best[1][1]:
                        best = (key, (p, m))
            if best is None:
                break
            (a, b), (p, m) = best
            segs = clusters[a][0] + clusters[b][0]
            if use_gram:
                cstats[next_id] = joint_stats(a, b)
                del cstats[a], cstats[b]
            del clusters[a], clusters[b]
            pair_fits = {k: v for k, v in pair_fits.items() if a not in k and b not in k}
            clusters[next_id] = (segs, p, m)
            add_candidates(next_id)
            next_id += 1
            n_iter += 1
            record(True)
        accepted, failed = [], []
        for segs, p, m in sorted(clusters.values(), key=lambda c: -len(c[0])):
            if m > self.th:
                failed.append((segs, p, m))
                continue
            if not use_gram:  # on rows: refit on more of them
                refit = self._fit(list(segs), rng, self.final_rows)
                m_refit = self._mq(refit, segs)
                if m_refit <= m:  # the bigger refit must not be worse on check rows
                    p, m = refit, m_refit
            accepted.append((segs, p, m))

        def stats_of(segs):
            return (GramStats.combine(self._stats[s] for s in segs) if use_gram
                    else None)

        terms, coefs, info = [], [], []
        polys, rejected = self._shared_base(accepted, failed, rng, stats_of)
        for segs, (t, c), m, kind in polys:
            terms.append(design.terms[t])
            coefs.append(c)
            info.append({"segments": len(segs),
                         "rows": int(sum(segs_rows[s].size for s in segs)),
                         "m_q": m, "fit": kind})
        self.polyset_ = PolynomialSet(lib, terms, coefs)
        self.polys_info_ = info
        self.history_ = history
        self.y_ref_ = y_ref
        self.n_iter_ = n_iter
        self.n_segments_ = S
        self.best_rejected_m95_ = min(rejected) if rejected else float("inf")
        if terms:  # estimated on the check rows (already evaluated), scaled to n
            e = np.concatenate([np.min([np.abs(yc - Pc[:, t] @ c)
                                        for (_, (t, c), _, _) in polys], axis=0)
                                for yc, Pc in zip(self._yc, self._Pc)])
            self.remaining_ = int(round(n * np.mean(e / y_ref > self.th)))
        else:
            self.remaining_ = n
        del self._Pf, self._Pc, self._yf, self._yc, self._stats
        self.uses_gram_ = use_gram
        self.fit_seconds_ = time.perf_counter() - t0
        return self
