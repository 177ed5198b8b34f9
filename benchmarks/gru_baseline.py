"""GRU baselines of section 5.1 (Tables 3-5) against the polynomial residuals.

    python benchmarks/gru_baseline.py [--budget SECONDS] [--quick]

The paper's DNN: two GRU layers (eqs. 24-27) and a dense head predicting, per torque,
a mean and a log-variance; Gaussian negative log-likelihood (torch.nn.GaussianNLLLoss),
Adam from lr 1e-4 with an exponentially decreasing rate (ExponentialLR, per epoch),
batches of 64, an 80/20 split of the training trajectories, early stopping on a small
validation set taken from the held-out 20 %. Configurations seq_len in {1, 128} x
hidden_dim in {32, 128} (Table 3).

Fair-comparison rule: every configuration trains for the same wall-clock budget
(--budget s, default 600) on the same machine (2 CPU cores, torch.set_num_threads(2),
no GPU), or until early stopping / 200 epochs, whichever comes first; the epochs
reached are printed. Seeds are fixed. Timings are noisy when other jobs share the
machine: the load average and the process CPU time are logged beside the wall time.

Inputs are the project's own features x = (q, q̇, q̈) (FeatureSpec.transform, the
FitConfig defaults), normalised by a Normalizer fitted on the training recording;
targets τ / p99|τ_train| per axis, as the polynomial models. Sequences never cross a
trajectory boundary.

seq_len. A window of seq_len consecutive samples is fed to the GRU from a zero hidden
state, and the head predicts the torque at *every* step of the window (loss averaged
over all steps), so step k of a window predicts τ from the last k+1 samples. At test
time each trajectory is cut into windows of seq_len with a stride of seq_len/2 and
every sample takes its prediction from the window in which it has a context of at
least seq_len/2 samples (the first samples of a trajectory: all the context there is).
seq_len = 1 is the static map x(t) -> τ(t), the input of eq. (7).

Data: simulated train simulate(20, 30 s, seed=1), test simulate(60, 30 s, seed=2);
Schunk LWA 4P (../shared/data/schunk_lwa4p.csv.gz, skipped with a note if absent):
first 20 trajectories train, the rest test. Polynomial models at th in {0.1, 0.2, 0.3}
from fit_model(train, FitConfig(th, degree=3, seed=0)), scored with evaluate(). Both
scored on the same test rows with pwmp.models.fit.evaluate.axis_scores (n_m = 1 for the GRU).

Detection: the best GRU (lowest mean test M95 over the axes) as an explicit residual
generator e = |τ − τ̂| (normalised), a moving mean over 500 samples (eq. 1, windows
reset at each trajectory) and η of eq. (2) (fa = 0.01, r = 2) calibrated on the last
25 % of the training trajectories; faults of section 5.3 (relative 0.10, friction 0.1,
bias 0.12) injected on axis 1, then on axis 2, in three separate 30 s intervals of the
test recording. The same rule is applied to a polynomial model (th 0.3) fitted
with calibration on the same held-out 25 % (fit_model(..., calibrate=calibrate_model)).

--quick: a per-configuration budget of 2 s and tiny subsets (whole run ~20-60 s);
a smoke test only. Outputs (benchmarks/out/, prefix gru_): gru_baseline[_quick].json,
gru_m95_<data>[_quick].png, gru_curves_<data>[_quick].png.
"""

from __future__ import annotations

import argparse
import os
import time
from functools import partial

import numpy as np
from _common import OUT, load_schunk, log, machine, save_json, table

from pwmp.models.fit.evaluate import PERCENTILES, axis_scores, evaluate
from pwmp.models.sim.faults import fault_rows, inject_fault
from pwmp.models.core.features import FeatureSpec, Normalizer
from pwmp.models.core.errors import PwmpError
from pwmp.models.fit.fitting import FitConfig, fit_model
from pwmp.models.core.metrics import make_metric
from pwmp.models.core.recording import Recording, median_dt, trajectory_slices
from pwmp.models.sim.simulate import simulate
from pwmp.models.core.threshold import eta_eq2, false_alarm_rate, windowed_metric_over_segments

