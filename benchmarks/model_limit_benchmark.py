"""Is the fitted model's gap to the oracle in the features, the payload estimate or the
model itself? (issue 12)

    python benchmarks/model_limit_benchmark.py [--robots ur5-1,panda-1,panda-3,ur5-5,panda-2]
        [--tag T]

On the two-tool development arms the default's healthy M is 3–13 times the oracle's on
some axes (``residual_budget_benchmark.py``). Per DEVELOPMENT arm (never a held-out one),
the zoo's fit recording (``zoo_dev_fit``, the product's defaults: load friction on) is
fitted four ways and each scored on the first chunk of the zoo's healthy false-alarm
recordings (20 trajectories, no warm-up tracking: every variant alike) against the
oracle on the same x (min over the trajectory's contexts):

- **features**: the default on its features, over the oracle on them;
- **exact x**: the default fitted and scored on the simulator's exact (q, q̇, q̈) of
  the same rows (``ExactRows``: no derivative, quantisation or jitter error left in x),
  over the oracle on the exact x: what the model leaves with perfect features;
- **exact x, 2 directions**: the same with ``payload_directions`` 2 (a tool's second
  direction of the last link's parameters, docs/modelling.md §2h);
- **segment mass**: the features' model with the per-row payload estimate m̂ of
  :class:`~pwmp.models.core.payload.PayloadRange` replaced by one m̂ per segment of
  constant (payload, tool), the segments known from the simulator: what a payload
  estimate that does not follow each row's noise would gain;
- **2 directions**: the default with ``payload_directions`` 2 on the features, each row
  estimating (m̂, ŝ) as the product does;
- **2 directions, s slow**: that model with ŝ not estimated per row but tracked by a
  forgetting-factor least squares of time constant :data:`SLOW_S` over the rows before
  (m̂ per row given ŝ): a tool's coordinate, constant for tens of seconds, that would
  absorb less of a fault (not in the product).

Per axis the ratio of the RMS over windows of the moving mean M (eq. 1, |·| / y_scale,
T = ``CalibrationConfig().window``), and of its 99.9th percentile, to the oracle's.
Output benchmarks/out/model_limit{tag}.{md,json}.
"""

from __future__ import annotations

import dataclasses
import time

import numpy as np
from _common import log
from pwmp.models.core.calibration import calibrate_model
from pwmp.models.core.records import CalibrationConfig
from pwmp.models.fit.fitting import FitConfig, fit_model
from pwmp.models.sim.oracle import OracleModel
from zoo_dev_fit import (PRODUCT_FIT, development_fit, diagnostic_main,
                         false_alarm_chunk, min_errors, moving_mean, ratio_table,
                         signed_parts)

VARIANTS = ("features", "exact x", "exact x, 2 directions", "segment mass", "2 directions",
            "2 directions, s slow")
#: time constant (s) of the slowly tracked second coordinate (``slow_second_errors``)
SLOW_S = 10.0


class ExactRows:
    """A feature stencil giving the simulator's exact x of any recording made of whole
    trajectories of ``rec`` (whose exact motion is ``truth``), on the rows ``base``
    keeps (its ``valid`` mask); every other attribute is ``base``'s."""

    def __init__(self, base, rec, truth):
        self.base, self._traj, self._t = base, rec.trajectory, rec.t
        self._X = np.hstack([truth.q, truth.qd, truth.qdd])

    def transform(self, sub):
        rows = np.isin(self._traj, np.unique(sub.trajectory))
        if rows.sum() != sub.n_samples or not np.array_equal(self._t[rows], sub.t):
            raise SystemExit("model_limit_benchmark: a recording that is not whole "
                             "trajectories of the fit recording")
        return self._X[rows], self.base.transform(sub)[1]

    def torque(self, sub):
        return sub.tau

    def __getattr__(self, name):
        if name == "base":   # not set yet (copy, pickle): no recursion
            raise AttributeError(name)
        return getattr(self.base, name)


