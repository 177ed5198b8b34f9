"""The fitted model of a robot: features, normalisation, one PolynomialSet per axis.

:class:`PwmpModel` is plain data plus the residual computation shared by every
consumer (``pwmp evaluate``, ``pwmp detect``, the streaming agent). It needs numpy only.
"""

from __future__ import annotations

from bisect import bisect_right
from dataclasses import dataclass, field
from math import isfinite

import numpy as np

from pwmp.models.core.domain import term_features
from pwmp.models.core.errors import PwmpError
from pwmp.models.core.features import FeatureSpec, Normalizer
from pwmp.models.core.library import FeatureLibrary
from pwmp.models.core.noise import NoiseScale
from pwmp.models.core.load_friction import LoadFriction
from pwmp.models.core.warmup import WarmupState, WarmupTracker
from pwmp.models.core.payload import PayloadRange
from pwmp.models.core.polyset import PolynomialSet, min_candidate
from pwmp.models.core.recording import trajectory_slices
from pwmp.models.core.records import AxisCalibration, FitInfo


@dataclass
class AxisModel:
    """One axis: its polynomial set, torque scale and its records.

    ``y_scale`` is the 99th percentile of |τ| on training data: residuals are in units of
    this normalised torque. ``y_ref`` is median |τ/y_scale| on training data, the scale
    of eqs. (6) and (22). The records (:mod:`pwmp.models.core.records`) are immutable:
    a new calibration replaces the old one. ``calibration`` holds the windowed metric
    and η (eq. 2); ``noise`` the healthy noise scale σ_a(x) the detection residual is
    divided by (:mod:`pwmp.models.core.noise`), None when the axis has none.
    ``domain_features`` are the feature columns whose training range bounds this axis'
    domain (:func:`axis_domain_features`); None (files written before them) means every
    feature its polynomials' terms use.
    """

    axis: int
    polyset: PolynomialSet
    y_scale: float
    y_ref: float
    fit: FitInfo = field(default_factory=FitInfo)
    calibration: AxisCalibration = field(default_factory=AxisCalibration)
    noise: NoiseScale | None = None
    domain_features: tuple[int, ...] | None = None

    @property
    def n_models(self) -> int:
        return self.polyset.n_models

    @property
    def n_coeffs(self) -> int:
        return self.polyset.n_coeffs


#: rows per call of the error methods on a long recording: the library's columns of a
#: chunk are what the evaluation holds in memory (300 k rows of the built-in SCARA's
#: degree-3 model: 1.97 GB above the start at once, 0.01 GB in 0.31 of the time in
#: chunks of this size; ur5-1 with its URDF 0.99 -> 0.006 GB, 0.62 of the time:
#: ``benchmarks/error_chunks_benchmark.py``, docs/benchmarks.md); the warm-up estimate
#: carries over the chunks row by row
ERROR_CHUNK_ROWS = 8192


def _in_chunks(fn, X: np.ndarray, tau: np.ndarray, warm):
    """``fn(X, τ, warm)`` over consecutive chunks of :data:`ERROR_CHUNK_ROWS` rows, the
    results joined row-wise (one array per axis, or one array)."""
    n, step = X.shape[0], ERROR_CHUNK_ROWS
    if n <= step:
        return fn(X, tau, warm)
    parts = [fn(X[i:i + step], tau[i:i + step], warm) for i in range(0, n, step)]
    if isinstance(parts[0], list):
        return [np.concatenate([p[k] for p in parts]) for k in range(len(parts[0]))]
    return np.concatenate(parts)


