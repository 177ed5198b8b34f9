"""Alarm timing benchmark: on/off delays and deadband chosen by measured chattering.

    python benchmarks/alarm_timing_benchmark.py [--quick] [--refit]
        [--on 0,0.1,0.2] [--off 0,1,2,3,4] [--clear 0.8,0.9,0.95]

One model with today's defaults (``fit_model(simulate(n_train, 30 s, seed=1),
FitConfig(seed=0), calibrate=calibrate_model)``, cached under ``benchmarks/out/``), η
recalibrated on ``simulate(n_cal, 30 s, seed=3)`` (``autotune.calibrate_metrics``, the
model's own CalibrationConfig). Then, for every (on_delay, off_delay, clear_ratio) of
the grid, the same windowed metric M (computed once: it does not depend on the alarm
parameters) is replayed through :class:`pwmp.models.core.detector.Detector`
(``autotune.ReplayMetric``, exact since batch ≡ stream) on

* fault episodes: ``simulate(n_ep, 30 s, seed=5)``, the paper's faults (eqs. 30-32:
  relative 0.10, friction 0.10, bias 0.12) and relative 0.05, on every axis, over the
  middle third of each trajectory (as ``detection_benchmark.py``); excited episodes only;
* healthy data: ``simulate(n_fa, 30 s, seed=4)`` (>= 2 h in the full run), false alarms =
  alarm onsets per hour;
* the demo's three faults (``pwmp demo``: relative 0.10, friction 0.10, bias 0.12 on
  axis 1, 30 s each) on ``simulate(6, 30 s, seed=2)``: the alarm intervals of
  ``pwmp detect`` (``alarm_intervals``; checked against ``detect_recording``).

The defaults are then chosen by :func:`choose` (see docs/alarm_timing.md).
--quick: smaller data and grid, for smoke-testing (< 3 min with the cached model).
"""

from __future__ import annotations

import argparse
import math
import time
from dataclasses import replace

import numpy as np
from _common import OUT, log, machine, save_json, table
from detection_benchmark import SPAN

from pwmp.cli._args import ALARM_DEFAULTS
from pwmp.cli.demo import fault_windows
from pwmp.models.core.calibration import CalibrationConfig, calibrate_model
from pwmp.models.core.detector import AlarmParams, Detector, alarm_intervals
from pwmp.models.core.modelfile import load_model, save_model
from pwmp.models.core.pipeline import detect_recording
from pwmp.models.fit import autotune as at
from pwmp.models.fit.fitting import FitConfig, ProgressPrinter, fit_model
from pwmp.models.sim.faults import inject_fault, velocity
from pwmp.models.sim.simulate import simulate

#: episode faults: the paper's (section 5.3) and λ_r = 5 %
FAULTS = at.PAPER_FAULTS + (("relative", 0.05),)
TODAY = AlarmParams(on_delay=0.0, off_delay=0.0, clear_ratio=0.8)  # before this benchmark
ONE_ONSET = 0.95     # share of detected episodes with exactly one onset
DELAY_SLACK = 0.1    # s, allowed rise of the median delay


def parse():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--quick", action="store_true")
    p.add_argument("--refit", action="store_true", help="ignore the cached model")
    p.add_argument("--on", default=None, help="on-delays, s (default 0,0.1,0.2)")
    p.add_argument("--off", default=None, help="off-delays, s (default 0,1,2,3,4)")
    p.add_argument("--clear", default=None, help="clear ratios (default 0.8,0.9,0.95)")
    p.add_argument("--n-episode-traj", type=int)
    p.add_argument("--n-fa-traj", type=int)
    return p.parse_args()


def floats(text, default):
    return tuple(float(x) for x in (text or default).split(",") if x)


# ------------------------------------------------------------------ model
def cached_model(n_train: int, refit: bool):
    """The fitted model of ``simulate(n_train, 30 s, seed=1)`` with today's FitConfig."""
    path = OUT / f"alarm_timing_model_{n_train}.pwmp"
    if path.exists() and not refit:
        model = load_model(path)
        if model.metadata.get("bench_fit_config") == repr(FitConfig(seed=0)):
            log(f"model: cached {path}")
            return model, path
        log(f"model: {path} was fitted with another FitConfig; refitting")
    t0 = time.perf_counter()
    train = simulate(n_train, 30.0, seed=1)
    model = fit_model(train, FitConfig(seed=0),
                      progress=ProgressPrinter(list(range(1, train.n_axes + 1))),
                      calibrate=calibrate_model)
    model.metadata["bench_fit_config"] = repr(FitConfig(seed=0))
    OUT.mkdir(parents=True, exist_ok=True)
    save_model(model, path)
    log(f"model: fitted in {time.perf_counter() - t0:.0f} s -> {path}")
    return load_model(path), path


