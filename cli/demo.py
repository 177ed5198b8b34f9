"""``pwmp demo``: the main job on the embedded default, nothing external needed.

Simulates the built-in SCARA, fits a model on healthy trajectories (Algorithm 1),
evaluates it on unseen ones (Tables 1, 2, 5), injects the paper's three faults
(eqs. 30–32) on axis 1 and runs the detector over them (`pwmp detect`). Then, unless
``--offline``, the same data go over a real Eclipse Zenoh bus on 127.0.0.1: an
in-process router, the streaming agent, and a replay of healthy motion followed by the
faults, faster than real time, with alarms and localisation printed as they arrive.
"""

from __future__ import annotations

import sys
import tempfile
import time
from pathlib import Path

from pwmp.cli._args import positive_float, positive_int

# the faults of the demo on a 180 s test timeline; other lengths scale them
FAULTS_180 = (("relative", 0.10, 10.0, 40.0), ("friction", 0.10, 60.0, 90.0),
              ("bias", 0.12, 110.0, 140.0))


def add_arguments(parser):
    parser.add_argument("--out", default=None,
                        help="folder for the data and model (default: a temp folder)")
    parser.add_argument("--train", type=positive_int, default=12,
                        help="healthy trajectories (a quarter calibrates η)")
    parser.add_argument("--test", type=positive_int, default=6, help="test trajectories")
    parser.add_argument("--duration", type=positive_float, default=30.0,
                        help="seconds per simulated trajectory (default 30)")
    parser.add_argument("--th", type=float, default=0.3, help="precision threshold")
    parser.add_argument("--degree", type=positive_int, default=3,
                        help="polynomial degree (default 3)")
    parser.add_argument("--seed", type=int, default=0, help="seed of the simulation")
    bus = parser.add_argument_group("live part (zenoh on 127.0.0.1)")
    bus.add_argument("--offline", action="store_true",
                     help="skip the bus: simulate, fit, evaluate and detect only")
    bus.add_argument("--speed", type=positive_float, default=50.0,
                     help="replay at real time x SPEED (default 50)")
    bus.add_argument("--batch", type=positive_int, default=25,
                     help="samples per bus message (default 25)")


def _say(text):
    print(text, file=sys.stderr, flush=True)


def fault_windows(span: float) -> list[tuple[str, float, float, float]]:
    """The demo's three faults, scaled from a 180 s timeline to ``span`` seconds."""
    k = span / 180.0
    return [(kind, size, a * k, b * k) for kind, size, a, b in FAULTS_180]


def run(args) -> int:
    from pwmp.models.core.pipeline import detect_recording
    from pwmp.models.core.calibration import calibrate_model
    from pwmp.models.fit.evaluate import evaluate, format_table
    from pwmp.models.sim.faults import inject_fault
    from pwmp.models.fit.fitting import FitConfig, ProgressPrinter, fit_model
    from pwmp.models.core.modelfile import load_model, save_model
    from pwmp.models.core.recording import save_recording
    from pwmp.models.sim.simulate import simulate

    steps = 4 if args.offline else 5
    out = Path(args.out or tempfile.mkdtemp(prefix="pwmp-demo-"))
    out.mkdir(parents=True, exist_ok=True)
    _say(f"[1/{steps}] simulating {args.train} + {args.test} trajectories of "
         f"{args.duration:g} s (SCARA RRPR, 250 Hz) into {out}")
    train = simulate(args.train, args.duration, seed=args.seed)
    test = simulate(args.test, args.duration, seed=args.seed + 1)
    save_recording(train, out / "train.csv.gz")
    cfg = FitConfig(th=args.th, degree=args.degree, seed=args.seed)
    _say(f"[2/{steps}] fitting th={args.th}, degree {args.degree} (Algorithm 1, "
         f"{cfg.mode} mode)")
    t0 = time.perf_counter()
    model = fit_model(train, cfg, progress=ProgressPrinter(range(1, train.n_axes + 1)),
                      calibrate=calibrate_model)
    model_id = save_model(model, out / "model.pwmp")
    model = load_model(out / "model.pwmp")
    print(f"model {model_id} fitted in {time.perf_counter() - t0:.1f} s "
          f"-> {out / 'model.pwmp'}")
    _say(f"[3/{steps}] evaluating on unseen trajectories")
    print(format_table(evaluate(model, test)))
    span = test.n_samples * model.features.dt
    windows = fault_windows(span)
    _say(f"[4/{steps}] injecting eqs. (30)-(32) on axis 1 and detecting")
    faulty = test
    for kind, size, a, b in windows:
        faulty = inject_fault(faulty, kind, 1, size, a, b)
    save_recording(faulty, out / "faulty.csv.gz")
    report, *_ = detect_recording(model, faulty)
    dt = model.features.dt
    where = ", ".join(f"{a:g}-{b:g} s" for _, _, a, b in windows)
    print(f"{len(report['alarms'])} alarm interval(s) on {report['rows']} rows "
          f"(faults on axis 1 at {where}):")
    for a in report["alarms"]:
        print(f"  axis {a['axis']}: {a['start'] * dt:7.2f}-{a['end'] * dt:7.2f} s, "
              f"peak M/eta {a['peak_ratio']:.2f}, localised to axis "
              f"{a['localised_axis']}")
    if not args.offline:
        _live(args, out, model, faulty, windows, steps)
    print(f"files: {out}")
    return 0


def _live(args, out, model, faulty, windows, steps) -> None:
    import numpy as np

    from pwmp.agent.demo_live import Fault, concatenate, live_demo, print_summary
    from pwmp.models.sim.simulate import simulate

    n_healthy = 1
    healthy = simulate(n_healthy, args.duration, seed=args.seed + 2)
    rec = concatenate(healthy, faulty)
    off = healthy.n_samples
    faults = []
    # fault rows of the concatenated recording, one Fault per injected window
    dt = model.features.dt
    for kind, _size, a, b in windows:
        rows = np.flatnonzero(rec.fault[off:] != 0) + off
        rows = rows[(rows - off >= np.ceil(a / dt - 1e-9))
                    & (rows - off < np.ceil(b / dt - 1e-9))]
        if rows.size:
            faults.append(Fault(kind, int(rec.fault[rows[0]]), int(rows[0]),
                                int(rows[-1])))
    _say(f"[5/{steps}] live: {n_healthy} healthy trajectory(ies) "
         f"({healthy.n_samples * dt:.0f} s) then the faulty ones over zenoh; faults at "
         + ", ".join(f"{f.start * dt:.1f}-{(f.end + 1) * dt:.1f} s" for f in faults)
         + " on the bus timeline")
    print("alarms and localisation as they arrive on the bus:", flush=True)
    summary = live_demo(out / "model.pwmp", rec, faults, speed=args.speed,
                        batch=args.batch, say=_say)
    print_summary(summary)