@dataclass
class PwmpModel:
    """A fitted piece-wise polynomial residual generator for every axis of a robot.

    ``x_lo``/``x_hi`` bound the normalised features seen in training (with a margin).
    Axis a's sample is *out of its training domain* when one of the axis' domain
    features (:meth:`axis_domain_mask`) is outside them, or when a feature its terms
    use is not finite: the other features do not enter its polynomials, or barely.

    ``payload``: a continuous payload range (:mod:`pwmp.models.core.payload`); every
    axis then holds the polynomials P_a0, P_a1 (and P_a2 with a second direction) and
    has one candidate error, with the payload mass estimated per row from all axes. None: eq. (5), the min over each
    axis' polynomials.

    ``load_friction``: every polynomial of axis a is offset by the load-dependent
    friction μ_a·|P_a0(x)|·tanh(q̇_a/ε) (:mod:`pwmp.models.core.load_friction`).

    ``warmup``: the drives' warm-up, tracked online (:mod:`pwmp.models.core.warmup`):
    whoever streams rows keeps a :class:`~pwmp.models.core.warmup.WarmupState` and
    passes it to the errors (``warmup=``), which then track the estimate over the rows
    in order and correct each row with it; without a state they are the untracked
    functions of their rows.
    """

    features: FeatureSpec
    normalizer: Normalizer
    library: FeatureLibrary
    axes: list[AxisModel]
    x_lo: np.ndarray
    x_hi: np.ndarray
    metadata: dict = field(default_factory=dict)
    model_id: str = ""
    payload: PayloadRange | None = None
    load_friction: LoadFriction | None = None
    warmup: WarmupTracker | None = None

    def __post_init__(self):
        if self.payload is not None:
            check_payload_axes(self.payload, self.axes)
        if self.load_friction is not None and self.payload is None:
            raise PwmpError("load friction needs a payload range (its P_0 is the load)")
        if self.load_friction is not None and len(self.load_friction.mu) != self.n_axes:
            raise PwmpError(f"load friction holds {len(self.load_friction.mu)} joints, "
                            f"the model {self.n_axes}")
        if self.warmup is not None and self.payload is None:
            raise PwmpError("warm-up tracking needs a payload range (its signed residual)")
        if self.warmup is not None and len(self.warmup.terms) != len(self.axes):
            raise PwmpError(f"warm-up holds {len(self.warmup.terms)} axes, the model "
                            f"{len(self.axes)}")

    @property
    def n_axes(self) -> int:
        return self.features.n_axes

    @property
    def joint_names(self) -> tuple[str, ...] | None:
        """Joint names in axis order, when the training data named them (a ROS 2
        recording, ``--joints``); stored in the metadata, outside the model id."""
        names = self.metadata.get("joint_names")
        return None if names is None else tuple(names)

    def axis(self, number: int) -> AxisModel:
        for a in self.axes:
            if a.axis == number:
                return a
        raise PwmpError(f"model has no axis {number} (axes: "
                        f"{[a.axis for a in self.axes]})")

    def normalise(self, X: np.ndarray) -> np.ndarray:
        return self.normalizer.transform(X)

    def in_training_domain(self, Xn: np.ndarray) -> np.ndarray:
        """(n,) bool: every normalised feature inside the range seen in training."""
        with np.errstate(invalid="ignore"):
            return ((Xn >= self.x_lo) & (Xn <= self.x_hi)).all(axis=1)

    def axis_term_mask(self, axis_model: AxisModel) -> np.ndarray:
        """(n_x,) bool: the features the terms of this axis' polynomials use."""
        return term_features(self.library, axis_model.polyset)

    def axis_domain_mask(self, axis_model: AxisModel) -> np.ndarray:
        """(n_x,) bool: the features whose training range bounds this axis' domain
        (``domain_features``, else every feature its terms use)."""
        if axis_model.domain_features is None:
            return self.axis_term_mask(axis_model)
        mask = np.zeros(self.features.n_features, dtype=bool)
        mask[list(axis_model.domain_features)] = True
        return mask

    def in_axis_domain(self, Xn: np.ndarray, axis_model: AxisModel) -> np.ndarray:
        """(n,) bool: rows in the training domain of one axis (the model docstring)."""
        Xn = np.asarray(Xn, dtype=float)
        dom, uses = self.axis_domain_mask(axis_model), self.axis_term_mask(axis_model)
        with np.errstate(invalid="ignore"):
            inside = (Xn[:, dom] >= self.x_lo[dom]) & (Xn[:, dom] <= self.x_hi[dom])
        return inside.all(axis=1) & np.isfinite(Xn[:, uses]).all(axis=1)

    def candidate_errors(self, X: np.ndarray, tau: np.ndarray,
                         warmup: WarmupState | None = None) -> list[np.ndarray]:
        """Per axis, |τ_a/y_scale − P_k(x)| (n, n_m) in normalised torque units.

        NaN where a polynomial's validity domain does not cover x, and for every
        candidate of a row outside the training domain or with NaN features. With a
        warm-up and its estimate ``warmup`` (consecutive rows; updated in place), every
        row's τ_a is first corrected by clip(ŝ)·g_a(x) (:mod:`pwmp.models.core.warmup`).
        """
        X, tau = self._check_inputs(X, tau)
        warm = warmup if self.warmup is not None else None
        plan = self._plan()
        if plan is None:
            return _in_chunks(lambda x, t, w: self._candidate_errors_generic(x, t, warm=w),
                              X, tau, warm)
        return _in_chunks(lambda x, t, w: plan.split(plan.errors(self, x, t, warm=w)[0]),
                          X, tau, warm)

    def detection_errors(self, X: np.ndarray, tau: np.ndarray,
                         warmup: WarmupState | None = None) -> list[np.ndarray]:
        """What the detector sees: candidate errors (``warmup`` as there) divided by
        each axis' healthy noise scale σ_a(x) (:mod:`pwmp.models.core.noise`) when the
        model has one, else unchanged."""
        X, tau = self._check_inputs(X, tau)
        warm = warmup if self.warmup is not None else None
        plan = self._plan()
        if plan is None:
            return _in_chunks(lambda x, t, w: self._detection_errors_generic(x, t, warm=w),
                              X, tau, warm)

        def scaled(x, t, w):
            err, Xn = plan.errors(self, x, t, warm=w)
            return plan.split(err / plan.sigma(Xn) if plan.noise else err)
        return _in_chunks(scaled, X, tau, warm)

    def signed_residuals(self, X: np.ndarray, tau: np.ndarray,
                         warmup: WarmupState | None = None) -> np.ndarray:
        """r_a (n, A) of a payload-range model: its candidate error before the absolute
        value (:meth:`PayloadRange.signed`; ``warmup`` as in :meth:`candidate_errors`),
        NaN out of the axis' domain."""
        X, tau = self._check_inputs(X, tau)
        if self.payload is None:
            raise PwmpError("signed residuals need a payload range (one candidate per "
                            "axis)")
        warm = warmup if self.warmup is not None else None
        plan = self._plan()
        if plan is None:
            return _in_chunks(lambda x, t, w: np.column_stack(
                self._candidate_errors_generic(x, t, signed=True, warm=w)), X, tau, warm)
        return _in_chunks(lambda x, t, w: plan.errors(self, x, t, signed=True, warm=w)[0],
                          X, tau, warm)

    def steady(self, errors, X: np.ndarray, tau: np.ndarray, traj: np.ndarray):
        """``errors(X, τ, warmup=...)`` (one of this model's error methods) of healthy
        rows, every trajectory (ids ``traj``) in the warm-up estimate's steady state:
        the trajectory is run once from a new estimate, then again from where it ended,
        and the second pass is returned (the agent after a long run in the same
        conditions). Without a warm-up, ``errors(X, τ)``."""
        if self.warmup is None:
            return errors(X, tau)
        parts = []
        for sl in trajectory_slices(traj):
            state = self.warmup.state(self.features.dt)
            errors(X[sl], tau[sl], warmup=state)
            parts.append(errors(X[sl], tau[sl], warmup=state))
        if not parts:
            return errors(X, tau)
        if isinstance(parts[0], list):   # one (n, ·) array per axis
            return [np.concatenate([p[k] for p in parts]) for k in range(len(parts[0]))]
        return np.concatenate(parts)

    def _check_inputs(self, X, tau) -> tuple[np.ndarray, np.ndarray]:
        X = np.asarray(X, dtype=float)
        tau = np.asarray(tau, dtype=float)
        if X.ndim != 2 or X.shape[1] != self.features.n_features:
            raise PwmpError(f"features of shape {X.shape}, model expects "
                            f"(n, {self.features.n_features})")
        if tau.ndim != 2 or tau.shape[1] != self.n_axes or tau.shape[0] != X.shape[0]:
            raise PwmpError(f"torques of shape {tau.shape}, model expects "
                            f"({X.shape[0]}, {self.n_axes})")
        return X, tau

    def _plan(self) -> _ResidualPlan | None:
        """The per-model constants of the residual computation, rebuilt whenever the
        library, normaliser, domain bounds or an axis' polynomials, scale or noise
        table is replaced; None when the parts are not the package's own classes."""
        cached = self.__dict__.get("_plan_cache")
        if cached is not None and cached.built_for(self):
            return cached if cached.usable else None
        plan = _ResidualPlan(self)
        self.__dict__["_plan_cache"] = plan
        return plan if plan.usable else None

    def _candidate_errors_generic(self, X, tau, signed=False,
                                  warm=None) -> list[np.ndarray]:
        """The definition, axis by axis (for duck-typed parts without a plan);
        ``signed``: a payload range's residual before its absolute value; ``warm``: the
        warm-up estimate (:func:`warmup_shift`)."""
        Xn = self.normalise(X)
        Xs = np.where(np.isfinite(Xn), Xn, 0.0)
        with np.errstate(over="ignore", invalid="ignore"):
            G = self.library.base(Xs)  # shared by every axis
        out = []
        for a in self.axes:
            with np.errstate(over="ignore", invalid="ignore"):
                if self.payload is None:
                    err = a.polyset.candidate_errors(Xs, tau[:, a.axis - 1] / a.y_scale,
                                                     G)
                else:   # signed: y − P_0, y − P_1 (, y − P_2) (PayloadRange.errors)
                    P = a.polyset.predict_all(Xs, G)
                    if self.load_friction is not None:
                        P = P + self.load_friction.term(P[:, 0], X, a.axis)[:, None]
                    err = (tau[:, a.axis - 1] / a.y_scale)[:, None] - P
            err[~self.in_axis_domain(Xn, a)] = np.nan
            out.append(err)
        if warm is not None:
            warmup_shift(self, out, self.warmup.gains(self.library, Xs), warm)
        if self.payload is not None:
            rule = self.payload.signed if signed else self.payload.errors
            e = rule(*(np.column_stack([d[:, j] for d in out])
                       for j in range(self.payload.n_polynomials)))
            out = [e[:, k:k + 1] for k in range(len(out))]
        return out

    def _detection_errors_generic(self, X, tau, warm=None) -> list[np.ndarray]:
        return self.noise_scaled(X, self._candidate_errors_generic(X, tau, warm=warm))

    def noise_scaled(self, X: np.ndarray, cands: list[np.ndarray]) -> list[np.ndarray]:
        """Candidate errors ``cands`` (one (n, ·) per axis, rows of ``X``) divided by
        each axis' noise scale σ_a(x) where it has one, as the detector sees them."""
        if all(a.noise is None for a in self.axes):
            return cands
        Xn = self.normalise(np.asarray(X, dtype=float))
        out = []
        for a, c in zip(self.axes, cands):
            if a.noise is not None:
                sigma = a.noise.scale(NoiseScale.state(Xn, a.axis, self.n_axes))
                c = c / sigma[:, None]
            out.append(c)
        return out

    def residuals(self, X: np.ndarray, tau: np.ndarray) -> np.ndarray:
        """e of eq. (5) for every modelled axis: (n, n_model_axes), NaN out of domain."""
        cands = self.candidate_errors(X, tau)
        return np.stack([min_candidate(c) for c in cands], axis=1)