# ------------------------------------------------------------------ replay
def replay(chunks, eta, params):
    """Alarm events of one detector fed precomputed ``(t, M, ind)`` chunks in turn (M
    and its in-domain mask (n, n_axes) each): the metric buffers reset between chunks,
    the alarm states carry on, as in ``detect_recording`` and ``false_alarms``."""
    n_axes = chunks[0][1].shape[1]
    t = np.concatenate([c[0] for c in chunks])
    M = np.concatenate([c[1] for c in chunks])
    ind = np.concatenate([c[2] for c in chunks])
    metrics = [None if not np.isfinite(eta[j]) else at.ReplayMetric(M[:, j], ind[:, j])
               for j in range(n_axes)]
    det = Detector(n_axes, metrics, eta, params)
    events = []
    for tc, _, _ in chunks:
        det.reset_buffers()
        events += det.update(tc, [np.empty((tc.size, 0))] * n_axes).events
    return events


def onsets_of(events, axis=None):
    return [ev.t for ev in events if getattr(ev, "kind", None) == "active"
            and (axis is None or ev.axis == axis)]


def intervals_of(events, axis, t_last):
    """(on, off) times of one axis' alarms; off = ``t_last`` if still active."""
    out, on = [], None
    for ev in events:
        if getattr(ev, "axis", None) != axis:
            continue
        if ev.kind == "active":
            on = ev.t
        elif ev.kind == "cleared" and on is not None:
            out.append((on, ev.t))
            on = None
    if on is not None:
        out.append((on, t_last))
    return out


# ------------------------------------------------------------------ data
def healthy_runs(model, cals, rec):
    """(t, M, ind) per healthy trajectory (M reset at each, as ``detect_recording``)."""
    return [(tr.t, *at.healthy_metric(cals, tr))
            for tr in at.trajectories(model, rec, with_pred=False)]


def episode_runs(model, cals, ep_rec, exc, allowance):
    """Per (trajectory, fault): t, M, ind with the fault on *every* axis at once, and the
    excited axes. The residual of axis a depends on τ_a and x only (eq. 5), so axis a's
    M is that of a single fault on axis a, and each axis' alarm state machine runs on
    its own: one detector run scores the fault on every axis."""
    dirs = at.fault_directions(ep_rec, sorted({k for k, _ in FAULTS}))
    qd = velocity(ep_rec)
    runs = []
    for tr in at.trajectories(model, ep_rec, with_pred=False):
        L = tr.rows.size
        s, e = int(SPAN[0] * L), int(SPAN[1] * L)
        for kind, size in FAULTS:
            excited = [a for a in range(1, model.n_axes + 1)
                       if np.isfinite(at.eta_of(cals[a - 1]))
                       and exc(kind, a, tr.tau[s:e, a - 1], qd[tr.rows[s:e], a - 1])]
            tau = tr.tau.copy()
            for a in excited:
                tau[s:e, a - 1] += size * dirs[(kind, a)][tr.rows[s:e]]
            cand = model.detection_errors(tr.X, tau)
            M, ind = at.healthy_metric(cals, replace(tr, tau=tau, cand=cand))
            t_end = tr.t[e] if e < L else tr.t[-1] + model.features.dt
            runs.append({"traj": tr.traj_id, "kind": kind, "size": size, "t": tr.t,
                         "M": M, "ind": ind, "excited": excited, "t0": tr.t[s],
                         "t1": t_end, "t_win": t_end + allowance})
        log(f"  episodes: trajectory {tr.traj_id} done")
    return runs


def quickstart_recording(model):
    """The demo's three faults on axis 1 (``pwmp demo``) over simulate(6, 30 s, seed=2)."""
    rec = simulate(6, 30.0, seed=2)
    span = rec.n_samples * model.features.dt
    windows = fault_windows(span)
    for kind, size, a, b in windows:
        rec = inject_fault(rec, kind, 1, size, a, b)
    return rec, windows