CONFIGS = [(1, 32), (1, 128), (128, 32), (128, 128)]  # (seq_len, hidden_dim)
THS = (0.1, 0.2, 0.3)
DETECT_THS = (0.3,)  # th 0.1 too in the paper; its evaluation costs minutes here
FAULTS = (("relative", 0.10), ("friction", 0.1), ("bias", 0.12))
FAULT_AXES = (1, 2)
FAULT_SECONDS = 30.0
WINDOW = 500
FA, R = 0.01, 2
BATCH = 64
LR0 = 1e-4
LR_GAMMA = 0.98       # per epoch
MAX_EPOCHS = 200
PATIENCE = 8          # epochs without validation improvement
VAL_TARGETS = 16384   # target samples in the validation set (from the held-out 20 %)


def load_avg() -> float:
    try:
        return float(os.getloadavg()[0])
    except OSError:
        return float("nan")


# ---------------------------------------------------------------- data pipeline
class Prepared:
    """Normalised features and torques of a recording, per trajectory (valid rows)."""

    def __init__(self, rec: Recording, spec: FeatureSpec, norm: Normalizer,
                 y_scale: np.ndarray):
        X, valid = spec.transform(rec)
        self.valid = valid
        self.rows = np.flatnonzero(valid)            # recording rows of the valid rows
        self.X = X[valid]                            # raw features (for polynomials)
        self.tau = rec.tau[valid]
        self.traj = rec.trajectory[valid]
        self.Xn = norm.transform(self.X).astype(np.float32)
        self.Y = (self.tau / y_scale).astype(np.float32)
        self.segs = [(s.start, s.stop) for s in trajectory_slices(self.traj)]


def prepare(train: Recording, test: Recording):
    """Feature spec, normaliser and torque scales fitted on the training recording."""
    cfg = FitConfig()
    spec = cfg.feature_spec(train.n_axes, median_dt(train), train)
    X, valid = spec.transform(train)
    norm = Normalizer().fit(X[valid])
    s = np.percentile(np.abs(train.tau[valid]), 99, axis=0)
    y_scale = np.where(s > 0, s, 1.0)
    return spec, norm, y_scale, Prepared(train, spec, norm, y_scale), \
        Prepared(test, spec, norm, y_scale)


def split_segments(segs, frac=0.2):
    """80/20 split by trajectory: the last 20 % of the trajectories are held out."""
    n_hold = max(1, round(frac * len(segs)))
    return segs[:-n_hold], segs[-n_hold:]


def window_starts(segs, L, rng=None):
    """Start rows of non-overlapping length-L windows inside each segment.

    With ``rng`` each segment gets a random offset in [0, L) (a new tiling per epoch).
    """
    out = []
    for a, b in segs:
        n = b - a
        if n < L:
            continue
        off = int(rng.integers(0, min(L, n - L + 1))) if (rng is not None and L > 1) \
            else 0
        out.append(np.arange(a + off, b - L + 1, L))
    return np.concatenate(out) if out else np.zeros(0, dtype=np.int64)


# ------------------------------------------------------------------------ model
def build_model(n_in, n_out, hidden):
    import torch
    from torch import nn

    class GRUNet(nn.Module):
        """Two GRU layers (eqs. 24-27) and a dense head: mean and log-variance."""

        def __init__(self):
            super().__init__()
            self.n_out = n_out
            self.gru = nn.GRU(n_in, hidden, num_layers=2, batch_first=True)
            self.head = nn.Linear(hidden, 2 * n_out)

        def forward(self, x):
            h, _ = self.gru(x)
            out = self.head(h)
            mean = out[..., :self.n_out]
            logvar = torch.clamp(out[..., self.n_out:], -14.0, 6.0)
            return mean, logvar

    return GRUNet()


def n_params(model) -> int:
    return int(sum(p.numel() for p in model.parameters() if p.requires_grad))


def gather(arr, starts, L):
    idx = starts[:, None] + np.arange(L)[None, :]
    return arr[idx]


