"""CPU of each one-row fast path of the agent against its definition called with one row.

    python benchmarks/fast_path_benchmark.py [--quick] [--model FILE]

The agent's single-sample messages (250 Hz a robot, ``docs/agent.md``) reach the wire
decode, the join, the model's candidate errors, the detector and the metrics one row at
a time. Several of these have a one-row fast path beside the definition they short-cut
(each under an equivalence test, ``tests/test_fast_paths.py``). This script times, on the
data of ``benchmarks/agent_benchmark.py`` (its fitted model, 4 axes, bias faults that
raise and clear alarms), the fast path and the definition on the same one-row inputs
(the block paths of the join and the batch decode also on batches of 25): thread CPU µs
per sample, best of ``--rounds`` passes with fresh state, the two interleaved.

``saved`` is the difference per sample and ``core @ target`` what it is worth at the
agent's target of 100 robots x 250 Hz = 25 000 samples/s (fraction of one core): a fast
path is kept when that is at least 2.5 % (1 µs a sample); ``-`` where the code takes
no fast path (one-row states and torques). RSS is the process' peak after the row.

Writes ``benchmarks/out/fast_path_benchmark[_quick].json``.
"""

from __future__ import annotations

import argparse
import resource
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
from _common import log, machine, save_json, table  # noqa: E402

import msgpack  # noqa: E402
import numpy as np  # noqa: E402

from pwmp.agent import wire  # noqa: E402
from pwmp.agent.join import Joiner  # noqa: E402
from pwmp.models.core.metrics import make_metric  # noqa: E402
from pwmp.models.core.modelfile import load_model  # noqa: E402
from pwmp.models.core.pipeline import build_detector  # noqa: E402

TARGET = 100 * 250          # samples/s the agent must carry on one core
KEEP_US = 1e6 / TARGET * 0.025   # 1 µs a sample: 2.5 % of a core at the target


def _rss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def _best(runs, rounds: int) -> list[float]:
    """Best thread CPU seconds of each ``run()`` (each call makes its own fresh state),
    the runs interleaved round by round so that a load on the machine hits them alike."""
    best = [float("inf")] * len(runs)
    for _ in range(rounds):
        for i, run in enumerate(runs):
            go = run()                  # set-up outside the timing
            t0 = time.thread_time()
            go()
            best[i] = min(best[i], time.thread_time() - t0)
    return best


# --------------------------------------------------------------------------- cases


