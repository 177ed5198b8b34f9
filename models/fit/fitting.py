"""Fit a :class:`~pwmp.models.core.model.PwmpModel` from a healthy recording.

Recording → features (eq. 7) → normalisation (section 4) → Algorithm 1 per axis, the
axes in parallel over the available cores with live progress → η of eq. (2).
"""

from __future__ import annotations

import hashlib
import inspect
import multiprocessing as mp
import os
import platform
import queue as queue_mod
import sys
import threading
import time
from dataclasses import dataclass, field, replace
from functools import partial

import numpy as np

from pwmp.models import __version__
from pwmp.models.fit.adequacy import data_warnings, warn_data
from pwmp.models.fit.coverage import COVERAGE_TARGET, settle_axis
from pwmp.models.fit.algorithm import DOMAIN_MARGIN, PiecewisePolynomialFitter
from pwmp.models.fit.algorithm import MODES as _CUBE_MODES
from pwmp.models.core.errors import PwmpError
from pwmp.models.core.records import CalibrationConfig
from pwmp.models.core.derivative_window import auto_half_width
from pwmp.models.core.features import DERIVATIVE_WINDOW_S, FeatureSpec, Normalizer
from pwmp.models.core.library import make_library
from pwmp.models.fit.crossfit import n_folds, out_of_fold
from pwmp.models.fit.contexts import BLOCK_S, ContextClusterFitter
from pwmp.models.fit.payload_range import PayloadRangeFitter
from pwmp.models.fit.merging import SegmentMergingFitter
from pwmp.models.fit.warmup import fit_warmup
from pwmp.models.core.model import AxisModel, PwmpModel
from pwmp.models.core.domain import axis_domain_features
from pwmp.models.core.records import FitInfo, axis_th
from pwmp.models.core.load_friction import LOAD_FRICTION_EPS, LoadFriction, load_column
from pwmp.models.core.warmup import WARMUP_TIME_CONSTANT_S
from pwmp.models.core.recording import Recording, median_dt
from pwmp.models.fit.solvers import make_solver


#: the training domain's margin beyond each feature's training range, a share of its
#: span (the positions'; q̇ and q̈ take ``FitConfig.derivative_domain_pad``)
DOMAIN_PAD = 0.05


def domain_pads(cfg: FitConfig, n_axes: int) -> np.ndarray:
    """(3N,) the training domain's margin on each feature (q, q̇, q̈) beyond its training
    range, as a share of its span: :data:`DOMAIN_PAD` on q, ``derivative_domain_pad``
    on q̇ and q̈."""
    return np.repeat([DOMAIN_PAD, cfg.derivative_domain_pad, cfg.derivative_domain_pad],
                     n_axes)


def _default(estimator, name: str):
    """The default of a fitter's parameter: the one source of FitConfig's defaults."""
    return inspect.signature(estimator).parameters[name].default


_cube = partial(_default, PiecewisePolynomialFitter)
_merged = partial(_default, SegmentMergingFitter)
_clustered = partial(_default, ContextClusterFitter)
_payload = partial(_default, PayloadRangeFitter)

#: the default mode of a library (others: "merged"). The rigid-body library's contexts
#: (payload, tool) change inside a pick-and-place trajectory, which the merged mode's
#: whole-trajectory pieces mix: on the development arm ur5-1 (pick-place, 16 × 24 s)
#: held-out M95 0.48 0.18 0.27 3.61 1.34 1.96 merged, 0.16 0.04 0.06 0.28 0.22 0.32
#: clustered (``benchmarks/rigid_body_fit_benchmark.py --tag _cl2_ur5-1`` →
#: ``benchmarks/out/rigid_body_fit_cl2_ur5-1.md``, docs/modelling.md §2d)
LIBRARY_MODES = {"rigid_body": "clustered"}
#: what a context may change by default in mode "clustered" (others: "all"). With the
#: rigid-body library the hidden context is one payload mass over a continuous range,
#: estimated per sample from every axis (pwmp.models.core.payload): on the development
#: arms ur5-1 and panda-1 (16 × 24 s) against discrete payload contexts, median
#: held-out M95 0.15 -> 0.09 and 0.13 -> 0.06, paper faults detected (pooled) 42 -> 73
#: %, false alarms 14 -> 35 per hour (``benchmarks/out/zoo_kin_dev_cont.md`` against
#: ``zoo_kin_dev_payload2.md``, docs/modelling.md §2f)
LIBRARY_CONTEXT_TERMS = {"rigid_body": "continuous"}