def exact_fit(cfg: FitConfig, rec, truth, **overrides):
    """The fit of ``cfg`` (with ``overrides``) on the exact x of ``rec``."""
    class ExactMotion(FitConfig):
        def feature_spec(self, n_axes, dt, rec_=None):
            return ExactRows(FitConfig.feature_spec(self, n_axes, dt, rec_), rec, truth)
    fields = {f.name: getattr(cfg, f.name) for f in dataclasses.fields(cfg)}
    return fit_model(rec, ExactMotion(**(fields | overrides)), calibrate=calibrate_model)


def segment_mass_errors(model, X, tau, segments):
    """e (n, A) of ``model`` with m̂ pooled over each value of ``segments`` (one label
    per row): the weighted least squares of :meth:`PayloadRange.mass` over the rows of
    the segment, clipped to the trained range."""
    payload = model.payload
    d0, d1 = signed_parts(model, X, tau)[:2]
    g = d0 - d1
    ok = np.isfinite(d0) & np.isfinite(g)
    w = np.asarray(payload.weights)
    rg = np.where(ok, d0 * g, 0.0) @ w
    gg = np.where(ok, g * g, 0.0) @ w
    m = np.empty(d0.shape[0])
    for s in np.unique(segments):
        i = segments == s
        m[i] = np.clip(rg[i].sum() / max(gg[i].sum(), 1e-300), payload.lo, payload.hi)
    return np.abs(d0 - m[:, None] * g)


def slow_second_errors(model, X, tau, time_constant_s, state=None):
    """e (n, A) of a two-direction model with the second coordinate tracked over the
    rows: before each row ŝ = clip(Σ λ^k Σ_a w_a r'_a g2_a / Σ λ^k Σ_a w_a g2_a²) over
    the rows before it (r' = y − P_0 − m̂·g, λ = exp(−dt/τ)), then m̂ per row given ŝ
    (the weighted least squares of :meth:`PayloadRange.mass`), clipped to the range.
    ``state`` (a dict, updated in place) carries ŝ and its sums from one call to the
    next (consecutive trajectories: the tool stays on)."""
    p = model.payload
    d0, d1, d2 = signed_parts(model, X, tau)
    g, g2 = d0 - d1, d0 - d2
    w, lam = np.asarray(p.weights), np.exp(-model.features.dt / time_constant_s)
    ok = np.isfinite(d0) & np.isfinite(g) & np.isfinite(g2)
    r0, ga, ha = (np.where(ok, v, 0.0) for v in (d0, g, g2))
    state = {} if state is None else state
    (s_lo, s_hi) = p.second
    s, num, den = (state.get(k, v) for k, v in (("s", 0.5 * (s_lo + s_hi)), ("num", 0.0),
                                                 ("den", 0.0)))
    e = np.empty_like(d0)
    for i in range(d0.shape[0]):
        gg = float(w @ ga[i] ** 2)
        m = (np.clip(float(w @ ((r0[i] - s * ha[i]) * ga[i])) / gg, p.lo, p.hi)
             if gg > 0 else p.lo)
        e[i] = np.abs(d0[i] - m * g[i] - s * g2[i])
        num = lam * num + float(w @ ((r0[i] - m * ga[i]) * ha[i]))
        den = lam * den + float(w @ ha[i] ** 2)
        if den > 0:
            s = float(np.clip(num / den, s_lo, s_hi))
    state.update(s=s, num=num, den=den)
    return e