# ------------------------------------------------------------------ scoring
def score(params, eta, runs, healthy, hours, qs):
    """Every figure of one setting."""
    detected, delays, n_on, overrun, fault_min = 0, [], [], [], 0.0
    n_exc = 0
    for r in runs:
        ev = replay([(r["t"], r["M"], r["ind"])], eta, params)
        for a in r["excited"]:
            n_exc += 1
            on = [t for t in onsets_of(ev, a) if r["t0"] <= t < r["t_win"]]
            fault_min += (r["t_win"] - r["t0"]) / 60.0
            n_on.append(len(on))
            if not on:
                continue
            detected += 1
            delays.append(on[0] - r["t0"])
            ivs = [iv for iv in intervals_of(ev, a, r["t"][-1]) if iv[0] < r["t_win"]]
            overrun.append(max(0.0, max(off for _, off in ivs) - r["t1"]))
    fa = len(onsets_of(replay(healthy, eta, params)))
    det_on = [n for n in n_on if n > 0]
    qs_iv = alarm_intervals(replay(qs["runs"], eta, params), qs["n_rows"],
                            row_of_t=qs["row_of_t"])
    return {"on_delay": params.on_delay, "off_delay": params.off_delay,
            "clear_ratio": params.clear_ratio, "episodes": n_exc,
            "detection_rate": detected / n_exc if n_exc else math.nan,
            "median_delay": float(np.median(delays)) if delays else math.nan,
            "onsets_mean": float(np.mean(det_on)) if det_on else math.nan,
            "onsets_max": int(max(det_on, default=0)),
            "one_onset": (sum(1 for n in det_on if n == 1) / len(det_on)
                          if det_on else math.nan),
            "onsets_per_min": sum(n_on) / fault_min if fault_min else math.nan,
            "fa_onsets": fa, "fa_per_hour": fa / hours,
            "overrun_median": float(np.median(overrun)) if overrun else math.nan,
            "overrun_max": float(max(overrun, default=math.nan)),
            "quickstart_intervals": len(qs_iv),
            "quickstart_axis1": sum(1 for iv in qs_iv if iv["axis"] == 1),
            "_qs_alarms": qs_iv}


def qualifies(r, baseline) -> bool:
    """One setting's figures ``r`` against the baseline's: one onset in >= ONE_ONSET of
    the detected episodes, a detection rate not below the baseline's, a median delay at
    most DELAY_SLACK above it and no more false alarms (NaN delays, no detection at
    all, compare equal)."""
    def no_later(a, b):
        return (math.isnan(a) and math.isnan(b)) or a <= b + DELAY_SLACK + 1e-12
    return ((math.isnan(r["one_onset"]) or r["one_onset"] >= ONE_ONSET)
            and r["detection_rate"] >= baseline["detection_rate"] - 1e-12
            and no_later(r["median_delay"], baseline["median_delay"])
            and r["fa_onsets"] <= baseline["fa_onsets"])


def choose(rows, baseline, also=lambda r: True):
    """The defaults by measurement: every setting that :func:`qualifies` (and passes
    ``also``, e.g. the zoo's development robots); of those the shortest off-delay (the
    least hold that does the job), then the most single-onset episodes, the shortest
    median overrun (alarm time after the fault ends), the shortest on-delay and the
    lowest clear ratio. None if no setting passes."""
    ok = [r for r in rows if qualifies(r, baseline) and also(r)]
    return min(ok, key=lambda r: (r["off_delay"], -round(r["one_onset"], 9),
                                  round(r["overrun_median"], 6), r["on_delay"],
                                  r["clear_ratio"]), default=None)


HEAD = ["on s", "off s", "clear", "det %", "delay s", "onsets/ep", "max", "1 onset %",
        "onsets/min", "FA/h", "overrun s", "max", "quick-start"]


def row_cells(r, mark=""):
    return [f"{r['on_delay']:g}", f"{r['off_delay']:g}", f"{r['clear_ratio']:g}",
            f"{100 * r['detection_rate']:.1f}", f"{r['median_delay']:.2f}",
            f"{r['onsets_mean']:.2f}", r["onsets_max"], f"{100 * r['one_onset']:.0f}",
            f"{r['onsets_per_min']:.2f}", f"{r['fa_per_hour']:.2f}",
            f"{r['overrun_median']:.2f}", f"{r['overrun_max']:.2f}",
            f"{r['quickstart_intervals']}{mark}"]