@dataclass
class FitConfig:
    """Every choice of a fit; stored in the model's metadata.

    ``library`` "manipulator", "monomial" or "rigid_body" (the joint-torque regressor
    of the arm's kinematics read from the URDF ``urdf``, its axes the movable joints
    from the root or ``urdf_joints``, plus friction: :mod:`pwmp.models.core.rigid_body`;
    a polynomial of degree 1 in those columns, each axis on its own regressor row);
    ``axis_kinds`` a string such as "RRPR" (manipulator library; all rotary when empty;
    the rigid-body library takes them from the URDF); ``axes`` 1-based axes to fit (all
    when empty). ``gram_gib``: memory the merged mode may give to the per-trajectory
    Gram matrices (one p × p matrix per trajectory, shared by all axes, plus those of the
    clusters being merged); beyond it the fits run on subsampled rows (slower).
    ``domains``: give each polynomial a validity box (grown mode, margin
    :data:`~pwmp.models.fit.algorithm.DOMAIN_MARGIN`). ``derivative_window_s``: span
    2h·dt of the derivative stencil in seconds, converted per recording's dt
    (:meth:`feature_spec`) when ``half_width`` is 0 and ``derivative_auto`` off;
    ``half_width`` > 0 sets h in samples. ``derivative_auto`` (the default, with
    ``half_width`` 0): h chosen from the recording's own position noise and motion
    (:func:`~pwmp.models.core.derivative_window.auto_half_width`, the least q̈
    error). ``tau_filter``: τ smoothed by the same window. ``reuse_design`` (merged
    mode): the coverage rule's refits of an axis run on the first fit's design (faster; not
    the default: on ``ur5-1`` it kept 4 polynomials on axis 1 where the own design
    kept 1, held-out M95 0.86 -> 1.55, docs/benchmarks.md); False: each refit builds
    a design of its own (split by the axis' seed, the library screened again).
    ``mode`` empty: the library's (:data:`LIBRARY_MODES`, :attr:`fit_mode`; a fitted
    model stores the mode it ran). ``block_s``, ``max_contexts``, ``min_gain``,
    ``min_share``, ``shrink``, ``per_axis_contexts``, ``context_terms`` (mode
    ``"clustered"``): :class:`~pwmp.models.fit.contexts.ContextClusterFitter`
    (``per_axis_contexts`` its ``per_axis``), its blocks ``block_s`` seconds long;
    ``context_terms`` empty: the library's (:data:`LIBRARY_CONTEXT_TERMS`);
    ``shared_parameters`` (``context_terms="continuous"``): one set of inertial
    parameters for all axes (:class:`~pwmp.models.fit.payload_range.PayloadRangeFitter`),
    ``payload_directions`` its ``directions`` (2: a second direction of the last link's
    parameters, a tool's, estimated per row beside the mass), ``payload_tools`` its
    ``tools`` (K ≥ 2: a tool of its own offset and payload direction per block, each
    row picking one; kept when they remove ``min_tool_gain`` of the joint cost, the
    metadata's ``payload_fit`` saying how many). ``load_friction``
    (continuous payload range; ignored otherwise): identify a Coulomb friction growing
    with the joint's torque, μ_a·|P_a0(x)|·tanh(q̇_a/ε) with ε = ``load_friction_eps``
    rad/s, jointly with the polynomials (:mod:`pwmp.models.core.load_friction`).
    ``warmup_tracking`` (continuous payload range, a library naming each joint's
    friction features, a calibration holdout; ignored otherwise): fit the direction of
    the drives' warm-up and track it online with the time constant
    ``warmup_time_constant_s`` when that lowers the calibration trajectories' residual
    (:mod:`pwmp.models.fit.warmup`, :mod:`pwmp.models.core.warmup`).
    ``noise_rows`` (with a calibration holdout): the rows the noise scale σ_a(x) is
    learned on, ``"calibration"`` the first half of the held-out trajectories (η on the
    other half; :func:`~pwmp.models.core.calibration.calibrate_model`) or ``"fit"`` the
    polynomial-fit rows (η then on every held-out row: on the development arms a
    half of the false alarms for 7 points of detection, docs/detection.md).
    The remaining fields are those
    of :class:`~pwmp.models.fit.algorithm.PiecewisePolynomialFitter`,
    :class:`~pwmp.models.fit.merging.SegmentMergingFitter` and
    :class:`~pwmp.models.core.features.FeatureSpec`; the fitters' fields take their
    defaults from the fitters' signatures, so a fitter built with its own defaults and
    ``pwmp fit`` without options agree.
    """

    th: float = _cube("th")
    degree: int = 3
    library: str = "manipulator"
    urdf: str = ""
    urdf_joints: tuple = ()
    axis_kinds: str = ""
    friction_eps: tuple = (0.003, 0.01, 0.03, 0.1)
    stribeck: bool = True
    friction_degree: int = 1
    solver: str = "omp"
    max_terms: int = 60
    mode: str = ""
    merge_ratio: float = _merged("merge_ratio")
    n_candidates: int = _merged("n_candidates")
    screen_terms: int = _merged("screen_terms")
    screen_rows: int = _merged("screen_rows")
    screen_above: int = _merged("screen_above")
    gram_gib: float = _merged("gram_bytes") / 2 ** 30
    n_min: int = _cube("n_min")
    rho0: float = _cube("rho0")
    growth: float = _cube("growth")
    q: float = _cube("q")
    max_iter: int = _cube("max_iter")
    max_failures: int = _cube("max_failures")
    holdout: float = _cube("holdout")
    n_grow: int = _cube("n_grow")
    max_fit_rows: int = _cube("max_fit_rows")
    domains: bool = _cube("domain_margin") is not None
    neighbourhood: str = _cube("neighbourhood")
    n_seed: int = _cube("n_seed")
    n_refine: int = _cube("n_refine")
    derivative: str = "savgol"
    derivative_window_s: float = DERIVATIVE_WINDOW_S
    derivative_auto: bool = True
    half_width: int = 0
    polyorder: int = 3
    tau_filter: bool = False
    axes: list[int] = field(default_factory=list)
    seed: int = 0
    jobs: int = 0
    calibration: dict = field(default_factory=dict)
    calibration_holdout: float = 0.25
    noise_rows: str = "calibration"
    coverage_target: float = COVERAGE_TARGET
    consolidate: bool = True
    reuse_design: bool = False
    block_s: float = BLOCK_S
    max_contexts: int = _clustered("max_contexts")
    min_gain: float = _clustered("min_gain")
    min_share: float = _clustered("min_share")
    shrink: float = _clustered("shrink")
    per_axis_contexts: bool = _clustered("per_axis")
    context_terms: str = ""
    shared_parameters: bool = _payload("shared_parameters")
    payload_directions: int = _payload("directions")
    payload_tools: int = _payload("tools")
    #: on by default: on the development arms paper faults pooled 53 -> 57 %, lambda_r
    #: 5 % 16 -> 30 %, false alarms 34 -> 30 per hour (docs/modelling.md §2i; held-out
    #: arms reported in docs/zoo.md's eighth table)
    load_friction: bool = True
    load_friction_eps: float = LOAD_FRICTION_EPS
    #: on by default: on the development arms paper faults pooled 57 -> 61 %, lambda_r
    #: 5 % 30 -> 30 %, false alarms 30 -> 29 per hour (docs/modelling.md §2j; held-out
    #: arms in docs/zoo.md's ninth table)
    warmup_tracking: bool = True
    warmup_time_constant_s: float = WARMUP_TIME_CONSTANT_S
    derivative_domain_pad: float = DOMAIN_PAD

    def feature_spec(self, n_axes: int, dt: float, rec=None) -> FeatureSpec:
        """The features of this fit at sample period ``dt``: a stencil spanning
        ``derivative_window_s`` (``half_width`` > 0: that many samples instead;
        ``derivative_auto``: h from the positions of ``rec``), τ smoothed alike when
        ``tau_filter`` (:class:`FeatureSpec`)."""
        h = self.half_width
        if not h and self.derivative_auto:
            if rec is None:
                raise PwmpError("derivative_auto needs the recording to choose h from")
            # q̈ is differentiated from measured q̇ when the recording has it
            x, d = (rec.q, 2) if rec.qd is None else (rec.qd, 1)
            h = auto_half_width(x, rec.trajectory, dt, self.polyorder, derivative=d)
        return FeatureSpec.from_window(
            n_axes, dt, self.derivative_window_s, half_width=h,
            polyorder=self.polyorder, method=self.derivative,
            tau_filter=self.tau_filter, use_measured_qd=True)

    @property
    def fit_mode(self) -> str:
        """``mode``, or when it is empty the default of ``library``
        (:data:`LIBRARY_MODES`, else ``"merged"``)."""
        return self.mode or LIBRARY_MODES.get(self.library, "merged")

    @property
    def fit_context_terms(self) -> str:
        """``context_terms``, or when it is empty the default of ``library``
        (:data:`LIBRARY_CONTEXT_TERMS`, else ``"all"``)."""
        return self.context_terms or LIBRARY_CONTEXT_TERMS.get(self.library, "all")

    @property
    def payload_range(self) -> bool:
        """Does this fit give a continuous payload range (mode ``"clustered"`` with
        context terms ``"continuous"``, :mod:`pwmp.models.fit.payload_range`)? Only
        then do ``shared_parameters``, ``payload_directions`` and ``load_friction``
        apply."""
        return self.fit_mode == "clustered" and self.fit_context_terms == "continuous"

    def th_of(self, axis: int) -> float:
        """th of a 1-based axis (:func:`axis_th`)."""
        return axis_th(self.th, axis)

    def solver_params(self) -> dict:
        return {"max_terms": self.max_terms} if self.solver in ("omp", "lassolarsic") else {}


