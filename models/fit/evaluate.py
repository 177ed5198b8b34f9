"""Precision of a fitted model on a recording: Tables 1, 2 and 5 of the paper.

- percentiles of the normalised residual M_q of eq. (22) (normalised by median |y| of
  the evaluated data), for q ∈ {50, 80, 90, 95, 99};
- the trivial percentiles of eq. (6) (n_m constant polynomials), q ∈ {50, 90, 99};
  ``inf`` for n_m ≤ 1, so every axis also gets two explicit baselines on the same rows,
  normalised the same way (``baselines``): the zero predictor (e = |y|) and a single
  regressor (one ridge least-squares fit of the model's library, terms up to degree
  :data:`SINGLE_DEGREE`, on those rows: an in-sample, optimistic reference);
- MAE and MSE of e in units of the normalised torque τ / p99|τ_train|;
- sensitivity: mean e with a relative torque error of 10 % (eq. 30) over the data,
  divided by mean e without it (the paper's "+250 %" is ≈ 3.5).
"""

from __future__ import annotations

import math

import numpy as np

from pwmp.models.fit.algorithm import reference_scale
from pwmp.models.core.errors import PwmpError
from pwmp.models.core.model import PwmpModel
from pwmp.models.core.polyset import min_candidate
from pwmp.models.core.recording import Recording, trajectory_slices
from pwmp.models.core.warmup import estimate_keywords, new_estimate

PERCENTILES = (50, 80, 90, 95, 99)
TRIVIAL_PERCENTILES = (50, 90, 99)
#: the baselines reported beside every axis' percentiles (same rows, same scale)
BASELINES = ("zero", "single")
#: largest total degree of the library terms the single regressor uses
SINGLE_DEGREE = 2
#: the single regressor is fitted on at most this many of the rows (an even stride)
SINGLE_MAX_ROWS = 20000
#: ridge λ of the single regressor, relative to the mean diagonal of ΦᵀΦ
SINGLE_RIDGE = 1e-8


def trivial_percentile(q: float, y: np.ndarray, n_m: int) -> float:
    """Eq. (6): q·Δy / (2(n_m − 1)), the error of n_m constant polynomials."""
    if n_m < 2:
        return float("inf")
    return (q / 100.0) * float(np.ptp(y)) / (2.0 * (n_m - 1))


def single_regressor_residual(library, Xn: np.ndarray, y: np.ndarray,
                              degree: int = SINGLE_DEGREE,
                              max_rows: int = SINGLE_MAX_ROWS,
                              ridge: float = SINGLE_RIDGE,
                              axis: int | None = None) -> np.ndarray:
    """|y − Φ w| of one explicit regressor: a single ridge least-squares fit.

    Φ holds the terms of ``library`` (fitted) of total degree ≤ ``degree``; w minimises
    ‖y − Φw‖² + λ‖w‖² on an even stride of at most ``max_rows`` of the given rows, λ =
    ``ridge`` × mean diag(ΦᵀΦ). Returns e (n,) on every given row. One polynomial
    for all the data: what the piece-wise set of eq. (5) has to beat. ``axis``
    (1-based): only the terms the library offers that axis (``axis_terms``).
    """
    terms = np.flatnonzero(library.exponents_.sum(axis=1) <= degree)
    own = None if axis is None else library.axis_terms(axis)
    if own is not None:
        terms = np.intersect1d(terms, own)
    n = y.shape[0]
    if n == 0:
        return np.empty(0)
    step = max(1, math.ceil(n / max_rows))
    Phi = library.evaluate(Xn[::step], terms)
    A = Phi.T @ Phi
    A[np.diag_indices_from(A)] += ridge * max(float(np.trace(A)) / A.shape[0], 1e-300)
    try:
        w = np.linalg.solve(A, Phi.T @ y[::step])
    except np.linalg.LinAlgError:
        w = np.linalg.lstsq(Phi, y[::step], rcond=None)[0]
    e = np.empty(n)
    for lo in range(0, n, max_rows):
        hi = min(n, lo + max_rows)
        e[lo:hi] = np.abs(y[lo:hi] - library.evaluate(Xn[lo:hi], terms) @ w)
    return e