def _wire_cases(rec, n: int):
    from agent_benchmark import tick_fields

    pack = msgpack.Packer(use_bin_type=True).pack
    samples, states, torques = [], [], []
    for k in range(n):
        t, seq, q, tau = tick_fields(rec, k, 1)
        samples.append(pack({"t": t, "q": q, "tau": tau, "seq": seq}))
        states.append(pack({"t": t, "q": q, "seq": seq}))
        torques.append(pack({"t": t, "tau": tau, "seq": seq}))
    n_axes = rec.n_axes

    batches = []
    for k in range(n // 25):
        t, seq, q, tau = tick_fields(rec, k, 25)
        batches.append(pack({"t": t, "q": q, "tau": tau, "seq": seq}))

    def decode(fn, payloads, fast_path: str, general: bool):
        """Decode every payload; with ``general`` the wire module's ``fast_path``
        declines every message, so the definition alone decodes."""
        def run():
            def go():
                saved = getattr(wire, fast_path)
                if general:
                    setattr(wire, fast_path, lambda *args: None)
                try:
                    for p in payloads:
                        fn(p, n_axes)
                finally:
                    setattr(wire, fast_path, saved)
            return go
        return run

    for what, fn, payloads, fast_path, k in (
            ("joint_samples", wire.decode_joint_samples, samples, "_single", n),
            ("joint_states", wire.decode_joint_states, states, "_single", n),
            ("joint_samples (batches of 25)", wire.decode_joint_samples, batches,
             "_fast_matrix", 25 * len(batches))):
        yield (f"wire: decode {what}", fast_path, decode(fn, payloads, fast_path, False),
               decode(fn, payloads, fast_path, True), k)


class _RowJoiner(Joiner):
    """The join with its block paths off: the sample-by-sample definition."""

    def _samples_whole(self, batch):
        return False

    def _pair_whole(self, stream, batch, vecs):
        return False

    def _append_whole(self, stream, batch):
        return False


def _join_cases(rec, n: int, batch: int = 1):
    dt = 0.004
    rows = [(np.arange(i, i + batch) * dt, rec.q[i:i + batch], rec.tau[i:i + batch],
             np.arange(i, i + batch, dtype=np.int64)) for i in range(0, n, batch)]
    samples = [wire.SampleBatch(t, q, tau, seq=s) for t, q, tau, s in rows]
    states = [wire.StateBatch(t, q, seq=s) for t, q, _, s in rows]
    torques = [wire.TorqueBatch(t, tau, seq=s) for t, _, tau, s in rows]

    def samples_run(cls):
        def run():
            j = cls()

            def go():
                for b in samples:
                    j.add_samples(b)
            return go
        return run

    def pair_run(cls):
        def run():
            j = cls()

            def go():
                for s, t in zip(states, torques):
                    j.add_states(s)
                    j.add_torques(t)
            return go
        return run

    what = "" if batch == 1 else f" (batches of {batch})"
    yield (f"join: joint_samples{what}", "_samples_whole", samples_run(Joiner),
           samples_run(_RowJoiner), n)
    # one-row messages skip the block paths (k >= 2 only): both runs are the definition
    yield (f"join: states + torques{what}",
           "_pair_whole, _append_whole" if batch > 1 else None,
           pair_run(Joiner), pair_run(_RowJoiner), n)


def _model_inputs(model, rec, n: int):
    X, valid = model.features.transform(rec)
    X, tau = X[valid][:n], rec.tau[valid][:n]
    return X, tau


def _plan_cases(model, X, tau, n: int):
    def run(fn):
        def setup():
            def go():
                for i in range(n):
                    fn(X[i:i + 1], tau[i:i + 1])
            return go
        return setup

    yield ("model: detection errors", "_ResidualPlan", run(model.detection_errors),
           run(model._detection_errors_generic), n)


def _detector_cases(model, X, tau, n: int):
    cand = model.detection_errors(X, tau)
    t = np.arange(n) * 0.004
    rows = [(t[i:i + 1], [c[i:i + 1] for c in cand]) for i in range(n)]

    def run(general: bool):
        def setup():
            d = build_detector(model)
            if general:
                d._update_one = d._update_rows       # the array definition, k = 1

            def go():
                for ti, ci in rows:
                    d.update(ti, ci)
            return go
        return setup

    yield ("detector: update", "_update_one", run(False), run(True), n)

    e = cand[0][:, :1].copy()
    for name, params in (("mean", {}), ("count", {"e_thr": float(np.nanmedian(e))}),
                         ("cusum", {"mu0": float(np.nanmean(e)), "drift": 0.01}),
                         ("switching", {"penalty": 0.1})):
        c = cand[0]
        one = [c[i:i + 1] for i in range(n)]

        def metric_run(general: bool, name=name, params=params, one=one):
            def setup():
                m = make_metric(name, 250, **params)
                fn = m._update_rows if general else m.update1

                def go():
                    for ci in one:
                        fn(ci)
                return go
            return setup

        # cusum and switching have no scalar recursion: their update1 runs the array
        # _push on the row (the definition with scalar bookkeeping, not a second rule)
        own = name in ("mean", "count")
        yield (f"metric {name}: update", "update1" if own else "update1 (no _push1)",
               metric_run(False), metric_run(True), n)

    vals = [float(x) for x in np.nan_to_num(cand[0][:, 0])]
    arrs = [np.array([v]) for v in vals]

    def sum_run(general: bool):
        def setup():
            m = make_metric("mean", 250)
            s = m._sum

            def go():
                if general:
                    for a in arrs:
                        s._push_rows(a)
                else:
                    for v in vals:
                        s.push1(v)
            return go
        return setup

    yield ("window sum: push", "push1", sum_run(False), sum_run(True), n)


def run_all(model_path: Path, quick: bool, rounds: int) -> dict:
    from agent_benchmark import fault_data

    n = 2_000 if quick else 10_000
    rec = fault_data(n * 0.004 + 2.0)
    model = load_model(model_path)
    X, tau = _model_inputs(model, rec, n)
    n = min(n, X.shape[0])
    cases = [*_wire_cases(rec, n), *_join_cases(rec, n), *_join_cases(rec, n, 25),
             *_plan_cases(model, X, tau, n),
             *_detector_cases(model, X, tau, n)]
    results = []
    for name, fast_name, fast, general, k in cases:
        log(name)
        f_s, g_s = _best([fast, general], rounds)
        f_us, g_us = 1e6 * f_s / k, 1e6 * g_s / k
        results.append({"path": name, "fast_path": fast_name, "samples": k,
                        "fast_us": f_us, "definition_us": g_us,
                        "ratio": g_us / f_us, "saved_us": g_us - f_us,
                        "core_at_target": (g_us - f_us) * 1e-6 * TARGET,
                        "keep": None if fast_name is None else g_us - f_us >= KEEP_US,
                        "rss_mb": _rss_mb()})
    return {"machine": machine(), "quick": quick, "rounds": rounds,
            "target_samples_per_s": TARGET, "keep_us": KEEP_US, "results": results}


def print_table(res: dict) -> str:
    headers = ["path", "fast path", "fast us", "definition us", "definition/fast",
               "saved us", "core @ target", "keep", "RSS MB"]
    rows = [[r["path"], r["fast_path"] or "none (k = 1)", f"{r['fast_us']:.2f}",
             f"{r['definition_us']:.2f}", f"{r['ratio']:.2f}", f"{r['saved_us']:.2f}",
             f"{100 * r['core_at_target']:.1f}%",
             {True: "yes", False: "no", None: "-"}[r["keep"]],
             f"{r['rss_mb']:.0f}"] for r in res["results"]]
    return table(headers, rows)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true", help="2 000 samples a path")
    ap.add_argument("--rounds", type=int, help="passes per path (best kept)")
    ap.add_argument("--model", type=Path, help="model file (default: fit the one of "
                    "agent_benchmark.py into a temporary folder)")
    args = ap.parse_args(argv)
    rounds = args.rounds or (7 if args.quick else 9)
    model_path = args.model
    if model_path is None:
        from agent_benchmark import fit_model

        model_path = Path(tempfile.mkdtemp(prefix="pwmp-fast-bench-")) / "bench.pwmp"
        log(f"fitting the benchmark model into {model_path}")
        fit_model(model_path)
    res = run_all(model_path, args.quick, rounds)
    tab = print_table(res)
    print(tab)
    print(f"thread CPU µs per sample, best of {rounds}; keep = saved >= "
          f"{res['keep_us']:.1f} us (2.5 % of a core at {TARGET} samples/s)")
    res["table"] = tab
    save_json(f"fast_path_benchmark{'_quick' if args.quick else ''}.json", res)
    return 0


if __name__ == "__main__":
    sys.exit(main())