#: ``"merged"``: :class:`~pwmp.models.fit.merging.SegmentMergingFitter`; ``"grown"`` and
#: ``"literal"``: :class:`~pwmp.models.fit.algorithm.PiecewisePolynomialFitter`;
#: ``"clustered"``: :class:`~pwmp.models.fit.contexts.ContextClusterFitter` (all axes).
MODES = ("merged",) + _CUBE_MODES + ("clustered",)


def make_fitter(cfg: FitConfig, library, axis: int, progress=None):
    """The fitter of one axis for ``cfg.mode`` (seeded by ``cfg.seed`` and the axis);
    mode ``"clustered"`` fits every axis at once (:func:`make_context_fitter`)."""
    mode = cfg.fit_mode
    if mode not in MODES or mode == "clustered":
        raise PwmpError(f"unknown per-axis mode {mode!r} (choose from {MODES[:-1]})")
    solver = make_solver(cfg.solver, **cfg.solver_params())
    common = dict(th=cfg.th_of(axis), q=cfg.q, n_min=cfg.n_min,
                  random_state=cfg.seed * 1009 + axis, progress=progress,
                  terms=library.axis_terms(axis))
    if mode == "merged":
        return SegmentMergingFitter(library, solver, merge_ratio=cfg.merge_ratio,
                                    n_candidates=cfg.n_candidates,
                                    screen_terms=cfg.screen_terms,
                                    screen_rows=cfg.screen_rows,
                                    screen_above=cfg.screen_above,
                                    gram_bytes=int(cfg.gram_gib * 2 ** 30), **common)
    return PiecewisePolynomialFitter(
        library, solver, rho0=cfg.rho0, growth=cfg.growth,
        max_iter=cfg.max_iter, max_failures=cfg.max_failures, mode=mode,
        holdout=cfg.holdout, n_grow=cfg.n_grow, max_fit_rows=cfg.max_fit_rows,
        domain_margin=DOMAIN_MARGIN if cfg.domains else None,
        neighbourhood=cfg.neighbourhood,
        n_seed=cfg.n_seed, n_refine=cfg.n_refine, **common)