def baseline_scores(model: PwmpModel, Xn: np.ndarray, y: np.ndarray,
                    rows: np.ndarray, axis: int | None = None) -> dict:
    """``{"zero": {q: ...}, "single": {q: ...}, "n_samples"}``: percentiles of |e| of
    the zero predictor and of the single regressor on ``rows`` (bool mask), divided
    by median |y| of those rows like M_q of eq. (22); NaN when no row."""
    y_r = y[rows]
    if y_r.size == 0:
        nan = float("nan")
        out = {b: {str(q): nan for q in PERCENTILES} for b in BASELINES}
        return {**out, "n_samples": 0}
    y_med = reference_scale(y_r)
    errs = {"zero": np.abs(y_r),
            "single": single_regressor_residual(model.library, Xn[rows], y_r,
                                                axis=axis)}
    return {**{b: {str(q): float(np.percentile(e, q)) / y_med for q in PERCENTILES}
               for b, e in errs.items()}, "n_samples": int(y_r.size)}


def model_inputs(model: PwmpModel, rec: Recording):
    """Features and torques of the rows with complete features (the shared pipeline)."""
    if rec.n_axes != model.n_axes:
        raise PwmpError(f"recording has {rec.n_axes} axes, model expects "
                        f"{model.n_axes}")
    X, valid = model.features.transform(rec)
    return X[valid], model.features.torque(rec)[valid], valid


def axis_scores(e: np.ndarray, y: np.ndarray, n_m: int) -> dict:
    """Scores of one axis from its residual e and normalised torque y (same rows)."""
    ok = np.isfinite(e)
    e_ok, y_ok = e[ok], y[ok]
    if e_ok.size == 0:  # no polynomial (n_m = 0) or nothing in the domain
        nan = float("nan")
        return {"percentiles": {str(q): nan for q in PERCENTILES},
                "trivial": {str(q): nan for q in TRIVIAL_PERCENTILES},
                "mae": nan, "mse": nan, "coverage": 0.0, "n_samples": int(e.size)}
    y_med = reference_scale(y_ok)
    return {
        "percentiles": {str(q): float(np.percentile(e_ok, q)) / y_med
                        for q in PERCENTILES},
        "trivial": {str(q): trivial_percentile(q, y_ok, n_m) / y_med
                    for q in TRIVIAL_PERCENTILES},
        "mae": float(np.mean(e_ok)),
        "mse": float(np.mean(e_ok ** 2)),
        "coverage": float(ok.mean()),
        "n_samples": int(e.size),
    }


def held_out_alarm_rate(axis_model, cand: np.ndarray, traj: np.ndarray) -> dict:
    """Measured fraction of instants with M ≥ η on these data, beside the requested FA
    (of the rule ``eta_method``: a share of instants, or alarms per hour for ``rate``).

    Empty when the axis has no calibration. Meaningful on healthy held-out data only.
    """
    cal = axis_model.calibration
    if not cal.calibrated:
        return {}
    from pwmp.models.core.threshold import false_alarm_rate, windowed_metric_over_segments

    M = windowed_metric_over_segments(cal.metric.build,
                                      [cand[s] for s in trajectory_slices(traj)])
    return {"eta": cal.eta.eta, "eta_method": cal.eta.method, "requested_fa": cal.eta.fa,
            "false_alarm_rate": false_alarm_rate(M, cal.eta.eta)}