def run_robot(name, motion, args):
    t0 = time.perf_counter()
    bot, rec, truth, model, cfg = development_fit(name, motion, args.cache, **PRODUCT_FIT)
    if model.payload is None or model.payload.n_directions != 1:
        raise SystemExit(f"model_limit_benchmark: {name} is not fitted with a payload "
                         "range of one direction")
    exact = exact_fit(cfg, rec, truth)
    exact2 = exact_fit(cfg, rec, truth, payload_directions=2)
    two = development_fit(name, motion, args.cache, **PRODUCT_FIT, payload_directions=2)[3]
    frec, ftruth = false_alarm_chunk(bot, motion, 0, args.cache)
    T = CalibrationConfig().resolved(model.features.dt).window
    scale = np.array([a.y_scale for a in model.axes])
    def in_units(m):   # e of another fit in this model's y_scale units
        return np.array([a.y_scale for a in m.axes]) / scale
    exact_x = ExactRows(model.features, frec, ftruth)
    M = {k: [] for k in (*VARIANTS, "oracle", "oracle-x")}
    slow = {}   # the slow coordinate's state, over the chunk's trajectories in order
    for k in frec.trajectory_ids():
        sub = frec.select_trajectories([k])
        X, valid = model.features.transform(sub)
        X, tau, Xe = X[valid], sub.tau[valid], exact_x.transform(sub)[0][valid]
        rows = np.flatnonzero(ftruth.trajectory == k)[valid]
        seg = np.unique(np.column_stack([ftruth.payload_kg[rows], ftruth.tool[rows]]),
                        axis=0, return_inverse=True)[1].ravel()
        oracle = OracleModel(model.features, scale, robot=bot,
                             payloads=bot.contexts(ftruth, k))
        for key, e in (("features", min_errors(model, X, tau)),
                       ("exact x", min_errors(exact, Xe, tau) * in_units(exact)),
                       ("exact x, 2 directions", min_errors(exact2, Xe, tau) * in_units(exact2)),
                       ("segment mass", segment_mass_errors(model, X, tau, seg)),
                       ("2 directions", min_errors(two, X, tau) * in_units(two)),
                       ("2 directions, s slow",
                        slow_second_errors(two, X, tau, SLOW_S, slow) * in_units(two)),
                       ("oracle", oracle.residuals(X, tau)),
                       ("oracle-x", oracle.residuals(Xe, tau))):
            M[key].append(moving_mean(e, T))
    M = {k: np.vstack(v) for k, v in M.items()}
    rms = {k: np.sqrt(np.mean(v ** 2, axis=0)) for k, v in M.items()}
    tail = {k: np.percentile(v, 99.9, axis=0) for k, v in M.items()}
    ref = {"features": "oracle", "exact x": "oracle-x", "exact x, 2 directions": "oracle-x",
           "segment mass": "oracle", "2 directions": "oracle",
           "2 directions, s slow": "oracle"}
    out = {"robot": name, "rate_hz": bot.rate_hz, "n_tools": getattr(bot, "n_tools", 1),
           "window": T, "rms_ratio": {}, "tail_ratio": {},
           "second_gain": exact2.metadata.get("payload_fit", {}).get("second_gain"),
           "wall_s": 0.0}
    for v in VARIANTS:
        out["rms_ratio"][v] = (rms[v] / rms[ref[v]]).tolist()
        out["tail_ratio"][v] = (tail[v] / tail[ref[v]]).tolist()
    out["wall_s"] = time.perf_counter() - t0
    log(f"== {name}: " + "; ".join(f"{v} {np.mean(out['rms_ratio'][v]):.2f}"
                                  for v in VARIANTS))
    return out


def report(results, cmd):
    lines = [f"`{cmd}`", "",
             "RMS over windows of the moving mean M per axis over the oracle's on the same "
             "x (features: the oracle on the features; exact x: on the exact motion), 20 "
             "healthy trajectories per arm; the mean over the axes in brackets.", "",
             *ratio_table(results, "arm (Hz, tools)", "rms_ratio", VARIANTS),
             "", "The same for the 99.9th percentile of M (what sets η):", "",
             *ratio_table(results, "arm", "tail_ratio", VARIANTS, lambda r: r["robot"])]
    return "\n".join(lines) + "\n"


def main():
    diagnostic_main(__doc__, "model_limit_benchmark.py", "model_limit",
                    "ur5-1,panda-1,panda-3,ur5-5,panda-2", run_robot, report)


if __name__ == "__main__":
    main()
