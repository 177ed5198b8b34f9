"""The zoo's development fit of one arm, shared by the diagnostic benchmarks
(``stencil_pair_benchmark.py``, ``residual_budget_benchmark.py``): the fit recording of
``zoo_benchmark.py`` (seed 11, the contexts covered, 16 trajectories of 6000 rows)
fitted with the defaults (but :data:`DIAGNOSTIC_FIT`) and the arm's URDF
(``--kinematics``), and the moving mean
of eq. (1) over whole arrays."""

from __future__ import annotations

import argparse
import sys

import numpy as np
from _common import OUT, log, save_json
from eta_rules_benchmark import development_robots
from pwmp.models.core.calibration import calibrate_model
from pwmp.models.core.polyset import min_candidate
from pwmp.models.fit.fitting import FitConfig, fit_model
from pwmp.models.sim.zoo import robot
from zoo_benchmark import simulated
from zoo_robots import SEEDS, fit_contexts, with_kinematics

N_FIT, ROWS = 16, 6000
#: the diagnostics' fit: today's defaults as their figures in docs/zoo.md were measured,
#: before load-dependent friction became the default (docs/modelling.md §2i); they ask
#: what the library alone leaves, so the term stays off
DIAGNOSTIC_FIT = {"load_friction": False}
#: the product's defaults, for the diagnostics that ask what the product leaves
PRODUCT_FIT = {"load_friction": True}


def duration(bot) -> float:
    """Seconds per trajectory (6000 rows, 6-30 s: the zoo benchmark's sizes)."""
    return float(np.clip(ROWS / bot.rate_hz, 6.0, 30.0))


def development_fit(name, motion, cache, **overrides):
    """(robot, fit recording, its truth, fitted and calibrated model, FitConfig): the
    defaults with :data:`DIAGNOSTIC_FIT` and ``overrides`` (FitConfig fields)."""
    bot = robot(name)
    cfg = with_kinematics(FitConfig(**(DIAGNOSTIC_FIT | overrides)), bot)
    rec, truth = simulated(bot, N_FIT, duration(bot), SEEDS["fit"], motion, cache=cache,
                           contexts=fit_contexts(bot, N_FIT, cfg.calibration_holdout))
    return bot, rec, truth, fit_model(rec, cfg, calibrate=calibrate_model), cfg


def false_alarm_chunk(bot, motion, chunk, cache):
    """Chunk ``chunk`` (20 trajectories) of the zoo's healthy false-alarm recordings:
    its seed and shift start, as ``zoo_benchmark.false_alarm_hours`` draws them."""
    dur = duration(bot)
    return simulated(bot, 20, dur, SEEDS["false_alarms"] * 1000 + chunk, motion,
                     chunk * 20 * dur, cache)


def moving_mean(e: np.ndarray, T: int) -> np.ndarray:
    """M of eq. (1), metric ``mean``, on (n, A): (n − T + 1, A); NaN rows (out of
    domain) count 0 (a crude stand-in for the detector's in-domain window, the same
    for every residual compared)."""
    x = np.where(np.isfinite(e), e, 0.0)
    c = np.vstack([np.zeros((1, x.shape[1])), np.cumsum(x, axis=0)])
    return (c[T:] - c[:-T]) / T


def min_errors(model, X, tau) -> np.ndarray:
    """e (n, A) of eq. (5) of ``model`` on rows (X, tau), NaN out of domain."""
    return np.column_stack([min_candidate(c) for c in model.candidate_errors(X, tau)])


class _Recorder:
    """Stands for a model's PayloadRange and keeps the signed residuals it is given."""

    def __init__(self, payload):
        self.payload, self.parts = payload, None
        self.n_directions = payload.n_directions
        self.n_polynomials = payload.n_polynomials

    def errors(self, *parts):
        self.parts = parts
        return self.payload.errors(*parts)


def signed_parts(model, X, tau):
    """The y − P_j (n, A) of every polynomial j that the model hands its payload range."""
    payload, rec = model.payload, _Recorder(model.payload)
    model.payload = rec
    try:   # the definition's path
        model._candidate_errors_generic(X, tau)
    finally:
        model.payload = payload
    return rec.parts


def ratio_cell(values) -> str:
    """A report cell of per-axis ratios and their mean in brackets: "1.00 3.00 [2.00]"."""
    return " ".join(f"{x:.2f}" for x in values) + f" [{np.mean(values):.2f}]"


def with_tools(r: dict) -> str:
    """A report row's label: "robot (Hz, tools)"."""
    return f"{r['robot']} ({r['rate_hz']:g}, {r['n_tools']})"


def ratio_table(results, head: str, key: str, names, label=with_tools) -> list[str]:
    """A markdown table of :func:`ratio_cell` cells: the header ``head`` then
    ``names``, and one row per result, ``label(r)`` then ``r[key][name]`` per name."""
    return ([f"| {head} | " + " | ".join(names) + " |", "|---|" + "---|" * len(names)]
            + [f"| {label(r)} | " + " | ".join(ratio_cell(r[key][n]) for n in names)
               + " |" for r in results])


def diagnostic_main(doc: str, script: str, stem: str, robots: str, run_robot, report,
                    options=None) -> None:
    """The command line of a development diagnostic: ``--robots`` (default ``robots``),
    ``options(parser)`` adding the script's own and returning a check of the parsed
    arguments (an error message or None), ``--cache``, ``--tag``; ``run_robot(name,
    motion, args)`` on every development arm, then :func:`write_outputs`."""
    p = argparse.ArgumentParser(description=doc.splitlines()[0])
    p.add_argument("--robots", default=robots)
    check = options(p) if options is not None else None
    p.add_argument("--cache", default=str(OUT / "zoo_cache"))
    p.add_argument("--tag", default="")
    args = p.parse_args()
    bad = check(args) if check is not None else None
    if bad:
        p.error(bad)
    results = [run_robot(n, m, args)
               for n, m in development_robots(args.robots, stem + "_benchmark")]
    write_outputs(script, stem, args.tag, results, report)


def write_outputs(script: str, stem: str, tag: str, results: list, report) -> None:
    """Print ``report(results, command)`` and write it to ``benchmarks/out/{stem}{tag}.md``
    beside the JSON of the command and the results."""
    cmd = " ".join([f"python benchmarks/{script}", *sys.argv[1:]])
    text = report(results, cmd)
    print(text)
    (OUT / f"{stem}{tag}.md").write_text(text)
    save_json(f"{stem}{tag}.json", {"command": cmd, "robots": results})
    log(f"wrote {OUT / f'{stem}{tag}.md'}")