def evaluate(model: PwmpModel, rec: Recording, *, fault_size: float = 0.10,
             baselines: bool = True) -> dict:
    """Per-axis scores of ``model`` on ``rec``: ``{"axes": {"1": {...}, ...}}``.

    ``baselines``: add the zero predictor's and the single regressor's scores
    (:func:`baseline_scores`; needs a :class:`PwmpModel`, not any object with
    ``candidate_errors``, such as a benchmark's peer).
    """
    X, tau, valid = model_inputs(model, rec)
    traj = rec.trajectory[valid]
    # a warm-up tracked over the rows in order, as the detector would (the faulty copy
    # tracked alike: what the estimate absorbs of the fault is lost)
    def kw():
        return estimate_keywords(new_estimate(model))
    cand = model.candidate_errors(X, tau, **kw())
    faulty = model.candidate_errors(X, tau * (1.0 + fault_size), **kw())
    det = model.detection_errors(X, tau, **kw())
    if baselines:
        Xn = model.normalise(X)
        domain = model.in_training_domain(Xn) & np.isfinite(Xn).all(axis=1)
    out = {}
    for a, c, cf, d in zip(model.axes, cand, faulty, det):
        e = min_candidate(c)
        y = tau[:, a.axis - 1] / a.y_scale
        # eq. (6) compares n_m candidates; under a payload range each row has one
        # polynomial (at its estimated mass), not a min over P_0, P_1 (, P_2)
        scores = axis_scores(e, y, 1 if getattr(model, "payload", None) is not None
                             else a.n_models)
        # the rows the model is scored on; an axis without polynomial: the domain's
        if baselines:
            rows = np.isfinite(e) if np.isfinite(e).any() else domain
            scores["baselines"] = baseline_scores(model, Xn, y, rows, a.axis)
        ef = min_candidate(cf)
        both = np.isfinite(e) & np.isfinite(ef)
        base = float(np.mean(e[both])) if both.any() else float("nan")
        faulty_mean = float(np.mean(ef[both])) if both.any() else float("nan")
        if base > 0:
            scores["sensitivity"] = faulty_mean / base
        else:  # an exact model: any fault is infinitely larger than its residual
            scores["sensitivity"] = float("inf") if faulty_mean > 0 else float("nan")
        scores.update(held_out_alarm_rate(a, d, traj))
        scores.update(n_models=a.n_models, n_coeffs=a.n_coeffs,
                      fit_seconds=float("nan") if a.fit.fit_seconds is None
                      else float(a.fit.fit_seconds))
        out[str(a.axis)] = scores
    return {"axes": out}


def format_table(report: dict) -> str:
    """The evaluation report as a plain-text table (Tables 1, 2, 5 side by side), with
    the M95 of the zero predictor (``zero95``) and of the single regressor
    (``sngl95``) on the same rows."""
    head = (f"{'axis':>4} {'n_m':>4} {'coefs':>6} {'fit s':>6} "
            + " ".join(f"{'M' + str(q):>6}" for q in PERCENTILES)
            + " " + " ".join(f"{'triv' + str(q):>7}" for q in TRIVIAL_PERCENTILES)
            + f" {'zero95':>7} {'sngl95':>7}"
            + f" {'MAE':>8} {'MSE':>9} {'sens':>5} {'cover':>6}")
    lines = [head, "-" * len(head)]
    nan = float("nan")
    for axis, s in report["axes"].items():
        lines.append(
            f"{axis:>4} {s['n_models']:>4} {s['n_coeffs']:>6} {s['fit_seconds']:>6.2f} "
            + " ".join(f"{s['percentiles'][str(q)]:>6.3f}" for q in PERCENTILES) + " "
            + " ".join(f"{s['trivial'][str(q)]:>7.2f}" for q in TRIVIAL_PERCENTILES)
            + "".join(f" {s['baselines'][b]['95'] if 'baselines' in s else nan:>7.3f}"
                      for b in BASELINES)
            + f" {s['mae']:>8.4f} {s['mse']:>9.2e} {s['sensitivity']:>5.2f}"
            f" {s['coverage']:>6.3f}")
    return "\n".join(lines)
