"""``pwmp demo``: the main job on the embedded default, nothing external needed.

Simulates the built-in SCARA, fits a model on healthy trajectories (Algorithm 1),
evaluates it on unseen ones (Tables 1, 2, 5), injects the paper's three faults
(eqs. 30–32) on axis 1 and runs the detector over them (`pwmp detect`).
"""

from __future__ import annotations

import sys
import tempfile
import time
from pathlib import Path


def add_arguments(parser):
    parser.add_argument("--out", default=None,
                        help="folder for the data and model (default: a temp folder)")
    parser.add_argument("--train", type=int, default=12, help="healthy trajectories (a quarter calibrates η)")
    parser.add_argument("--test", type=int, default=6, help="test trajectories")
    parser.add_argument("--th", type=float, default=0.3, help="precision threshold")
    parser.add_argument("--seed", type=int, default=0)


def _say(text):
    print(text, file=sys.stderr, flush=True)


def run(args) -> int:
    from agent.pipeline import detect_recording
    from models.calibration import calibrate_model
    from models.evaluate import evaluate, format_table
    from models.faults import inject_fault
    from models.fit import FitConfig, ProgressPrinter, fit_model
    from models.modelfile import load_model, save_model
    from models.recording import save_recording
    from models.simulate import simulate

    out = Path(args.out or tempfile.mkdtemp(prefix="pwmp-demo-"))
    out.mkdir(parents=True, exist_ok=True)
    _say(f"[1/4] simulating {args.train} + {args.test} trajectories of 30 s "
         f"(SCARA RRPR, 250 Hz) into {out}")
    train = simulate(args.train, 30.0, seed=args.seed)
    test = simulate(args.test, 30.0, seed=args.seed + 1)
    save_recording(train, out / "train.csv.gz")
    _say(f"[2/4] fitting th={args.th}, degree 3 (Algorithm 1, grown mode)")
    t0 = time.perf_counter()
    cfg = FitConfig(th=args.th, degree=3, seed=args.seed)
    model = fit_model(train, cfg, progress=ProgressPrinter(range(1, 5)),
                      calibrate=calibrate_model)
    model_id = save_model(model, out / "model.pwmp")
    model = load_model(out / "model.pwmp")
    print(f"model {model_id} fitted in {time.perf_counter() - t0:.1f} s "
          f"-> {out / 'model.pwmp'}")
    _say("[3/4] evaluating on unseen trajectories")
    print(format_table(evaluate(model, test)))
    _say("[4/4] injecting eqs. (30)-(32) on axis 1 and detecting")
    faulty = inject_fault(test, "relative", 1, 0.10, 10.0, 40.0)
    faulty = inject_fault(faulty, "friction", 1, 0.10, 60.0, 90.0)
    faulty = inject_fault(faulty, "bias", 1, 0.12, 110.0, 140.0)
    save_recording(faulty, out / "faulty.csv.gz")
    report, *_ = detect_recording(model, faulty)
    dt = model.features.dt
    print(f"{len(report['alarms'])} alarm interval(s) on {report['rows']} rows "
          f"(faults on axis 1 at 10-40 s, 60-90 s, 110-140 s):")
    for a in report["alarms"]:
        print(f"  axis {a['axis']}: {a['start'] * dt:7.2f}-{a['end'] * dt:7.2f} s, "
              f"peak M/eta {a['peak_ratio']:.2f}, localised to axis "
              f"{a['localised_axis']}")
    print(f"files: {out}")
    return 0