def make_context_fitter(cfg: FitConfig, library, dt: float, progress=None):
    """The fitter of mode ``"clustered"``: every axis at once, blocks of ``cfg.block_s``
    seconds at sample period ``dt``."""
    if not cfg.block_s > 0:
        raise PwmpError(f"block_s must be positive (got {cfg.block_s})")
    block_rows = max(1, round(cfg.block_s / dt))
    if cfg.fit_context_terms == "continuous":
        return PayloadRangeFitter(library, th=cfg.th, block_rows=block_rows,
                                  shared_parameters=cfg.shared_parameters,
                                  directions=cfg.payload_directions,
                                  tools=cfg.payload_tools, progress=progress)
    return ContextClusterFitter(
        library, th=cfg.th, q=cfg.q, block_rows=block_rows,
        max_contexts=cfg.max_contexts, min_gain=cfg.min_gain, min_share=cfg.min_share,
        shrink=cfg.shrink, per_axis=cfg.per_axis_contexts,
        context_terms=cfg.fit_context_terms, n_terms=cfg.max_terms,
        random_state=cfg.seed, progress=progress)


def _fit_clustered(Xn, Y, traj, library, cfg, axes, dt, progress, y_scale, extra=None):
    """Mode ``"clustered"``: the contexts of every axis at once. Neither the post-fit
    consolidation nor the coverage rule runs: the contexts were kept on held-out
    evidence from all axes together, and consolidating them axis by axis merged real
    payloads (``ur5-1``, pick-and-place, 6 × 10 s: shoulder M95 0.021 -> 0.187,
    sensitivity 5.0 -> 1.8, ``tests/test_contexts.py``); th does not shape the
    contexts, so an under-covered axis is reported, not refitted. Returns ``({axis:
    (polyset, y_ref, FitInfo)}, PayloadRange or None, metadata)``
    (``context_terms="continuous"``: the model's payload range,
    :mod:`pwmp.models.core.payload`, and its fit's ``payload_fit`` record: blocks,
    iterations, directions and the share of the joint cost the second one removed).
    ``extra``: the fitter's load-friction columns (:func:`load_column` of its first
    P_0), whose coefficients μ_a the metadata's ``payload_fit`` then holds too."""
    fitter = make_context_fitter(cfg, library, dt, progress)
    f = (fitter.fit(Xn, Y, traj, axes=axes, y_scale=y_scale) if extra is None
         else fitter.fit(Xn, Y, traj, axes=axes, y_scale=y_scale, extra=extra))
    out = {}
    for a in axes:
        info = FitInfo(n_iter=f.n_iter_, fit_seconds=f.fit_seconds_,
                       remaining=f.remaining_[a], n_train=int(Y.shape[0]),
                       n_segments=f.n_blocks_,
                       history=((f.polysets_[a].n_models,
                                 round(100.0 * f.remaining_[a] / max(1, Y.shape[0]), 4),
                                 f.polysets_[a].n_coeffs),),
                       coverage_target=cfg.coverage_target)
        out[a] = (f.polysets_[a], f.y_ref_[a], info)
        if progress is not None:
            progress(a, None)
    if f.payload_ is None:
        return out, None, {}
    return out, f.payload_, {"payload_fit": {
        "directions": int(f.directions), "n_blocks": int(f.n_blocks_),
        "n_iter": int(f.n_iter_), "max_iter": int(f.max_iter),
        "converged": bool(f.converged_), "second_gain": float(f.gain_),
        **({} if f.tools == 1 else {"tools": int(f.tools_), "tools_asked": int(f.tools),
                                    "min_tool_gain": float(f.min_tool_gain),
                                    "tool_shares": [float(x) for x in f.tool_shares_]}),
        **({} if extra is None else {"load_friction": [float(v) for v in f.extra_coefs_]})}}


def recording_digest(rec: Recording) -> str:
    """SHA-256 over the arrays of a recording: a reference to the training data."""
    h = hashlib.sha256()
    for a in (rec.t, rec.q, rec.tau, rec.trajectory):
        h.update(np.ascontiguousarray(a).tobytes())
    return h.hexdigest()[:16]


def training_matrix(rec: Recording, spec: FeatureSpec):
    """Features, torques and trajectory ids of the rows with complete features."""
    X, valid = spec.transform(rec)
    return X[valid], spec.torque(rec)[valid], rec.trajectory[valid]