def warmup_shift(model: PwmpModel, blocks: list[np.ndarray], g: np.ndarray,
                 state: WarmupState) -> None:
    """The warm-up correction of :mod:`pwmp.models.core.warmup`, in place: ``blocks``
    the signed y − P_j of every axis (n, 1 + directions; NaN out of domain), ``g`` the
    gains (n, A). ŝ is tracked on the payload range's signed residual of the rows, and
    clip(ŝ)·g_a is taken from every column of axis a (y − P_j − ŝ·g_a)."""
    k = model.payload.n_polynomials
    r = model.payload.signed(*(np.column_stack([b[:, j] for b in blocks])
                               for j in range(k)))
    s = model.warmup.held(state.track(g, r, model.warmup.weights))
    for a, b in enumerate(blocks):
        b -= (s * g[:, a])[:, None]


def check_payload_axes(payload: PayloadRange, axes) -> None:
    """A payload range needs one weight per axis and the polynomials P_0, P_1 (and P_2
    with a second direction, or a pair per tool) on every axis (:mod:`pwmp.models.core.payload`); a
    one-line error otherwise."""
    if len(payload.weights) != len(axes):
        raise PwmpError(f"payload range has {len(payload.weights)} weights for "
                        f"{len(axes)} axes")
    k = payload.n_polynomials
    bad = next((a for a in axes if a.n_models != k), None)
    if bad is not None:
        names = ", ".join(f"P_{j}" for j in range(k))
        raise PwmpError(f"payload range: axis {bad.axis} holds {bad.n_models} "
                        f"polynomials, not the {k} {names}")