def nll_of(model, loss_fn, Xn, Y, starts, L, chunk=256):
    import torch

    tot, n = 0.0, 0
    with torch.no_grad():
        for i in range(0, starts.size, chunk):
            s = starts[i:i + chunk]
            xb = torch.from_numpy(gather(Xn, s, L))
            yb = torch.from_numpy(gather(Y, s, L))
            mean, logvar = model(xb)
            tot += float(loss_fn(mean, yb, torch.exp(logvar))) * s.size
            n += s.size
    return tot / max(n, 1)


def train_gru(prep: Prepared, seq_len: int, hidden: int, budget: float, seed: int = 0):
    """Train one configuration for at most ``budget`` wall seconds; returns a dict."""
    import torch

    torch.manual_seed(seed)
    rng = np.random.default_rng(seed)
    L = seq_len
    tr_segs, ho_segs = split_segments(prep.segs)
    ho_starts = window_starts(ho_segs, L)
    n_val = max(1, min(ho_starts.size, VAL_TARGETS // L))
    val_starts = np.sort(rng.choice(ho_starts, size=n_val, replace=False))
    model = build_model(prep.Xn.shape[1], prep.Y.shape[1], hidden)
    opt = torch.optim.Adam(model.parameters(), lr=LR0)
    sched = torch.optim.lr_scheduler.ExponentialLR(opt, gamma=LR_GAMMA)
    loss_fn = torch.nn.GaussianNLLLoss()
    curve = []
    best, best_state, best_epoch, bad = float("inf"), None, 0, 0
    epoch, batches, stop = 0, 0, "budget"
    load0 = load_avg()
    cpu0 = time.process_time()
    t0 = time.perf_counter()
    val0 = nll_of(model, loss_fn, prep.Xn, prep.Y, val_starts, L)
    curve.append({"epoch": 0.0, "t": 0.0, "train_nll": None, "val_nll": val0,
                  "lr": LR0})
    out_of_time = False
    while epoch < MAX_EPOCHS and not out_of_time:
        starts = window_starts(tr_segs, L, rng)
        starts = starts[rng.permutation(starts.size)]
        n_b = int(np.ceil(starts.size / BATCH))
        run, seen = 0.0, 0
        model.train()
        for b in range(n_b):
            s = starts[b * BATCH:(b + 1) * BATCH]
            xb = torch.from_numpy(gather(prep.Xn, s, L))
            yb = torch.from_numpy(gather(prep.Y, s, L))
            mean, logvar = model(xb)
            loss = loss_fn(mean, yb, torch.exp(logvar))
            opt.zero_grad()
            loss.backward()
            opt.step()
            run += loss.item() * s.size
            seen += s.size
            batches += 1
            if time.perf_counter() - t0 >= budget:
                out_of_time = True
                break
        frac = (b + 1) / n_b
        epoch_f = epoch + frac
        if frac >= 1.0:
            epoch += 1
            sched.step()
        model.eval()
        val = nll_of(model, loss_fn, prep.Xn, prep.Y, val_starts, L)
        curve.append({"epoch": epoch_f, "t": time.perf_counter() - t0,
                      "train_nll": run / max(seen, 1), "val_nll": val,
                      "lr": opt.param_groups[0]["lr"]})
        log(f"    epoch {epoch_f:7.2f}  t {curve[-1]['t']:6.1f} s  train NLL "
            f"{curve[-1]['train_nll']:8.4f}  val NLL {val:8.4f}")
        if val < best:
            best, best_epoch, bad = val, epoch_f, 0
            best_state = {k: v.detach().clone() for k, v in model.state_dict().items()}
        else:
            bad += 1
            if bad >= PATIENCE:
                stop = "early stopping"
                break
    else:
        if not out_of_time:
            stop = f"{MAX_EPOCHS} epochs"
    wall = time.perf_counter() - t0
    if best_state is not None:
        model.load_state_dict(best_state)
    model.eval()
    return {"model": model, "seq_len": L, "hidden": hidden,
            "n_params": n_params(model), "train_seconds": wall,
            "cpu_seconds": time.process_time() - cpu0, "load_start": load0,
            "load_end": load_avg(), "epochs": curve[-1]["epoch"], "batches": batches,
            "best_epoch": best_epoch, "best_val_nll": best, "stop": stop,
            "n_train_traj": len(tr_segs), "n_heldout_traj": len(ho_segs),
            "n_val_windows": int(val_starts.size), "curve": curve}


def predict(model, prep: Prepared, L: int, chunk_rows=65536):
    """Mean torque prediction of every valid row (normalised), (n, N)."""
    import torch

    n, N = prep.Y.shape
    out = np.full((n, N), np.nan, dtype=np.float32)
    with torch.no_grad():
        if L == 1:
            for i in range(0, n, chunk_rows):
                xb = torch.from_numpy(prep.Xn[i:i + chunk_rows, None, :])
                out[i:i + chunk_rows] = model(xb)[0][:, 0, :].numpy()
            return out
        s = L // 2
        starts, keep_from = [], []
        for a, b in prep.segs:
            m = b - a
            if m < L:  # a trajectory shorter than a window: run it whole
                out[a:b] = model(torch.from_numpy(prep.Xn[None, a:b]))[0][0].numpy()
                continue
            ws = list(range(0, m - L + 1, s))
            if ws[-1] != m - L:
                ws.append(m - L)
            prev_end = 0
            for w in ws:
                starts.append(a + w)
                keep_from.append(max(prev_end, w + (L - s) if w > 0 else 0) - w)
                prev_end = w + L
        starts = np.asarray(starts)
        keep_from = np.asarray(keep_from)
        per = max(1, chunk_rows // L)
        for i in range(0, starts.size, per):
            st = starts[i:i + per]
            pred = model(torch.from_numpy(gather(prep.Xn, st, L)))[0].numpy()
            for j, (w, k) in enumerate(zip(st, keep_from[i:i + per])):
                out[w + k:w + L] = pred[j, k:]
    return out


# -------------------------------------------------------------------- detection
def fault_plan(test: Recording):
    """Three separate 30 s intervals at 1/4, 1/2 and 3/4 of the test timeline."""
    dt = median_dt(test)
    span = test.n_samples * dt
    length = min(FAULT_SECONDS, span / 5)
    return [(kind, size, f * span, f * span + length)
            for (kind, size), f in zip(FAULTS, (0.25, 0.5, 0.75))]


def detect(cands_clean, cands_faulty, etas, metric_factories, prep: Prepared,
           rec: Recording, fault_axis, plan):
    """Alarm outcome of each fault interval on the faulty axis and the others.

    ``cands_*`` per axis (n, k) candidate errors on the valid rows of ``prep``.
    """
    dt = median_dt(rec)
    bounds = [s[0] for s in prep.segs[1:]]
    Ms, Mf = [], []
    for c0, c1, mf in zip(cands_clean, cands_faulty, metric_factories):
        Ms.append(windowed_metric_over_segments(mf, np.split(c0, bounds)))
        Mf.append(windowed_metric_over_segments(mf, np.split(c1, bounds)))
    res = []
    for kind, size, start, end in plan:
        r0, r1 = fault_rows(rec, start, end)
        inside = (prep.rows >= r0) & (prep.rows < r1)
        a = fault_axis - 1
        m = Mf[a][inside]
        hit = np.flatnonzero(np.isfinite(m) & (m >= etas[a]))
        rows_in = prep.rows[inside]
        det = hit.size > 0
        others = [i + 1 for i in range(len(etas)) if i != a and np.any(
            np.nan_to_num(Mf[i][inside], nan=-np.inf) >= etas[i])]
        res.append({"kind": kind, "size": size, "axis": fault_axis,
                    "start_s": start, "end_s": end, "detected": bool(det),
                    "delay_s": float((rows_in[hit[0]] - r0) * dt) if det else None,
                    "alarm_fraction": float(hit.size / max(np.isfinite(m).sum(), 1)),
                    "peak_ratio": float(np.nanmax(m) / etas[a])
                    if np.isfinite(m).any() else None,
                    "valid_M_in_interval": int(np.isfinite(m).sum()),
                    "other_axes_alarmed": others})
    clean_fa = [false_alarm_rate(M, e) for M, e in zip(Ms, etas)]
    return res, clean_fa


def faulty_tests(test: Recording, plan):
    out = {}
    for axis in FAULT_AXES:
        rec = test
        for kind, size, start, end in plan:
            rec = inject_fault(rec, kind, axis, size, start, end)
        out[axis] = rec
    return out


def gru_detection(best, train_prep, test_prep, test, y_scale, plan, faulty):
    """Detection with the GRU's explicit residual, η calibrated on the last 25 %."""
    model, L = best["model"], best["seq_len"]
    n_cal = max(1, round(0.25 * len(train_prep.segs)))
    cal_segs = train_prep.segs[-n_cal:]
    pred_tr = predict(model, train_prep, L)
    factory = partial(make_metric, "mean", WINDOW)
    etas, cals = [], []
    N = train_prep.Y.shape[1]
    for a in range(N):
        cands = [np.abs(train_prep.Y[s:e, a] - pred_tr[s:e, a]).astype(float)[:, None]
                 for s, e in cal_segs]
        cal = eta_eq2(windowed_metric_over_segments(factory, cands), FA, R)
        etas.append(cal.eta)
        cals.append(cal.to_dict())
    pred_te = predict(model, test_prep, L)
    clean = [np.abs(test_prep.Y[:, a] - pred_te[:, a]).astype(float)[:, None]
             for a in range(N)]
    out = {"model": f"GRU_{L}_{best['hidden']}", "calibration": cals,
           "n_cal_traj": n_cal, "cal_traj_seen_in_training":
           max(0, n_cal - best["n_heldout_traj"]), "faults": {}}
    for axis, rec in faulty.items():
        Yf = (rec.tau[test_prep.valid] / y_scale)
        fc = [np.abs(Yf[:, a] - pred_te[:, a]).astype(float)[:, None] for a in range(N)]
        res, fa = detect(clean, fc, etas, [factory] * N, test_prep, rec, axis, plan)
        out["faults"][str(axis)] = res
        out["clean_test_alarm_rate"] = fa
    return out


def poly_detection(train, test_prep, plan, faulty, th):
    """Same rule with a polynomial model fitted with a held-out calibration."""
    from pwmp.models.core.calibration import calibrate_model

    # the same metric as the GRU's (mean over WINDOW, eq. 2 at FA, R); η is calibrated
    # on the detection errors (e / σ(x) when the model has a noise scale), so M must be
    # computed on them too
    model = fit_model(train, FitConfig(th=th, degree=3, seed=0, calibration={
        "metric": "mean", "window": WINDOW, "fa": FA, "r": R}), calibrate=calibrate_model)
    empty = [a.axis for a in model.axes if not a.calibration.calibrated]
    if empty:
        raise PwmpError(f"axes {empty} have no polynomial at th {th} (no η): the "
                        "detection rule needs every axis")
    etas = [a.calibration.eta.eta for a in model.axes]
    facts = [a.calibration.metric.build for a in model.axes]
    clean = model.detection_errors(test_prep.X, test_prep.tau)
    out = {"model": f"poly th={th} (fit on {model.metadata['training']['n_trajectories']}"
           " traj.)", "eta": etas, "faults": {}}
    for axis, rec in faulty.items():
        fc = model.detection_errors(test_prep.X, rec.tau[test_prep.valid])
        res, fa = detect(clean, fc, etas, facts, test_prep, rec, axis, plan)
        out["faults"][str(axis)] = res
        out["clean_test_alarm_rate"] = fa
    return out


# ------------------------------------------------------------------------ runs
def poly_rows(name, train, test, ths):
    out = []
    for th in ths:
        log(f"[{name}] polynomial th={th}: fitting on {train.n_samples} samples")
        t = time.perf_counter()
        model = fit_model(train, FitConfig(th=th, degree=3, seed=0))
        total = time.perf_counter() - t
        try:
            rep = evaluate(model, test)
        except Exception as exc:  # noqa: BLE001 - n_m = 0, no row in domain, a bug

            log(f"  evaluate failed: {exc!r}")
            rep = {"axes": {}, "error": repr(exc)}
        axes = rep["axes"]
        out.append({"name": f"poly th={th}", "kind": "poly", "th": th,
                    "n_coeffs": int(sum(a.n_coeffs for a in model.axes)),
                    "n_models": {str(a.axis): a.n_models for a in model.axes},
                    "train_seconds": float(model.metadata["fit_wall_seconds"]),
                    "fit_model_seconds": total, "load": load_avg(),
                    "axes": {k: {"percentiles": v["percentiles"], "mae": v["mae"],
                                 "mse": v["mse"], "coverage": v["coverage"],
                                 "n_models": v["n_models"], "n_coeffs": v["n_coeffs"],
                                 "trivial": v["trivial"]}
                             for k, v in axes.items()}})
        log(f"  fit wall {out[-1]['train_seconds']:.1f} s, "
            f"{out[-1]['n_coeffs']} coefficients")
    return out


def gru_row(res, test_prep):
    pred = predict(res["model"], test_prep, res["seq_len"])
    axes = {}
    for a in range(test_prep.Y.shape[1]):
        e = np.abs(test_prep.Y[:, a].astype(float) - pred[:, a].astype(float))
        s = axis_scores(e, test_prep.Y[:, a].astype(float), 1)
        axes[str(a + 1)] = {"percentiles": s["percentiles"], "mae": s["mae"],
                            "mse": s["mse"], "coverage": s["coverage"]}
    keep = {k: v for k, v in res.items() if k != "model"}
    return {"name": f"GRU_{res['seq_len']}_{res['hidden']}", "kind": "gru",
            "n_coeffs": res["n_params"], **keep, "axes": axes}


def run_dataset(name, train, test, budget, ths, configs, data, save):
    log(f"[{name}] train {train.n_samples} rows / {train.trajectory_ids().size} traj, "
        f"test {test.n_samples} rows / {test.trajectory_ids().size} traj")
    _, _, y_scale, tr, te = prepare(train, test)
    ds = {"n_train_rows": int(tr.Y.shape[0]), "n_test_rows": int(te.Y.shape[0]),
          "n_axes": train.n_axes, "rows": []}
    data["datasets"][name] = ds
    ds["rows"] += poly_rows(name, train, test, ths)
    save()
    trained = []
    for L, H in configs:
        log(f"[{name}] GRU seq_len={L} hidden={H}: budget {budget:.0f} s "
            f"(load {load_avg():.2f})")
        res = train_gru(tr, L, H, budget)
        t = time.perf_counter()
        row = gru_row(res, te)
        row["predict_seconds"] = time.perf_counter() - t
        print(f"[{name}] GRU_{L}_{H}: {res['n_params']} params, {res['epochs']:.2f} "
              f"epochs ({res['batches']} batches) in {res['train_seconds']:.0f} s wall / "
              f"{res['cpu_seconds']:.0f} s CPU, stop: {res['stop']}, best val NLL "
              f"{res['best_val_nll']:.4f} at epoch {res['best_epoch']:.2f}, load "
              f"{res['load_start']:.2f}->{res['load_end']:.2f}", flush=True)
        ds["rows"].append(row)
        trained.append((res, row))
        save()
    # detection with the best GRU (lowest mean test M95)
    best_res, best_row = min(trained, key=lambda rr: np.mean(
        [v["percentiles"]["95"] for v in rr[1]["axes"].values()]))
    plan = fault_plan(test)
    faulty = faulty_tests(test, plan)
    log(f"[{name}] detection with {best_row['name']}; faults at {plan}")
    ds["detection"] = [gru_detection(best_res, tr, te, test, y_scale, plan, faulty)]
    save()
    return lambda: poly_detections(name, train, te, plan, faulty, ths, ds, save)


def poly_detections(name, train, te, plan, faulty, ths, ds, save):
    for th in (t for t in DETECT_THS if t in ths):
        log(f"[{name}] detection with polynomial th={th} (fit with calibration)")
        try:
            ds["detection"].append(poly_detection(train, te, plan, faulty, th))
        except Exception as exc:  # noqa: BLE001 - report and go on
            log(f"  polynomial detection failed: {exc!r}")
        save()


# ---------------------------------------------------------------------- report
def _num(v, fmt: str) -> str:
    """A number of the report; NaN read back from JSON (null) prints as nan."""
    return "nan" if v is None else format(v, fmt)


def results_table(ds) -> str:
    rows = []
    for r in ds["rows"]:
        ep = f"{r['epochs']:.1f}" if r["kind"] == "gru" else "-"
        for a, s in r["axes"].items():
            p = s["percentiles"]
            rows.append([r["name"], a, r["n_coeffs"], f"{r['train_seconds']:.1f}", ep]
                        + [_num(p[str(q)], ".3f") for q in PERCENTILES]
                        + [_num(s["mae"], ".4f"), _num(s["mse"], ".2e"),
                           _num(s["coverage"], ".3f")])
    return table(["model", "axis", "#coeffs", "train s", "epochs"]
                 + [f"M{q}" for q in PERCENTILES] + ["MAE", "MSE", "cover"], rows)


def detection_table(ds) -> str:
    rows = []
    for d in ds.get("detection", []):
        for axis, res in d["faults"].items():
            for f in res:
                rows.append([d["model"], axis, f"{f['kind']} {f['size']:g}",
                             "yes" if f["detected"] else "no",
                             "-" if f["delay_s"] is None else f"{f['delay_s']:.2f}",
                             "-" if f["peak_ratio"] is None else f"{f['peak_ratio']:.2f}",
                             ",".join(map(str, f["other_axes_alarmed"])) or "-"])
    s = table(["model", "axis", "fault", "detected", "delay s", "peak M/eta",
               "other axes alarmed"], rows)
    for d in ds.get("detection", []):
        fa = d.get("clean_test_alarm_rate", [])
        s += (f"\n{d['model']}: fraction of clean-test instants with M >= eta per axis: "
              + " ".join(f"{v:.4f}" for v in fa))
    return s


def plot_m95(ds, name, path):
    import matplotlib.pyplot as plt

    rows = ds["rows"]
    axes = sorted({a for r in rows for a in r["axes"]}, key=int)
    fig, ax = plt.subplots(figsize=(2 + 1.4 * len(axes), 3.8))
    width = 0.8 / max(len(rows), 1)
    for j, r in enumerate(rows):
        vals = [r["axes"].get(a, {}).get("percentiles", {}).get("95") for a in axes]
        vals = [np.nan if v is None else v for v in vals]  # no polynomial (JSON null)
        xs = np.arange(len(axes)) + (j - len(rows) / 2 + 0.5) * width
        ax.bar(xs, vals, width, label=r["name"],
               hatch="//" if r["kind"] == "gru" else None, alpha=0.85)
    ax.set_xticks(np.arange(len(axes)), [f"axis {a}" for a in axes])
    ax.set_ylabel("test M95 (eq. 22)")
    ax.set_yscale("log")
    ax.set_title(f"{name}: M95 per axis, GRU (hatched) vs polynomial")
    ax.legend(fontsize=7, ncol=2)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def plot_curves(ds, name, path):
    import matplotlib.pyplot as plt

    grus = [r for r in ds["rows"] if r["kind"] == "gru"]
    fig, axs = plt.subplots(1, 2, figsize=(10, 3.8))
    for r in grus:
        c = r["curve"]
        t = [p["t"] for p in c]
        ln, = axs[0].plot(t, [p["val_nll"] for p in c], "-o", ms=2, label=r["name"])
        tt = [p["t"] for p in c if p["train_nll"] is not None]
        axs[0].plot(tt, [p["train_nll"] for p in c if p["train_nll"] is not None],
                    "--", color=ln.get_color(), lw=0.8)
        axs[1].plot([p["epoch"] for p in c], [p["val_nll"] for p in c], "-o", ms=2,
                    color=ln.get_color(), label=r["name"])
    axs[0].set_xlabel("training wall time (s)")
    axs[0].set_ylabel("Gaussian NLL (solid: validation, dashed: train)")
    axs[1].set_xlabel("epoch")
    axs[1].set_ylabel("validation NLL")
    for a in axs:
        a.legend(fontsize=7)
        a.grid(alpha=0.3)
    fig.suptitle(f"{name}: GRU training curves (same wall-clock budget each)")
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


# ------------------------------------------------------------------------- main
def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--budget", type=float, default=None,
                    help="wall-clock training budget per configuration, s (600)")
    ap.add_argument("--quick", action="store_true", help="tiny smoke run")
    ap.add_argument("--resume", action="store_true",
                    help="keep the datasets already in the JSON (after a crash); only "
                         "their polynomial detections are redone")
    args = ap.parse_args()
    quick = args.quick
    budget = args.budget if args.budget is not None else (2.0 if quick else 600.0)
    import torch

    torch.set_num_threads(2)
    torch.manual_seed(0)
    sfx = "_quick" if quick else ""
    t_start = time.perf_counter()
    data = {"machine": {**machine(), "torch": torch.__version__,
                        "torch_threads": torch.get_num_threads(),
                        "load_at_start": load_avg()},
            "quick": quick, "budget_seconds": budget,
            "rule": "same wall-clock training budget per GRU configuration, 2 CPU "
                    "threads, no GPU; or early stopping / 200 epochs",
            "training": {"batch": BATCH, "lr0": LR0, "lr_gamma_per_epoch": LR_GAMMA,
                         "max_epochs": MAX_EPOCHS, "patience": PATIENCE,
                         "val_targets": VAL_TARGETS},
            "datasets": {}}
    path = OUT / f"gru_baseline{sfx}.json"
    if args.resume and path.exists():
        import json

        old = json.loads(path.read_text())
        data["datasets"] = old["datasets"]
        data["resumed"] = {"previous_machine": old.get("machine"),
                           "previous_wall_seconds": old.get("wall_seconds")}
        for ds in data["datasets"].values():  # drop half-done detections
            ds["detection"] = [d for d in ds.get("detection", [])
                               if d["model"].startswith("GRU")]

    def save():
        data["wall_seconds"] = time.perf_counter() - t_start
        save_json(f"gru_baseline{sfx}.json", data)

    ths = (0.3,) if quick else THS
    n_tr, n_te, dur = (4, 3, 10.0) if quick else (20, 60, 30.0)
    log(f"simulating train {n_tr} x {dur:g} s (seed 1), test {n_te} x {dur:g} s (seed 2)")
    train, test = simulate(n_tr, dur, seed=1), simulate(n_te, dur, seed=2)
    later = []
    sch = load_schunk(*((6, 6) if quick else (20, None)))
    for name, pair in (("sim", (train, test)), ("schunk", sch)):
        if pair is None:
            continue
        ds = data["datasets"].get(name)
        if ds is not None and ds.get("detection"):  # resumed: done but the polys
            _, _, _, _, te = prepare(*pair)
            plan = fault_plan(pair[1])
            later.append(partial(poly_detections, name, pair[0], te, plan,
                                 faulty_tests(pair[1], plan), ths, ds, save))
            continue
        later.append(run_dataset(name, *pair, budget, ths, CONFIGS, data, save))
    if sch is None:
        print("note: Schunk data absent; only the simulated part was run")
    for job in later:  # the polynomial detections last: the GRU parts come first
        job()

    OUT.mkdir(exist_ok=True)
    for name, ds in data["datasets"].items():
        plot_m95(ds, name, OUT / f"gru_m95_{name}{sfx}.png")
        plot_curves(ds, name, OUT / f"gru_curves_{name}{sfx}.png")
        print(f"\n== {name}: test residuals (M_q of eq. 22, MAE/MSE in units of "
              f"tau/p99|tau_train|); budget {budget:g} s per GRU"
              f"{' [QUICK]' if quick else ''}")
        print(results_table(ds))
        print(f"\n== {name}: detection (moving mean {WINDOW}, eta eq. 2 fa={FA} r={R})")
        print(detection_table(ds))
    save()
    print(f"\ntotal wall {time.perf_counter() - t_start:.0f} s; load average now "
          f"{load_avg():.2f}")


if __name__ == "__main__":
    main()