def _fit_axis(payload):
    """Worker: Algorithm 1 for one axis (module-level so it pickles)."""
    (axis, Xn, y, groups, library, cfg, queue) = payload

    def progress(rec):
        if queue is not None and (rec["accepted"] or rec["iteration"] % 25 == 0):
            queue.put((axis, rec))

    from threadpoolctl import threadpool_limits

    fitter = make_fitter(cfg, library, axis, progress)
    # One BLAS thread per worker: the axes already use every core, and a multi-threaded
    # BLAS sums in another order, so --jobs would change the model's last bits.
    with threadpool_limits(limits=1):
        fitter.fit(Xn, y, groups=groups)
    if queue is not None:
        queue.put((axis, None))
    return axis, fitter.polyset_, fitter.y_ref_, _fit_info(fitter, y.size)


class _CallbackQueue:
    """The worker's queue protocol (``put((axis, record_or_None))``) delivered to a
    ``progress(axis, record)`` callback in this process; nothing when it is None."""

    def __init__(self, progress):
        self.progress = progress

    def put(self, item):
        if self.progress is not None:
            self.progress(*item)


def _fit_info(fitter, n_train: int) -> FitInfo:
    """What a fit leaves in the axis' record (Fig. 5 history included)."""
    return FitInfo(
        n_iter=fitter.n_iter_, fit_seconds=fitter.fit_seconds_,
        remaining=fitter.remaining_, n_train=int(n_train),
        tree_rebuilds=getattr(fitter, "tree_rebuilds_", 0),
        n_segments=getattr(fitter, "n_segments_", None),
        best_rejected_m95=fitter.best_rejected_m95_,
        history=tuple((h["n_models"], round(h["remaining_pct"], 4), h["n_coeffs"])
                      for h in fitter.history_ if h["accepted"]))


def _fit_merged(Xn, Y, traj, library, cfg, axes, jobs, progress):
    """Merged mode: one :class:`~pwmp.models.fit.merging.SegmentDesign` for every axis
    (the library screened, evaluated and the Gram matrices computed once, ``jobs``
    threads), then the axes in ``jobs`` forked processes that inherit the design
    (copy-on-write: only the fitted terms and coefficients come back). The axes' OMP
    loops are Python-bound, so threads would share one core under the GIL. Without
    ``fork`` or with one job, the axes run in this process; the models are the same.

    Each axis process also consolidates its set and applies the
    coverage rule (:func:`~pwmp.models.fit.coverage.settle_axis`), so that the refits
    of different axes run in parallel too; each refit builds a design of its own, or,
    with ``cfg.reuse_design``, runs on the first fit's (segments, row split, screened
    columns and Gram matrices; only th changes). Returns ``{axis: ((polyset, y_ref,
    FitInfo), th)}``."""
    from threadpoolctl import threadpool_limits

    from pwmp.models.core.polyset import PolynomialSet

    # a library that gives each axis terms of its own (rigid body): a design per axis
    design = None
    if library.axis_terms(axes[0]) is None:
        with threadpool_limits(limits=1):  # jobs-independent results (see _fit_axis)
            # the rows are split by cfg.seed alone: every axis sees the same split
            design = make_fitter(cfg, library, axes[0]).build_design(
                Xn, Y, traj, random_state=cfg.seed, jobs=jobs)

    def one(k, report):
        a = axes[k]

        def fit_at(th, own_design=False):
            fitter = make_fitter(replace(cfg, th=th), library, a,
                                 lambda r: report(a, r) if r["accepted"] else None)
            if own_design or design is None:  # split by the axis' seed, own terms
                fitter.fit(Xn, Y[:, k], groups=traj)
            else:
                fitter.fit_design(design, k)
            return fitter.polyset_, fitter.y_ref_, _fit_info(fitter, Y.shape[0])

        def refit(th):  # the coverage rule's refit at another th
            res = fit_at(th, own_design=not cfg.reuse_design)
            report(a, None)  # a refit shows its end like the first fit
            return res

        with threadpool_limits(limits=1):
            first = fit_at(cfg.th_of(a))
            (ps, y_ref, info), th = settle_axis(first, a, Xn, Y[:, k], traj, library,
                                                cfg, refit)
        return k, ([t.copy() for t in ps.terms], [c.copy() for c in ps.coefs],
                   y_ref, info, th)

    def done(k, res):
        if progress is not None:
            progress(axes[k], None)
        terms, coefs, y_ref, info, th = res
        return axes[k], ((PolynomialSet(library, terms, coefs), y_ref, info), th)

    n_workers = min(max(1, jobs), len(axes))
    if n_workers == 1 or not hasattr(os, "fork"):
        rep = progress or (lambda a, r: None)
        return dict(done(*one(k, rep)) for k in range(len(axes)))
    ctx = mp.get_context("fork")
    queue = ctx.Queue()
    # each process takes the next axis when it is free: axes differ in cost (refits)
    tasks = ctx.Queue()
    for k in range(len(axes)):
        tasks.put(k)
    for _ in range(n_workers):
        tasks.put(None)

    def worker(w):
        try:
            while (k := tasks.get()) is not None:
                queue.put(("result",) + one(k, lambda a, r: queue.put(("progress", a, r))))
        except Exception as exc:  # re-raised by the parent
            queue.put(("error", w, f"{type(exc).__name__}: {exc}"))

    procs = [ctx.Process(target=worker, args=(w,), daemon=True) for w in range(n_workers)]
    for p in procs:
        p.start()
    results = {}
    try:
        while len(results) < len(axes):
            try:
                item = queue.get(timeout=1.0)
            except queue_mod.Empty:
                dead = [p.exitcode for p in procs if p.exitcode not in (None, 0)]
                if dead:
                    raise PwmpError(f"a fit process died (exit code {dead[0]})")
                continue
            if item[0] == "error":
                raise PwmpError(f"fit failed: {item[2]}")
            if item[0] == "progress":
                if progress is not None:
                    progress(item[1], item[2])
                continue
            axis, res = done(item[1], item[2])
            results[axis] = res
    finally:
        for p in procs:
            p.join(timeout=5)
            if p.is_alive():
                p.terminate()
    return {a: results[a] for a in axes}