class _ResidualPlan:
    """Constants of :meth:`PwmpModel.candidate_errors` / ``detection_errors``, built
    once per model state instead of on every call (the streaming agent calls them for
    every sample).

    Every value is the very floating-point operation of the axis-by-axis definition
    (:meth:`PwmpModel._candidate_errors_generic`): the monomials of all axes' term
    unions are evaluated once and each axis gathers its own columns (a product of the
    same factors in the same order), the per-axis matrix products are unchanged, and
    ``|τ_a/y_scale_a − P|``, the domain masks and the division by σ_a are elementwise.
    So results are bit-identical to the definition, whatever the number of rows.
    """

    def __init__(self, model: PwmpModel):
        lib, axes = model.library, model.axes
        norm = model.normalizer
        # what the plan was built from (checked by identity on every call)
        self.parts = (lib, norm, getattr(norm, "scale_", None), model.x_lo, model.x_hi,
                      axes, model.payload, model.load_friction, model.warmup)
        self.axis_parts = [(a, a.axis, a.polyset, getattr(a.polyset, "_C", None),
                            a.y_scale, a.noise, a.domain_features) for a in axes]
        self.usable = (
            isinstance(lib, FeatureLibrary) and hasattr(lib, "slots_")
            and isinstance(model.normalizer, Normalizer)
            and all(isinstance(a.polyset, PolynomialSet) and a.polyset.library is lib
                    for a in axes))
        if not self.usable:
            return
        self.scale = model.normalizer.scale_
        self.lo, self.hi = model.x_lo, model.x_hi
        self.bounds_finite = bool(np.all(np.isfinite(self.lo))
                                  and np.all(np.isfinite(self.hi)))
        unions = [a.polyset._union for a in axes]
        allu = (np.unique(np.concatenate(unions)) if unions
                else np.empty(0, dtype=np.int64))
        slots = lib.slots_[allu]
        self.n_terms = allu.size
        self.slot_cols = [np.ascontiguousarray(slots[:, j]) for j in range(slots.shape[1])]
        self.n_models = [a.polyset.n_models for a in axes]
        self.gather = [np.searchsorted(allu, u) for u in unions]
        self.coefs = [a.polyset._C for a in axes]
        self.bounds = np.concatenate([[0], np.cumsum(self.n_models)]).astype(int).tolist()
        self.total = self.bounds[-1]
        self.col_tau = np.repeat([a.axis - 1 for a in axes],
                                 self.n_models).astype(np.intp)
        self.col_scale = np.repeat(np.array([a.y_scale for a in axes], dtype=float),
                                   self.n_models)
        # per axis: the features bounding its domain and those its terms use
        self.masks = [(model.axis_domain_mask(a), model.axis_term_mask(a)) for a in axes]
        self.domain_axes = [(k, a.polyset) for k, a in enumerate(axes)
                            if a.polyset.domains is not None and self.n_models[k]]
        self.base_ones = lib.base_ones
        # noise scale: per axis (k, columns of |q̇_a|, |q̈_a| in x, NoiseScale, the
        # same edges and table as Python lists for the one-row path)
        n = model.n_axes
        self.noise = []
        for k, a in enumerate(axes):
            if a.noise is not None:
                ns = a.noise
                self.noise.append((k, n + a.axis - 1, 2 * n + a.axis - 1, ns,
                                   ns.edges_[0].tolist(), ns.edges_[1].tolist(),
                                   ns.table_.tolist()))
        self.noise_cols = np.array([c for _, c1, c2, *_ in self.noise for c in (c1, c2)],
                                   dtype=np.intp)
        self.n_axes_model = len(axes)
        self.payload = model.payload
        self.load_friction = model.load_friction
        self.axis_numbers = [a.axis for a in axes]
        # the columns given out per axis: n_m (eq. 5's candidates) or one (payload range)
        out = [1] * len(axes) if self.payload is not None else self.n_models
        self.repeat = np.array(out, dtype=np.intp)
        self.out_bounds = np.concatenate([[0], np.cumsum(out)]).astype(int).tolist()

    def built_for(self, model: PwmpModel) -> bool:
        """Is ``model`` still made of the parts this plan was built from?"""
        lib, norm, scale, lo, hi, axes, payload, load, warm = self.parts
        if model.library is not lib or model.normalizer is not norm \
                or getattr(norm, "scale_", None) is not scale or model.x_lo is not lo \
                or model.x_hi is not hi or model.axes is not axes \
                or model.payload is not payload or model.load_friction is not load \
                or model.warmup is not warm \
                or len(axes) != len(self.axis_parts):
            return False
        for a, (a0, axis, ps, C, y_scale, noise, dom) in zip(axes, self.axis_parts):
            if a is not a0 or a.axis != axis or a.polyset is not ps \
                    or getattr(ps, "_C", None) is not C or a.y_scale != y_scale \
                    or a.noise is not noise or a.domain_features != dom:
                return False
        return True

    def errors(self, model: PwmpModel, X: np.ndarray, tau: np.ndarray,
               signed: bool = False, warm=None) -> tuple[np.ndarray, np.ndarray]:
        """(n, Σ n_m) candidate errors of every axis side by side (``signed``: a
        payload range's before the absolute value; ``warm``: the warm-up estimate,
        :func:`warmup_shift`), and the normalised features."""
        Xn = X / self.scale                          # Normalizer.transform
        inside = (Xn >= self.lo) & (Xn <= self.hi)   # (n, n_x)
        # with finite bounds a NaN or infinite feature is outside them anyway
        all_ok = bool(inside.all()) and (self.bounds_finite
                                         or bool(np.isfinite(Xn).all()))
        if all_ok:
            Xs = finite = Xn
        else:   # in_axis_domain per axis; a non-finite feature is evaluated as 0
            finite = np.isfinite(Xn)
            Xs = Xn if finite.all() else np.where(finite, Xn, 0.0)
        n = X.shape[0]
        if all_ok:
            P, G1 = self._predict(Xs, n)
        else:   # an excluded feature far out of range may overflow a term
            with np.errstate(over="ignore", invalid="ignore"):
                P, G1 = self._predict(Xs, n)
        if self.load_friction is not None:   # every polynomial of an axis, its P_0's term
            for k, ax in enumerate(self.axis_numbers):
                b0, b1 = self.bounds[k], self.bounds[k + 1]
                P[:, b0:b1] += self.load_friction.term(P[:, b0], X, ax)[:, None]
        err = tau[:, self.col_tau] / self.col_scale - P
        if self.payload is None:
            err = np.abs(err)
        for k, ps in self.domain_axes:
            block = err[:, self.bounds[k]:self.bounds[k + 1]]
            block[~ps.covers(Xs)] = np.nan
        if not all_ok:
            for k, (dom, uses) in enumerate(self.masks):
                ok = inside[:, dom].all(axis=1) & finite[:, uses].all(axis=1)
                err[~ok, self.bounds[k]:self.bounds[k + 1]] = np.nan
        if warm is not None:   # the payload range's blocks: one column per P_j
            b = self.bounds
            warmup_shift(model, [err[:, b[k]:b[k + 1]] for k in range(len(b) - 1)],
                         model.warmup.gains(model.library, Xs, G1), warm)
        if self.payload is not None:   # signed y − P_0, y − P_1 (, y − P_2) of every axis
            k = self.payload.n_polynomials
            rule = self.payload.signed if signed else self.payload.errors
            err = rule(*(np.ascontiguousarray(err[:, j::k]) for j in range(k)))
        return err, Xn

    def _predict(self, Xs: np.ndarray, n: int) -> tuple[np.ndarray, np.ndarray | None]:
        """(n, Σ n_m) values of every axis' polynomials, and the library's base with
        its ones column (``base_ones``; None without terms)."""
        G1 = None
        if self.n_terms:
            G1 = self.base_ones(Xs)
            cols = self.slot_cols
            phi = G1[:, cols[0]]                     # evaluate_monomials
            for c in cols[1:]:
                phi *= G1[:, c]
        else:
            phi = np.ones((n, 0))
        parts = []
        for k, m in enumerate(self.n_models):
            if m:
                parts.append(phi[:, self.gather[k]] @ self.coefs[k])
        return (np.concatenate(parts, axis=1) if len(parts) > 1
                else parts[0] if parts else np.empty((n, 0))), G1

    def sigma(self, Xn: np.ndarray) -> np.ndarray:
        """σ of every candidate column (one row, (Σ n_m,)) or of every row and column
        ((n, Σ n_m)); 1 on the axes without a noise scale (x / 1 is x)."""
        n = Xn.shape[0]
        if n == 1:
            row = Xn[0].tolist()
            sig = [1.0] * self.n_axes_model
            for k, c1, c2, _, e1, e2, table in self.noise:
                s1, s2 = abs(row[c1]), abs(row[c2])   # NoiseScale.state and .scale
                if not isfinite(s1):
                    s1 = 0.0
                if not isfinite(s2):
                    s2 = 0.0
                sig[k] = table[bisect_right(e1, s1)][bisect_right(e2, s2)]
            return np.repeat(np.array(sig), self.repeat)
        sig = np.ones((n, self.n_axes_model))
        S = np.abs(Xn[:, self.noise_cols])            # NoiseScale.state of every axis
        S = np.where(np.isfinite(S), S, 0.0)           # NoiseScale.scale, vectorised
        for m, (k, _, _, ns, _, _, _) in enumerate(self.noise):
            e1, e2 = ns.edges_
            sig[:, k] = ns.table_[np.searchsorted(e1, S[:, 2 * m], side="right"),
                                  np.searchsorted(e2, S[:, 2 * m + 1], side="right")]
        return np.repeat(sig, self.repeat, axis=1)

    def split(self, err: np.ndarray) -> list[np.ndarray]:
        b = self.out_bounds
        if err.shape[0] == 1:          # one row: every slice is contiguous already
            return [err[:, b[k]:b[k + 1]] for k in range(len(self.repeat))]
        return [np.ascontiguousarray(err[:, b[k]:b[k + 1]])
                for k in range(len(self.repeat))]