def plot(rows, path, chosen):
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(1, 2, figsize=(11, 4.2))
    ons = sorted({r["on_delay"] for r in rows})
    clears = sorted({r["clear_ratio"] for r in rows})
    styles = ["-", "--", ":", "-."]
    for i, on in enumerate(ons):
        for j, cr in enumerate(clears):
            rs = sorted((r for r in rows if r["on_delay"] == on and r["clear_ratio"] == cr),
                        key=lambda r: r["off_delay"])
            x = [r["off_delay"] for r in rs]
            kw = dict(ls=styles[i % 4], color=f"C{j}", marker="o", ms=3,
                      label=f"on {on:g} s, clear {cr:g}")
            ax[0].plot(x, [r["onsets_mean"] for r in rs], **kw)
            ax[1].plot(x, [r["median_delay"] for r in rs], **kw)
    for a, name in ((ax[0], "onsets_mean"), (ax[1], "median_delay")):
        if chosen:
            a.plot([chosen["off_delay"]], [chosen[name]], "k*", ms=12, label="chosen")
        a.set_xlabel("off_delay (s)")
        a.grid(alpha=0.3)
    ax[0].axhline(1.0, color="grey", lw=0.8)
    ax[0].set_ylabel("alarm onsets per detected fault episode (mean)")
    ax[1].set_ylabel("median detection delay (s)")
    ax[1].legend(fontsize=7)
    fig.suptitle("alarm timing (benchmarks/alarm_timing_benchmark.py)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    log(f"wrote {path}")


# ------------------------------------------------------------------ main
def main():
    args = parse()
    quick = args.quick
    tag = "_quick" if quick else ""
    ons = floats(args.on, "0,0.1" if quick else "0,0.1,0.2")
    offs = floats(args.off, "0,1,3" if quick else "0,1,2,3,4")
    clears = floats(args.clear, "0.8,0.95" if quick else "0.8,0.9,0.95")
    grid = [AlarmParams(on_delay=a, off_delay=b, clear_ratio=c)
            for a in ons for b in offs for c in clears]
    if TODAY not in grid:
        grid.insert(0, TODAY)
    n_train, n_cal = (12, 6) if quick else (20, 20)
    n_ep = args.n_episode_traj or (3 if quick else 10)
    n_fa = args.n_fa_traj or (24 if quick else 240)
    t_start = time.perf_counter()

    model, model_path = cached_model(n_train, args.refit)
    cal_cfg = CalibrationConfig(**model.metadata["fit_config"].get("calibration", {})
                                ).resolved(model.features.dt)
    cal = simulate(n_cal, 30.0, seed=3)
    cals = at.calibrate_metrics(model, cal, [cal_cfg.metric], cal_cfg)[cal_cfg.metric]
    for a, c in zip(model.axes, cals):
        a.calibration = c
    eta = at.etas(cals)
    dt = model.features.dt
    allowance = cal_cfg.window * dt
    log(f"calibrated on simulate({n_cal}, 30 s, seed=3): eta {np.round(eta, 4).tolist()}")

    log(f"healthy: simulate({n_fa}, 30 s, seed=4) ...")
    fa_rec = simulate(n_fa, 30.0, seed=4)
    healthy = healthy_runs(model, cals, fa_rec)
    hours = sum(t.size for t, _, _ in healthy) * dt / 3600.0
    del fa_rec
    log(f"healthy: {hours:.2f} h of feature rows ({time.perf_counter() - t_start:.0f} s)")

    log(f"episodes: simulate({n_ep}, 30 s, seed=5) ...")
    ep_rec = simulate(n_ep, 30.0, seed=5)
    runs = episode_runs(model, cals, ep_rec, at.Excitation(cal), allowance)

    qs_rec, windows = quickstart_recording(model)
    qs_runs = healthy_runs(model, cals, qs_rec)
    qs = {"runs": qs_runs, "n_rows": qs_rec.n_samples,
          "row_of_t": lambda t: int(round(t / dt))}
    log(f"data ready ({time.perf_counter() - t_start:.0f} s); {len(grid)} settings")

    rows = []
    for i, p in enumerate(grid):
        rows.append(score(p, eta, runs, healthy, hours, qs))
        log(f"  [{i + 1}/{len(grid)}] on {p.on_delay:g} off {p.off_delay:g} clear "
            f"{p.clear_ratio:g}: det {100 * rows[-1]['detection_rate']:.1f} %, onsets/ep "
            f"{rows[-1]['onsets_mean']:.2f}, quick-start {rows[-1]['quickstart_intervals']}")
    baseline = next(r for r in rows if AlarmParams(
        on_delay=r["on_delay"], off_delay=r["off_delay"],
        clear_ratio=r["clear_ratio"]) == TODAY)
    chosen = choose(rows, baseline)

    # the replay is `pwmp detect`'s own path: check it on the quick-start recording
    check = {}
    for name, r in (("today", baseline), ("chosen", chosen)):
        if r is None:
            continue
        p = AlarmParams(on_delay=r["on_delay"], off_delay=r["off_delay"],
                        clear_ratio=r["clear_ratio"])
        report, *_ = detect_recording(model, qs_rec, p)
        mine = [{k: iv[k] for k in ("axis", "start", "end")} for iv in r["_qs_alarms"]]
        theirs = [{k: iv[k] for k in ("axis", "start", "end")} for iv in report["alarms"]]
        check[name] = mine == theirs
        if not check[name]:
            raise SystemExit(f"alarm timing benchmark: the replay disagrees with "
                             f"detect_recording for {p}")

    n_exc = baseline["episodes"]
    where = ", ".join(f"{k} {s:g} {a:g}-{b:g} s" for k, s, a, b in windows)
    lines = [
        f"alarm timing benchmark{' (quick)' if quick else ''}: model {model_path.name} "
        f"(fit_model(simulate({n_train}, 30 s, seed=1), FitConfig(seed=0)), n_m "
        f"{[a.n_models for a in model.axes]}); metric {cal_cfg.metric} T={cal_cfg.window} "
        f"({allowance:g} s), eta of eq. (2) FA={cal_cfg.fa:g} r={cal_cfg.r} on "
        f"simulate({n_cal}, 30 s, seed=3)",
        f"episodes: simulate({n_ep}, 30 s, seed=5), faults "
        + ", ".join(f"{k} {s:g}" for k, s in FAULTS)
        + f" on every axis over the middle third (10 s), {n_exc} excited episodes; "
        f"detected = onset of the faulty axis in [fault start, fault end + {allowance:g} s)",
        f"healthy: simulate({n_fa}, 30 s, seed=4), {hours:.2f} h; quick-start: the demo's "
        f"faults on axis 1 ({where}) over simulate(6, 30 s, seed=2), alarm intervals of "
        f"pwmp detect (replay == detect_recording: {check})",
        "columns: det % of excited episodes; median delay (fault start -> first onset); "
        "onsets per detected episode (mean, max) and % with exactly one; onsets per "
        "minute of fault window (all excited episodes); false alarms per hour (onsets, "
        "healthy); overrun = last clear of the episode's alarms - fault end (median, max); "
        "quick-start alarm intervals",
        "",
        table(HEAD, [row_cells(r, " <- chosen" if r is chosen else
                               " <- today" if r is baseline else "") for r in rows]),
        "",
        f"rule: one onset in >= {100 * ONE_ONSET:.0f} % of detected episodes, detection "
        f"rate >= today's ({100 * baseline['detection_rate']:.1f} %), median delay <= "
        f"today's + {DELAY_SLACK:g} s ({baseline['median_delay']:.2f} s), false alarms "
        f"<= today's ({baseline['fa_onsets']}); then the shortest off-delay, the most "
        "single onsets, the shortest median overrun, on-delay, lowest clear ratio",
        ("chosen: none of the grid passes" if chosen is None else
         f"chosen: on_delay {chosen['on_delay']:g} s, off_delay {chosen['off_delay']:g} s, "
         f"clear_ratio {chosen['clear_ratio']:g} (pwmp detect's defaults, "
         f"pwmp.cli._args.ALARM_DEFAULTS: on_delay {ALARM_DEFAULTS.on_delay:g} s, "
         f"off_delay {ALARM_DEFAULTS.off_delay:g} s, clear_ratio "
         f"{ALARM_DEFAULTS.clear_ratio:g})"),
    ]
    wall = time.perf_counter() - t_start
    lines.append(f"wall time {wall:.0f} s")
    text = "\n".join(lines)
    print(text, flush=True)
    for r in rows:
        r["quickstart_alarms"] = r.pop("_qs_alarms")
    save_json(f"alarm_timing{tag}.json", {
        "machine": machine(), "args": vars(args), "model": model_path.name,
        "n_models": [a.n_models for a in model.axes], "eta": eta.tolist(),
        "data": {"train": n_train, "calibration": n_cal, "episodes": n_ep,
                 "healthy": n_fa, "healthy_hours": hours, "faults": FAULTS,
                 "quickstart_faults": windows},
        "rule": {"one_onset": ONE_ONSET, "delay_slack": DELAY_SLACK},
        "rows": rows, "today": {k: baseline[k] for k in ("on_delay", "off_delay",
                                                         "clear_ratio")},
        "chosen": None if chosen is None else {
            k: chosen[k] for k in ("on_delay", "off_delay", "clear_ratio")},
        "check_detect_recording": check, "wall_seconds": wall, "text": text})
    (OUT / f"alarm_timing{tag}.txt").write_text(text + "\n")
    plot(rows, OUT / f"alarm_timing{tag}.png", chosen)


if __name__ == "__main__":
    main()