class ProgressPrinter:
    """Live Fig.-5 progress on stderr: per axis, models, remaining %, coefficients."""

    def __init__(self, axes, stream=None):
        self.state = {a: "starting" for a in axes}
        self.stream = stream if stream is not None else sys.stderr
        self.tty = bool(getattr(self.stream, "isatty", lambda: False)())
        self._last = time.perf_counter()

    def __call__(self, axis, rec):
        self.state[axis] = ("done" if rec is None else
                            f"{rec['n_models']} models {rec['remaining_pct']:5.1f}% left "
                            f"{rec['n_coeffs']} coefs")
        now = time.perf_counter()
        # A terminal gets a live line; a log gets a line every 5 s and one per axis done.
        if rec is None or now - self._last > (0.3 if self.tty else 5.0):
            self._last = now
            line = " | ".join(f"axis {a}: {s}" for a, s in self.state.items())
            print(f"\rfit {line}" if self.tty else f"fit {line}",
                  end="" if (self.tty and rec is not None) else "\n",
                  file=self.stream, flush=True)


def calibration_split(ids: np.ndarray, holdout: float
                      ) -> tuple[np.ndarray, np.ndarray | None]:
    """(polynomial-fit ids, calibration ids) of :func:`fit_model`'s η holdout.

    η is calibrated on healthy trajectories the polynomials were not fitted on:
    every round(1/holdout)-th trajectory (at least every 2nd), interleaved so that a
    recording whose conditions drift over its trajectories calibrates on the same
    conditions it fits. With ``holdout`` 0 or fewer than 4 trajectories: ``(ids,
    None)``, η on the training rows.
    """
    ids = np.asarray(ids)
    if holdout <= 0 or ids.size < 4:
        return ids, None
    step = max(2, int(round(1.0 / holdout)))
    cal_ids = ids[step - 1::step]
    return np.setdiff1d(ids, cal_ids), cal_ids


def fit_library(cfg: FitConfig, n_axes: int, norm: Normalizer):
    """The feature library of ``cfg`` for ``n_axes`` axes on features normalised by
    ``norm`` (the rigid-body library reads its kinematic chain from ``cfg.urdf``)."""
    params = {}
    if cfg.library in ("manipulator", "rigid_body"):
        params = {"friction_eps": tuple(cfg.friction_eps), "stribeck": cfg.stribeck}
    if cfg.library == "manipulator":
        params["friction_degree"] = cfg.friction_degree
    degree = cfg.degree
    kinds = cfg.axis_kinds
    if cfg.library == "rigid_body":
        if not cfg.urdf:
            raise PwmpError("the rigid_body library needs the robot's URDF (--urdf FILE)")
        from pwmp.models.core.kinematics import SerialChain

        chain = SerialChain.from_urdf(cfg.urdf, joints=list(cfg.urdf_joints) or None,
                                      n_axes=n_axes)
        chain_kinds = "".join(chain.kinds)
        if kinds and kinds != chain_kinds:
            raise PwmpError(f"axis kinds {kinds!r} differ from the URDF's {chain_kinds!r}")
        kinds, degree = chain_kinds, 1   # τ is linear in the regressor's columns
        params.update(chain=chain, x_scale=norm.scale_)
    elif cfg.urdf:
        raise PwmpError(f"a URDF is used by the rigid_body library only, not by "
                        f"{cfg.library!r}")
    kinds = kinds or "R" * n_axes
    if len(kinds) != n_axes:
        raise PwmpError(f"axis kinds {kinds!r} do not give one letter per each of "
                        f"the {n_axes} axes")
    return make_library(cfg.library, degree=degree, n_features=norm.scale_.size,
                        q_scale=norm.scale_[:n_axes], axis_kinds=kinds, **params)


#: the rows σ_a(x) may be learned on (FitConfig.noise_rows)
NOISE_ROWS = ("fit", "calibration")


