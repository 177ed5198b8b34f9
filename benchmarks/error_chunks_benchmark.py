"""Memory and time of the error methods on a long recording, whole against in chunks.

    python benchmarks/error_chunks_benchmark.py [--rows 300000] [--tag T]

A model's errors evaluate its library on every row; on a long recording (an hour of
commissioning, ``pwmp detect`` on a shift) one batch holds the library's columns of
every row at once. ``PwmpModel`` evaluates them in chunks of
``pwmp.models.core.model.ERROR_CHUNK_ROWS`` rows. Per model (the built-in SCARA fitted
with degree 3; ur5-1 with its URDF, a payload range and the warm-up tracked, the
default with a URDF): ``detection_errors`` over the same rows with one chunk (the
baseline, all rows at once), the default chunk and a smaller one, each in a forked
child; wall seconds, the child's peak RSS above its RSS at the start, and both as
ratios to the baseline of the same model in the same process. Output
``benchmarks/out/error_chunks{tag}.{json,md}``.
"""

from __future__ import annotations

import argparse
import math
import os
import resource
import time
import warnings

from _common import OUT, log, machine, save_json, table


def _rss_now() -> int:
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE")


def _in_child(fn):
    """``fn()`` in a forked child: (wall s, peak RSS above the child's start, bytes)."""
    r, w = os.pipe()
    pid = os.fork()
    if pid == 0:   # the child: measure, report, leave without cleanup
        os.close(r)
        rss0 = _rss_now()
        t0 = time.perf_counter()
        fn()
        wall = time.perf_counter() - t0
        peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024
        os.write(w, f"{wall} {peak - rss0}".encode())
        os._exit(0)
    os.close(w)
    with os.fdopen(r) as f:
        text = f.read()
    os.waitpid(pid, 0)
    wall, extra = text.split()
    return float(wall), max(0, int(extra))


def _models(rows: int):
    """(name, model, X, τ): each model with ``rows`` healthy rows of another seed."""
    from pwmp.models.core.calibration import calibrate_model
    from pwmp.models.fit.fitting import FitConfig, fit_model, training_matrix
    from pwmp.models.sim.arms import urdf_path
    from pwmp.models.sim.simulate import simulate
    from pwmp.models.sim.zoo import robot

    out = []
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        scara = fit_model(simulate(8, 20.0, seed=1), FitConfig(th=0.3, degree=3, jobs=1),
                          calibrate=calibrate_model)
        long = simulate(math.ceil(rows / 7500), 30.0, seed=3)
        out.append(("scara, degree 3", scara, *training_matrix(long, scara.features)[:2]))
        bot = robot("ur5-1")
        fit, _ = bot.simulate(12, 12.0, seed=11, motion="pick-place")
        arm = fit_model(fit, FitConfig(library="rigid_body", urdf=str(urdf_path(bot.kind)),
                                       jobs=1), calibrate=calibrate_model)
        long, _ = bot.simulate(math.ceil(rows / (12.0 * bot.rate_hz)), 12.0, seed=3,
                               motion="pick-place")
        out.append(("ur5-1, URDF" + (", warm-up" if arm.warmup is not None else ""), arm,
                    *training_matrix(long, arm.features)[:2]))
    return [(n, m, X[:rows], t[:rows]) for n, m, X, t in out]


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--rows", type=int, default=300_000)
    p.add_argument("--tag", default="")
    args = p.parse_args()
    import pwmp.models.core.model as model_mod
    from pwmp.models.core.warmup import estimate_keywords, new_estimate

    default = model_mod.ERROR_CHUNK_ROWS
    chunks = (None, default, default // 4)
    rows, results = [], []
    for name, model, X, tau in _models(args.rows):
        base = None
        for chunk in chunks:
            model_mod.ERROR_CHUNK_ROWS = chunk or X.shape[0]
            wall, extra = _in_child(lambda m=model, X=X, t=tau: m.detection_errors(
                X, t, **estimate_keywords(new_estimate(m))))
            base = base or (wall, extra)
            label = "all rows (baseline)" if chunk is None else f"{chunk}"
            results.append({"model": name, "rows": int(X.shape[0]), "chunk": chunk,
                            "wall_s": wall, "extra_rss_bytes": extra})
            rows.append([name, str(X.shape[0]), label, f"{wall:.2f}",
                         f"{wall / base[0]:.2f}", f"{extra / 2**30:.3f}",
                         f"{extra / max(base[1], 1):.3f}"])
            log(f"  {name}: chunk {label}: {wall:.2f} s, +{extra / 2**30:.3f} GB")
        model_mod.ERROR_CHUNK_ROWS = default
    text = table(["model", "rows", "chunk rows", "wall s", "x baseline",
                  "peak RSS above start GB", "x baseline"], rows)
    print(text)
    OUT.mkdir(parents=True, exist_ok=True)
    save_json(f"error_chunks{args.tag}.json", {"machine": machine(), "results": results,
                                          "default_chunk": default})
    (OUT / f"error_chunks{args.tag}.md").write_text(
        f"# Error methods in chunks\n\n`python benchmarks/error_chunks_benchmark.py "
        f"--rows {args.rows}`, {machine()['time']}\n\n```\n{text}\n```\n")
    log(f"wrote {OUT / f'error_chunks{args.tag}.md'}")


if __name__ == "__main__":
    main()