def fit_model(rec: Recording, cfg: FitConfig | None = None, *, progress=None,
              calibrate=None) -> PwmpModel:
    """Fit every requested axis of ``rec`` (Algorithm 1) and calibrate η.

    ``progress(axis, record_or_None)`` is called in the parent process as fits advance.
    ``calibrate(model, X, tau, traj)`` (optional) fills each axis' calibration: with
    ``folds`` ≥ 2 in ``cfg.calibration`` on the out-of-fold residuals of every
    trajectory (:mod:`pwmp.models.fit.crossfit`, passed as ``candidates=``), else on
    every ``1/cfg.calibration_holdout``-th trajectory, held out of the fit (when there
    are at least 4; with ``cfg.noise_rows`` "fit" the polynomial-fit rows are passed as
    ``noise_data=(X, tau)``), else on the training rows (``noise_rows`` then has
    nothing to choose: ``metadata["noise_scale"]`` says what σ(x) was learned on).
    """
    cfg = cfg or FitConfig()
    if cfg.fit_mode not in MODES:
        raise PwmpError(f"unknown mode {cfg.fit_mode!r} (choose from {MODES})")
    if cfg.noise_rows not in NOISE_ROWS:
        raise PwmpError(f"unknown noise_rows {cfg.noise_rows!r} (choose from "
                        f"{', '.join(NOISE_ROWS)})")
    cal_cfg = CalibrationConfig.from_dict(cfg.calibration)
    if cfg.noise_rows == "fit" and cal_cfg.folds >= 2:
        raise PwmpError("noise_rows 'fit' needs the calibration holdout: cross-fitting "
                        "(folds >= 2) learns σ(x) from the out-of-fold residuals")
    if cfg.load_friction and cfg.payload_range and not (np.isfinite(cfg.load_friction_eps)
                                  and cfg.load_friction_eps > 0):
        raise PwmpError(f"load_friction_eps must be positive (got "
                        f"{cfg.load_friction_eps})")
    if cfg.warmup_tracking and not (np.isfinite(cfg.warmup_time_constant_s)
                                    and cfg.warmup_time_constant_s > 0):
        raise PwmpError(f"warmup_time_constant_s must be positive (got "
                        f"{cfg.warmup_time_constant_s})")
    share = cfg.derivative_domain_pad
    if isinstance(share, bool) or not (isinstance(share, int | float | np.floating)
                                       and np.isfinite(share) and share >= 0):
        raise PwmpError(f"derivative_domain_pad must be a share >= 0 (got {share!r})")
    # the model stores the mode it ran
    cfg = replace(cfg, mode=cfg.fit_mode, context_terms=cfg.fit_context_terms)
    cal_rec = None
    ids = rec.trajectory_ids()
    folds = n_folds(cfg, ids.size) if calibrate is not None else 0
    if calibrate is not None and not folds:
        fit_ids, cal_ids = calibration_split(ids, cfg.calibration_holdout)
        if cal_ids is not None:
            cal_rec = rec.select_trajectories(cal_ids)
            rec = rec.select_trajectories(fit_ids)
    spec = cfg.feature_spec(rec.n_axes, median_dt(rec), rec)
    cal_cfg = cal_cfg.resolved(spec.dt)   # a bad metric window fails here, before the fit
    X, tau, traj = training_matrix(rec, spec)
    if X.shape[0] <= cfg.n_min:
        raise PwmpError(f"only {X.shape[0]} samples with complete features")
    norm = Normalizer().fit(X)
    Xn = norm.transform(X)
    lo, hi = Xn.min(axis=0), Xn.max(axis=0)
    pad = domain_pads(cfg, rec.n_axes) * (hi - lo)
    library = fit_library(cfg, rec.n_axes, norm)
    axes = cfg.axes or list(range(1, rec.n_axes + 1))
    bad = [a for a in axes if not 1 <= a <= rec.n_axes]
    if bad:
        raise PwmpError(f"unknown axis {bad[0]}: the recording has {rec.n_axes} axes")
    if len(set(axes)) != len(axes):
        raise PwmpError(f"axes {list(axes)} name an axis twice")
    axes = sorted(axes)   # the model holds its axes in the robot's order
    y_scale = {}
    for a in axes:
        s = float(np.percentile(np.abs(tau[:, a - 1]), 99))
        y_scale[a] = s if s > 0 else 1.0
    jobs = cfg.jobs or min(len(axes), os.cpu_count() or 1)
    t0 = time.perf_counter()
    ctx = mp.get_context("fork") if jobs > 1 and hasattr(os, "fork") else None
    results = {}
    payload_range = None   # a continuous payload range (context_terms "continuous")
    load_friction = None   # its load-dependent friction (cfg.load_friction)
    fit_meta = {}          # what the joint fit reports beside it
    th_final = {}  # issue 12: consolidation and the coverage rule, axis by axis
    if cfg.mode == "merged":  # settled in the axis processes
        Y = np.column_stack([tau[:, a - 1] / y_scale[a] for a in axes])
        settled = _fit_merged(Xn, Y, traj, library, cfg, axes, jobs, progress)
        results = {a: r for a, (r, _) in settled.items()}
        th_final = {a: t for a, (_, t) in settled.items()}
    elif cfg.mode == "clustered":  # every axis at once
        Y = np.column_stack([tau[:, a - 1] / y_scale[a] for a in axes])
        extra = None
        if cfg.load_friction and cfg.payload_range:   # the load: the first fit's P_0
            qd, eps = X[:, [rec.n_axes + a - 1 for a in axes]], float(cfg.load_friction_eps)

            def extra(p0, rows):
                return load_column(p0, qd[rows], eps)
        results, payload_range, fit_meta = _fit_clustered(
            Xn, Y, traj, library, cfg, axes, spec.dt, progress,
            [y_scale[a] for a in axes], extra)
        if extra is not None:
            mu = np.zeros(rec.n_axes)
            mu[np.array(axes) - 1] = fit_meta["payload_fit"]["load_friction"]
            load_friction = LoadFriction(tuple(mu), float(cfg.load_friction_eps))
        th_final = {a: cfg.th_of(a) for a in axes}
    elif ctx is None:
        for a in axes:
            payload = (a, Xn, tau[:, a - 1] / y_scale[a], traj, library, cfg,
                       _CallbackQueue(progress))
            ax, ps, y_ref, info = _fit_axis(payload)
            results[ax] = (ps, y_ref, info)
    else:
        manager = ctx.Manager()
        queue = manager.Queue() if progress is not None else None
        stop = threading.Event()

        def drain():
            while not stop.is_set() or (queue is not None and not queue.empty()):
                try:
                    axis, rec_ = queue.get(timeout=0.1)
                except queue_mod.Empty:
                    continue
                progress(axis, rec_)

        th = threading.Thread(target=drain, daemon=True) if queue is not None else None
        if th is not None:
            th.start()
        try:
            with ctx.Pool(jobs) as pool:
                payloads = [(a, Xn, tau[:, a - 1] / y_scale[a], traj, library, cfg, queue)
                            for a in axes]
                for ax, ps, y_ref, info in pool.imap_unordered(_fit_axis, payloads):
                    results[ax] = (ps, y_ref, info)
        finally:
            stop.set()
            if th is not None:
                th.join(timeout=5)
            manager.shutdown()
    for a in ([] if cfg.mode in ("merged", "clustered") else axes):  # grown, literal
        def refit(th, a=a):
            ths = [th if b == a else cfg.th_of(b) for b in range(1, rec.n_axes + 1)]
            # long on arms: the refit shows its progress like the first fit
            return _fit_axis((a, Xn, tau[:, a - 1] / y_scale[a], traj, library,
                              replace(cfg, th=ths), _CallbackQueue(progress)))[1:]
        results[a], th_final[a] = settle_axis(results[a], a, Xn, tau[:, a - 1]
                                              / y_scale[a], traj, library, cfg, refit)
    if any(th_final[a] != cfg.th_of(a) for a in axes):  # the final th, stored once
        cfg = replace(cfg, th=[th_final.get(b) or cfg.th_of(b)
                               for b in range(1, rec.n_axes + 1)])
    wall = time.perf_counter() - t0
    axis_models = [AxisModel(axis=a, polyset=results[a][0], y_scale=y_scale[a],
                             y_ref=results[a][1], fit=results[a][2]) for a in axes]
    cfg_dict = {k: v for k, v in vars(cfg).items()}
    model = PwmpModel(
        features=spec, normalizer=norm, library=library, axes=axis_models,
        x_lo=lo - pad, x_hi=hi + pad, payload=payload_range, load_friction=load_friction,
        metadata={"pwmp_version": __version__, "created_unix": time.time(),
                  "python": platform.python_version(), "fit_config": cfg_dict,
                  "fit_wall_seconds": wall, "jobs": jobs,
                  "training": {"source": rec.source, "digest": recording_digest(rec),
                               "n_samples": int(X.shape[0]), "uses_qd": rec.qd is not None,
                               "n_trajectories": int(np.unique(traj).size)},
                  **fit_meta})
    # the features bounding each axis' domain (a joint that barely matters does not)
    for a, cols in zip(model.axes, axis_domain_features(model, Xn, tau)):
        a.domain_features = cols
    # held-out calibration trajectories exist only with a calibration and no folds
    cal_rows = None if cal_rec is None else training_matrix(cal_rec, spec)
    if cfg.warmup_tracking and payload_range is not None:
        model.warmup, model.metadata["warmup"] = fit_warmup(
            model, X, tau, traj, cal_rows, cfg.warmup_time_constant_s)
    elif cfg.warmup_tracking:   # recorded: why not
        model.metadata["warmup"] = {
            "tracked": False, "time_constant_s": float(cfg.warmup_time_constant_s),
            "reason": "needs a continuous payload range (a URDF, mode clustered)"}
    if calibrate is not None:
        if folds:  # η from every trajectory's out-of-fold residuals
            calibrate = partial(calibrate, candidates=out_of_fold(
                model, rec, X, tau, traj, cfg, folds, fit_model))
        elif cal_rec is not None:
            if cfg.noise_rows == "fit":   # σ(x) from the polynomial-fit rows
                calibrate = partial(calibrate, noise_data=(X, tau))
            X, tau, traj = cal_rows
            model.metadata["calibration_data"] = {
                "n_trajectories": int(np.unique(traj).size), "n_samples": int(X.shape[0]),
                "note": "trajectories held out of the polynomial fit"}
        calibrate(model, X, tau, traj)
        windows = [a.calibration.metric.window for a in model.axes
                   if a.calibration.calibrated]
        lines = data_warnings(model.metadata["training"],
                              model.metadata.get("calibration_data"), dt=spec.dt,
                              window=windows[0] if windows else cal_cfg.window)
        lines += unsettled_payload_fit(model.metadata.get("payload_fit", {}))
        if lines:
            model.metadata["data_warnings"] = lines
            warn_data(lines)
    return model


def unsettled_payload_fit(fit: dict) -> list[str]:
    """The line a payload fit that stopped on its iteration cap gets (none when its
    alternations settled): its latents may be under-determined by the data."""
    if fit.get("converged", True):
        return []
    return [f"the payload fit stopped at its {fit['max_iter']} alternating steps before "
            "its joint cost settled: its directions or tools may not be determined by "
            "this data"]
