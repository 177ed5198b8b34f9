"""Zoo benchmark: today's defaults judged on robots nobody tuned on (issue 11).

    python benchmarks/zoo_benchmark.py [--quick] [--split development|held-out|both]
        [--robots NAME,...] [--fa-hours 10] [--peer-fa-hours H] [--no-schunk] [--tag T]

Per robot of ``benchmarks/zoo_robots.py``: fit with the defaults
(``fit_model(rec, FitConfig(), calibrate=calibrate_model)``, in a forked child: wall
time and peak RSS), literal Algorithm 1 (``FitConfig(mode="literal")``), the explicit
regressor peer (``detection_common.RegressorPeer``, HGB per axis) and the oracle (exact
dynamics, min over the hidden contexts present in each trajectory). All four are
scored by the same code (``zoo_scoring``) on separate recordings: held-out M95 (eq. 22)
beside the zero predictor's, sensitivity (``pwmp.models.fit.evaluate``), fault episodes
of eqs. (30)-(32) (detection rate, median delay, localisation, chattering), alarm onsets
per hour on long healthy recordings. A fault is *detectable* when the oracle detects it.
Output: benchmarks/out/zoo{tag}.json, zoo{tag}.md, zoo_rates{tag}.png; progress on
stderr. See docs/zoo.md.
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import os
import resource
import sys
import time

import numpy as np
from _common import OUT, SCHUNK, log, machine, save_json
from detection_common import RegressorPeer
from pwmp.models.core.alarms import AlarmParams
from pwmp.models.core.errors import PwmpError
from pwmp.models.core.records import CalibrationConfig
from pwmp.models.fit import autotune as at
from pwmp.models.fit.fitting import FitConfig
from pwmp.models.sim.zoo import robot
from zoo_episodes import (
    FULL_GRID,
    calibration_split,
    episodes,
    fit_measured,
    precision,
    summarise_episodes,
    zero_m95,
)
from zoo_report import write_report
from zoo_robots import (DEVELOPMENT, HELD_OUT, SEEDS, TrainedRange, fit_contexts,
                        with_kinematics)
from zoo_schunk import run_schunk
from zoo_scoring import (
    ETA_FACTORS,
    Scored,
    calibrate,
    healthy_onsets_all,
    matched_factors,
    oracle_factory,
    scaled,
    usable,
)

#: oracle (features): exact dynamics on the fitted model's features; oracle-x: on the
#: simulator's exact (q, q̇, q̈); "@fa" variants: at the fitted model's false alarms
ORACLES = ("oracle", "oracle-x")


def parse():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--quick", action="store_true",
                   help="development smoke run: scara-1 and ur5-1, small data")
    p.add_argument("--split", default="both", choices=("development", "held-out", "both"))
    p.add_argument("--robots", default="", help="only these robots (comma list)")
    p.add_argument("--fa-hours", type=float, default=None,
                   help="healthy hours per robot for false alarms (default 10; quick 0.25)")
    p.add_argument("--peer-fa-hours", type=float, default=None,
                   help="score the HGB peer's false alarms on the first H hours only "
                   "(default: all of --fa-hours; its predict is most of the pass)")
    p.add_argument("--fa-max-rows", type=int, default=None,
                   help="cap the healthy false-alarm rows per robot (hours = rows/rate)")
    p.add_argument("--fit-trajectories", type=int, default=None,
                   help="fit trajectories per robot (default 16; quick 6)")
    p.add_argument("--rows-per-trajectory", type=int, default=None,
                   help="trajectory length in rows, clipped to 6-30 s (default 6000; "
                   "quick 1500)")
    p.add_argument("--merge", default="",
                   help="comma list of tags: combine their JSON into one report, no run")
    p.add_argument("--schunk", default=str(SCHUNK), metavar="PATH",
                   help="the real recording (default ../shared/data/schunk_lwa4p.csv.gz "
                   "beside the repository); skipped when absent")
    p.add_argument("--no-schunk", action="store_true")
    p.add_argument("--jobs", type=int, default=1,
                   help="robots run in parallel (forked processes; each fit forks its own)")
    p.add_argument("--cache", default=str(OUT / "zoo_cache"), metavar="DIR",
                   help="cache of the simulated recordings (keyed by robot, sizes, seed, "
                   "motion and the simulator's source); '' for none")
    p.add_argument("--fa-cache", action="store_true",
                   help="cache the false-alarm chunks too (about 350 bytes a row on disk: "
                   "10 h at 1 kHz is 12 GB); off: they are simulated again")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="override a FitConfig default of the fitted model (repeatable; "
                        "'calibration.KEY=VALUE' for its CalibrationConfig, which the "
                        "peer and the oracles are calibrated with too), e.g. --set th=0.5 "
                        "--set calibration.method=trajmax; for tuning on DEVELOPMENT robots")
    p.add_argument("--kinematics", action="store_true",
                   help="fit each simulated arm with its URDF's kinematics (library "
                   "rigid_body, FitConfig.urdf): what a user who knows the arm's geometry "
                   "but not its masses, tools, payloads or friction gives; SCARAs and "
                   "recordings without a URDF keep the configured library")
    p.add_argument("--declared-tools", action="store_true",
                   help="with --kinematics, give each arm's fit the number of tools it "
                   "changes between (FitConfig.payload_tools), as a user with a tool "
                   "changer declares it; one-tool arms keep the default")
    p.add_argument("--uncovered-fit", action="store_true",
                   help="the fit recording of before 2026-12-17: seed 11's drawn contexts, "
                   "not covering the robot's (zoo_robots.fit_contexts); for comparison")
    p.add_argument("--commission-hours", type=float, default=0.0, metavar="H",
                   help="also score every model with η re-set on H hours of another "
                   "healthy shift of the robot (pwmp.models.fit.commission; rules "
                   "COMMISSION_RULES), the polynomials and σ(x) unchanged (default 0: "
                   "not)")
    p.add_argument("--commission-max-rows", type=int, default=1_500_000, metavar="N",
                   help="cap the commissioning rows per robot (hours = rows/rate)")
    p.add_argument("--alarm", action="append", default=[], metavar="KEY=VALUE",
                   help="override an AlarmParams default of every model's alarms "
                   "(repeatable), e.g. --alarm on_delay=0.5; for tuning on DEVELOPMENT "
                   "robots")
    p.add_argument("--tag", default="")
    args = p.parse_args()
    args.fit_config = fit_config_or_exit(p, args.set)
    try:
        args.alarm_params = alarm_params_of(args.alarm)
    except ValueError as exc:
        p.error(str(exc))
    args.cache = args.cache or None
    if args.jobs < 1:
        p.error("--jobs must be >= 1")
    return args


def _coerce(name, text, default):
    """``text`` as the type of ``default`` (bool, int, float, str, tuple/list of floats)."""
    if isinstance(default, bool):
        if text.lower() not in ("true", "false", "1", "0"):
            raise ValueError(f"--set {name}: expected true/false, got {text!r}")
        return text.lower() in ("true", "1")
    if isinstance(default, (tuple, list)):
        vals = [float(v) for v in text.split(",") if v]
        return type(default)(int(v) if v.is_integer() and name == "axes" else v
                             for v in vals)
    return type(default)(text) if default is not None else text


def fit_config_of(pairs) -> FitConfig:
    """The default fit's FitConfig with ``KEY=VALUE`` overrides (``calibration.KEY`` into
    its CalibrationConfig map); a ValueError names an unknown key or a bad value."""
    base, cal = FitConfig(), {}
    fields = {f.name: getattr(base, f.name) for f in dataclasses.fields(FitConfig)}
    cal_fields = {f.name: getattr(CalibrationConfig(), f.name)
                  for f in dataclasses.fields(CalibrationConfig)}
    over = {}
    for pair in pairs:
        key, sep, text = pair.partition("=")
        if not sep:
            raise ValueError(f"--set {pair!r}: expected KEY=VALUE")
        try:
            if key.startswith("calibration."):
                sub = key.split(".", 1)[1]
                if sub not in cal_fields:
                    raise ValueError(f"--set: unknown CalibrationConfig key {sub!r}")
                cal[sub] = _coerce(sub, text, cal_fields[sub])
            elif key in fields and key != "calibration":
                over[key] = _coerce(key, text, fields[key])
            else:
                raise ValueError(f"--set: unknown FitConfig key {key!r}")
        except (TypeError, ValueError) as exc:
            raise ValueError(str(exc) if str(exc).startswith("--set") else
                             f"--set {pair!r}: {exc}") from None
    if cal:
        over["calibration"] = dict(base.calibration, **cal)
    return dataclasses.replace(base, **over)


def alarm_params_of(pairs) -> AlarmParams:
    """``AlarmParams()`` with ``KEY=VALUE`` overrides; a ValueError names an unknown key
    or a bad value (AlarmParams' own checks included)."""
    base = AlarmParams()
    over = {}
    for pair in pairs:
        key, sep, text = pair.partition("=")
        if not sep:
            raise ValueError(f"--alarm {pair!r}: expected KEY=VALUE")
        if key not in {f.name for f in dataclasses.fields(AlarmParams)}:
            raise ValueError(f"--alarm: unknown AlarmParams key {key!r}")
        try:
            over[key] = _coerce(key, text, getattr(base, key))
        except (TypeError, ValueError) as exc:
            raise ValueError(f"--alarm {pair!r}: {exc}") from None
    try:
        return dataclasses.replace(base, **over)
    except (PwmpError, ValueError) as exc:   # AlarmParams' own checks, in one line
        raise ValueError(f"--alarm: {exc}") from None


def fit_config_or_exit(parser, pairs) -> FitConfig:
    """:func:`fit_config_of`, a bad ``--set`` ending the parser in one line (exit 2)."""
    try:
        return fit_config_of(pairs)
    except ValueError as exc:
        parser.error(str(exc))


def sizes(args):
    """(fit trajectories, test, episodes, seconds per trajectory at rate)."""
    rows = args.rows_per_trajectory or (1500 if args.quick else 6000)

    def dur(rate):
        return float(np.clip(rows / rate, 6.0, 30.0))
    n_fit = args.fit_trajectories or (6 if args.quick else 16)
    return (n_fit, 2, 3, dur) if args.quick else (n_fit, 3, 4, dur)


def false_alarm_hours(bot, motion, models, cals, hours, dur, fit_model_, scan=(),
                      cache=None, chunk=20, hours_of=None, trained=None, extra=None,
                      params=None):
    """Alarm onsets per hour of each model on ``hours`` of healthy data, streamed in
    chunks of ``chunk`` trajectories over the shift (memory O(chunk)); for the models
    in ``scan`` also the onsets per axis at every η factor of ``ETA_FACTORS``
    (``onsets_at``, the same M). One feature build per chunk serves every model
    (``zoo_scoring.healthy_onsets_all``). ``hours_of``: fewer hours for some models
    ({name: hours}, whole chunks from the first; their hours are reported).
    ``trained``: the fit's :class:`zoo_robots.TrainedRange`; the onsets and hours of
    the trajectories within it are reported apart (``*_inside``). ``extra``: per-axis
    η factor vectors of some models ({name: [vector, ...]}), whose onsets per axis come
    back as ``onsets_extra`` (one row per vector). ``params``: the alarms'
    :class:`AlarmParams` (default ``AlarmParams()``). Progress on stderr: chunk i/n,
    elapsed, ETA."""
    n_traj = max(1, math.ceil(hours * 3600.0 / dur))
    n_chunks = math.ceil(n_traj / chunk)
    tot = {s.name: np.zeros(fit_model_.n_axes, dtype=int) for s in models}
    at_f = {s.name: np.zeros((len(ETA_FACTORS), fit_model_.n_axes), dtype=int)
            for s in models if s.name in scan}
    at_x = {n: np.zeros((len(v), fit_model_.n_axes), dtype=int)
            for n, v in (extra or {}).items()}
    rows = dict.fromkeys(tot, 0)
    tot_in = {n: np.zeros_like(v) for n, v in tot.items()}
    rows_in = dict.fromkeys(tot, 0)
    t0 = last = time.perf_counter()
    spent = dict.fromkeys(("simulation", "scoring"), 0.0)
    for i, c0 in enumerate(range(0, n_traj, chunk)):
        n = min(chunk, n_traj - c0)
        ts = time.perf_counter()
        rec, truth = simulated(bot, n, dur, SEEDS["false_alarms"] * 1000 + c0 // chunk,
                               motion, c0 * dur if hasattr(bot, "effects") else None,
                               cache)
        spent["simulation"] += time.perf_counter() - ts
        ts = time.perf_counter()
        TRUTHS[rec.source] = truth
        use = [s for s in models if i < math.ceil(
            max(1, math.ceil((hours_of or {}).get(s.name, hours) * 3600.0 / dur)) / chunk)]
        inside = None if trained is None else [
            k for k in rec.trajectory_ids() if trained.holds(truth, int(k))]
        for name, r in healthy_onsets_all(use, cals, rec, scan=set(at_f), params=params,
                                          inside=inside, extra=extra).items():
            tot[name] += r["onsets"]
            rows[name] += r["rows"]
            tot_in[name] += r.get("onsets_inside", 0)
            rows_in[name] += r.get("rows_inside", 0)
            if name in at_f:
                at_f[name] += r["onsets_at"]
            if name in at_x:
                at_x[name] += r["onsets_extra"]
        TRUTHS.pop(rec.source)
        spent["scoring"] += time.perf_counter() - ts
        now = time.perf_counter()
        if now - last >= 30.0 or i + 1 == n_chunks or i == 0:
            last = now
            el = now - t0
            log(f"  false alarms {bot.name}: chunk {i + 1}/{n_chunks} "
                f"({c0 + n}/{n_traj} trajectories), {el:.0f} s, "
                f"ETA {el / (i + 1) * (n_chunks - i - 1):.0f} s "
                f"(simulation {spent['simulation']:.0f} s, scoring {spent['scoring']:.0f} s)")
    dt = fit_model_.features.dt
    out = {n: {"onsets": int(v.sum()), "per_axis": v.tolist(),
               "hours": rows[n] * dt / 3600.0,
               "per_hour": v.sum() / (rows[n] * dt / 3600.0) if rows[n] else math.nan}
           for n, v in tot.items()}
    if trained is not None:   # within the fit's trained range of contexts
        for n, v in tot_in.items():
            h = rows_in[n] * dt / 3600.0
            out[n].update(onsets_inside=int(v.sum()), hours_inside=h,
                          per_hour_inside=v.sum() / h if h else math.nan)
    for n, v in at_f.items():
        out[n]["onsets_at"] = v
    for n, v in at_x.items():
        out[n]["onsets_extra"] = v
    return out, spent


def _sim_key() -> str:
    """Hash of the simulator's source: a cached recording is stale when it changes."""
    import hashlib
    from pathlib import Path

    import pwmp.models.sim as sim_pkg

    h = hashlib.sha1()
    for f in sorted(Path(sim_pkg.__path__[0]).glob("*.py")):
        h.update(f.read_bytes())
    return h.hexdigest()[:12]


def simulated(bot, n, dur, seed, motion, shift_start_s=None, cache=None, contexts=None):
    """``bot.simulate(...)``, cached as a pickle under ``cache`` (a folder; None: no
    cache) keyed by robot, sizes, seed, motion, shift start, the per-trajectory
    ``contexts`` (``zoo_robots.fit_contexts``) and the simulator's source."""
    import hashlib
    import pickle
    from pathlib import Path

    kw = {} if shift_start_s is None else {"shift_start_s": shift_start_s}
    if contexts is not None:
        kw["contexts"] = contexts
    if cache is None:
        return bot.simulate(n, dur, seed, motion=motion, **kw)
    ctx = ("" if contexts is None else
           "_c" + hashlib.sha1(repr(contexts).encode()).hexdigest()[:8])
    path = Path(cache) / (f"{bot.name}_{n}x{dur:g}_s{seed}_{motion or 'own'}_"
                          f"{shift_start_s}{ctx}_{_sim_key()}.pkl").replace(",", "+")
    if path.exists():
        return pickle.loads(path.read_bytes())
    out = bot.simulate(n, dur, seed, motion=motion, **kw)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(f".{os.getpid()}.tmp")
    tmp.write_bytes(pickle.dumps(out, protocol=pickle.HIGHEST_PROTOCOL))
    tmp.replace(path)
    return out


TRUTHS: dict = {}


class Phases:
    """Wall and CPU seconds (this process) of consecutive phases: ``done(name)``."""

    def __init__(self):
        self.t: dict = {}
        self._mark()

    def _mark(self):
        self._w, self._c = time.perf_counter(), time.process_time()

    def done(self, name):
        self.t[name] = [round(time.perf_counter() - self._w, 2),
                        round(time.process_time() - self._c, 2)]
        self._mark()


#: η rules of the commissioning shift (``--commission-hours``), label -> overrides of
#: the fit's CalibrationConfig: eq. (2) as fitted, the largest healthy M of the shift
#: (trajmax, q 1) bare and with a margin, and healthy alarm onsets per hour and axis
#: from the tail of M (rate: 0.015 is about issue 12's 0.1 per hour of a 6-7 axis arm)
COMMISSION_RULES = {"eq2": {}, "max": {"method": "trajmax", "quantile": 1.0},
                    "max1.25": {"method": "trajmax", "quantile": 1.0, "margin": 1.25},
                    "rate0.015": {"method": "rate", "rate_per_hour": 0.015},
                    "rate0.15": {"method": "rate", "rate_per_hour": 0.15}}


def commissioned_factors(bot, motion, models, cals, cal_cfg, args, dur):
    """Per model (fitted and the oracles), one per-axis η factor vector per rule of
    :data:`COMMISSION_RULES`: η re-set on ``--commission-hours`` of another healthy
    shift (seed ``SEEDS["commission"]``, from the shift's start) over η as fitted.
    The fitted model through the product's own
    :func:`pwmp.models.core.calibration.recalibrate_eta` (σ(x) and the metric
    unchanged, so a factor on the same M is exact); the oracles recalibrated by
    :func:`zoo_scoring.calibrate` on the same shift. Also returns the hours and the
    fitted model with σ(x) learned again on the shift's first half and η (eq. 2) on
    the rest (``recalibrate_eta(..., noise=True)``), a model of its own."""
    import copy

    from pwmp.models.core.calibration import recalibrate_eta
    from pwmp.models.fit.fitting import training_matrix

    secs = min(args.commission_hours * 3600.0, args.commission_max_rows / bot.rate_hz)
    n = max(1, math.ceil(secs / dur))
    rec, truth = simulated(bot, n, dur, SEEDS["commission"], motion,
                           0.0 if hasattr(bot, "effects") else None, args.cache)
    TRUTHS[rec.source] = truth
    out = {}
    try:
        for s in models:
            if s.name not in ("fitted", *ORACLES):
                continue
            old = at.etas(cals[s.name])
            vecs = []
            for over in COMMISSION_RULES.values():
                rule = dataclasses.replace(cal_cfg, **over)
                if s.oracle_of is None:
                    m = copy.deepcopy(s.model)
                    recalibrate_eta(m, *training_matrix(rec, m.features), rule)
                    new = usable([a.calibration for a in m.axes])
                else:
                    new = calibrate(s, rec, rule)
                for c_new, c_old in zip(new, cals[s.name]):
                    if c_new.metric is not None and c_old.metric is not None and \
                            c_new.metric != c_old.metric:
                        raise SystemExit(f"commissioning changed the metric of {s.name}: "
                                         "a factor on the same M would not be exact")
                f = at.etas(new) / old
                vecs.append(np.where(np.isfinite(f), f, 1.0))
            out[s.name] = vecs
        # σ(x) learned again on the first half of the shift, η (eq. 2) on the rest: M
        # changes, so this one is scored as a model of its own
        fitted = next(s for s in models if s.name == "fitted").model
        relearned = copy.deepcopy(fitted)
        try:
            recalibrate_eta(relearned, *training_matrix(rec, relearned.features),
                            cal_cfg, noise=True)
        except PwmpError as exc:   # a shift too short for two halves: said, not scored
            log(f"  commissioning {bot.name}: σ(x) not learned again: {exc}")
            relearned = None
    finally:
        TRUTHS.pop(rec.source, None)
    log(f"  commissioning {bot.name}: {n} trajectories ({n * dur / 3600:.2f} h); "
        + "; ".join(f"{k} {r}: η x {np.round(v, 2).tolist()}" for k, vs in out.items()
                    for r, v in zip(COMMISSION_RULES, vs)))
    return (out, n * dur / 3600.0,
            None if relearned is None else Scored("fitted+c:eq2σ", relearned))


def robot_fit_config(bot, args) -> FitConfig:
    """The fitted model's FitConfig for ``bot``: ``args.fit_config``, with the arm's
    URDF (library rigid_body) under ``--kinematics`` and its tools under
    ``--declared-tools``."""
    if not getattr(args, "kinematics", False):
        return args.fit_config
    cfg = with_kinematics(args.fit_config, bot)
    if getattr(args, "declared_tools", False) and getattr(bot, "n_tools", 1) > 1:
        cfg = dataclasses.replace(cfg, payload_tools=int(bot.n_tools))
    return cfg


def run_robot(name, motion, split, args):
    n_fit, n_test, n_ep, dur_of = sizes(args)
    bot = robot(name)
    dur = dur_of(bot.rate_hz)
    log(f"== {name} ({split}): {bot.n_axes} axes, {bot.rate_hz:g} Hz, motion "
        f"{motion or getattr(bot, 'default_motion', 'ptp')}, {n_fit} x {dur:g} s fit")
    sim, clock = {}, Phases()
    cover = None if args.uncovered_fit else fit_contexts(
        bot, n_fit, args.fit_config.calibration_holdout)
    for role, n in (("fit", n_fit), ("test", n_test), ("episodes", n_ep)):
        sim[role] = simulated(bot, n, dur, SEEDS[role], motion, cache=args.cache,
                              contexts=cover if role == "fit" else None)
        TRUTHS[sim[role][0].source] = sim[role][1]
    fit_rec = sim["fit"][0]
    trained = TrainedRange(sim["fit"][1])
    clock.done("simulation (fit, test, episodes)")
    res = {"robot": name, "split": split, "n_axes": bot.n_axes, "rate_hz": bot.rate_hz,
           "motion": motion, "trajectory_s": dur, "fit_rows": fit_rec.n_samples,
           "fit_covers": cover is not None, "trained_range": trained.to_dict(),
           "outside_trained_range": {r: trained.outside_share(sim[r][1])
                                     for r in ("test", "episodes")}}
    cfg = robot_fit_config(bot, args)
    res["library"] = cfg.library
    fitted, res["fitted"] = fit_measured(fit_rec, cfg, f"{name} defaults")
    literal, res["literal"] = fit_measured(fit_rec, FitConfig(mode="literal"),
                                           f"{name} literal")
    if fitted is None:
        return res
    clock.done("fits (forked children)")
    ids = fit_rec.trajectory_ids()
    poly_ids, cal_ids = calibration_split(ids, cfg)
    cal_rec = fit_rec.select_trajectories(cal_ids)
    scale = [a.y_scale for a in fitted.axes]
    t0 = time.perf_counter()
    peer = RegressorPeer(fitted.features, scale).fit(
        fit_rec.select_trajectories(poly_ids),
        max_iter=60 if args.quick else 200, max_rows=15000 if args.quick else 40000)
    res["peer"] = {"fit_wall_s": time.perf_counter() - t0}
    models = [Scored("fitted", fitted)]
    if literal is not None:
        models.append(Scored("literal", literal))
    models += [Scored("hgb", peer)] + [
        Scored(o, None, oracle_factory(bot, TRUTHS, fitted.features, scale,
                                       exact=o == "oracle-x")) for o in ORACLES]
    cals = {s.name: usable([a.calibration for a in s.model.axes])
            for s in models if s.name in ("fitted", "literal")}
    for s in models[-3:]:
        cals[s.name] = calibrate(s, cal_rec, CalibrationConfig.from_dict(
            cfg.calibration))
    test_rec = sim["test"][0]
    res["zero_m95"] = zero_m95(fitted, test_rec)
    for s in models:
        m95, sens = precision(s, test_rec)
        res.setdefault(s.name, {}).update(m95=m95, sensitivity=sens)
    clock.done("peer fit, calibration, precision")
    excitation = at.Excitation(fit_rec)
    ep = episodes(models, cals, sim["episodes"][0], FULL_GRID, excitation,
                  args.alarm_params)
    hours = args.fa_hours if args.fa_hours is not None else (0.25 if args.quick else 10.0)
    if args.fa_max_rows:
        hours = min(hours, args.fa_max_rows / bot.rate_hz / 3600.0)
    clock.done("episodes")
    extra, relearned = None, []
    if args.commission_hours > 0:
        extra, res["commission_hours"], r = commissioned_factors(
            bot, motion, models, cals, CalibrationConfig.from_dict(cfg.calibration),
            args, dur)
        if r is not None:
            relearned = [r]
            cals[r.name] = usable([a.calibration for a in r.model.axes])
        clock.done("commissioning")
    fa, spent = false_alarm_hours(bot, motion, models + relearned, cals, hours, dur, fitted,
                                  scan=set(ORACLES),
                                  cache=args.cache if args.fa_cache else None,
                                  hours_of=None if args.peer_fa_hours is None else
                                  {"hgb": min(hours, args.peer_fa_hours)},
                                  trained=trained, extra=extra,
                                  params=args.alarm_params)
    f = fa["fitted"]
    res["outside_trained_range"]["false_alarm_hours"] = (
        1.0 - f["hours_inside"] / f["hours"] if f["hours"] else math.nan)
    clock.done("false alarms")
    clock.t.update({f"  false alarms {k} (wall)": [round(v, 2)] * 2
                    for k, v in spent.items()})
    # the oracles at the fitted model's false-alarm rate: per axis, the smallest η
    # factor with no more healthy onsets than the fitted model on the same data
    def rescaled(name, key, f, on):
        """Model ``name`` with η_a × f[a] as ``key``: its calibrations, its healthy
        onsets ``on`` per axis (counted on the same M) and its Scored."""
        base = next(s for s in models if s.name == name)
        cals[key] = scaled(cals[name], f)
        h = fa[name]["hours"]
        fa[key] = {"onsets": int(on.sum()), "per_axis": on.tolist(), "hours": h,
                   "eta_factors": f.tolist(), "per_hour": on.sum() / h if h else math.nan}
        return Scored(key, base.model, base.oracle_of)

    matched = []
    for o in ORACLES:
        scan = fa[o].pop("onsets_at")
        f = matched_factors(scan, fa["fitted"]["per_axis"])
        on = np.array([scan[ETA_FACTORS.index(x), a] for a, x in enumerate(f)])
        matched.append(rescaled(o, f"{o}@fa", f, on))
    for name, vecs in (extra or {}).items():   # η re-set on the commissioning shift
        for rule, f, on in zip(COMMISSION_RULES, vecs, fa[name].pop("onsets_extra")):
            matched.append(rescaled(name, f"{name}+c:{rule}", f, on))
    matched += relearned
    ep.update(episodes(matched, cals, sim["episodes"][0], FULL_GRID, excitation,
                       args.alarm_params))
    res["episodes"] = {f"{n}|{k}|{s:g}": v for (n, k, s), v in
                       summarise_episodes(ep, [s.name for s in models + matched]).items()}
    res["false_alarms"] = fa
    clock.done("matched episodes")
    res["timing_s"] = clock.t   # phase -> [wall s, CPU s of this process]
    res["peak_rss_gb"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2**20
    for r in sim.values():
        TRUTHS.pop(r[0].source, None)
    return res


# ------------------------------------------------------------------ report



def merge(tags, out_tag):
    import json

    results, metas = [], []
    for t in tags:
        d = json.loads((OUT / f"zoo{t}.json").read_text())
        results += d["robots"]
        metas.append(d["meta"])
    order = {"development": 0, "held-out": 1}
    results.sort(key=lambda r: order[r["split"]])
    meta = dict(metas[0], merged=tags, wall_s=sum(m["wall_s"] for m in metas),
                argv=["--merge", ",".join(tags), "--tag", out_tag],
                runs=[m.get("argv") for m in metas])
    print(write_report(results, meta, out_tag))
    save_json(f"zoo{out_tag}.json", {"meta": meta, "robots": results})


def _cpu_s() -> float:
    """User + system CPU seconds of this process and its waited-for children."""
    me, kids = (resource.getrusage(w) for w in (resource.RUSAGE_SELF,
                                                 resource.RUSAGE_CHILDREN))
    return me.ru_utime + me.ru_stime + kids.ru_utime + kids.ru_stime


def timed_robot(item, args):
    name, motion, split = item
    r0, c0 = time.perf_counter(), _cpu_s()
    res = run_robot(name, motion, split, args)
    res["wall_s"] = time.perf_counter() - r0
    res["cpu_s"] = _cpu_s() - c0   # this process and its finished fit children
    log(f"   {name} done in {res['wall_s']:.0f} s ({res['cpu_s']:.0f} CPU s), peak RSS "
        f"{res.get('peak_rss_gb', math.nan):.2f} GB; "
        + ", ".join(f"{k} {v[0]:.0f} s" for k, v in res.get("timing_s", {}).items()))
    return res


def main():
    args = parse()
    if args.merge:
        return merge(args.merge.split(","), args.tag)
    t0 = time.perf_counter()
    lists = []
    if args.split in ("development", "both"):
        lists += [(n, m, "development") for n, m in DEVELOPMENT]
    if args.split in ("held-out", "both"):
        lists += [(n, m, "held-out") for n, m in HELD_OUT]
    only = [r for r in args.robots.split(",") if r]
    if only:
        lists = [x for x in lists if x[0] in only]
    if args.quick and not only:  # for developing: two development robots, no held-out
        lists = [x for x in lists if x[0] in ("scara-1", "ur5-1")]
    results = []
    if args.jobs == 1 or len(lists) == 1:
        for item in lists:
            results.append(timed_robot(item, args))
            save_json(f"zoo{args.tag}.partial.json", {"robots": results})
    else:
        import multiprocessing as mp
        from concurrent.futures import ProcessPoolExecutor, as_completed

        # non-daemonic workers (each fit forks a child), the robots with most axes
        # first (longest fits); results in list order
        order = sorted(range(len(lists)), key=lambda i: -robot(lists[i][0]).n_axes)
        done = {}
        with ProcessPoolExecutor(args.jobs, mp_context=mp.get_context("fork")) as pool:
            futures = {pool.submit(timed_robot, lists[i], args): i for i in order}
            for f in as_completed(futures):
                done[futures[f]] = f.result()
                save_json(f"zoo{args.tag}.partial.json",
                          {"robots": [done[i] for i in sorted(done)]})
        results = [done[i] for i in range(len(lists))]
    if not args.no_schunk and args.split in ("held-out", "both") and \
            ("schunk" in only if only else not args.quick):
        r0 = time.perf_counter()
        s = run_schunk(args)
        if s is not None:
            s["wall_s"] = time.perf_counter() - r0
            results.append(s)
    meta = {"machine": machine(), "quick": args.quick, "split": args.split,
            "fa_hours": args.fa_hours, "jobs": args.jobs, "argv": sys.argv[1:], "wall_s": time.perf_counter() - t0,
            "fit_config": vars(args.fit_config), "set": args.set, "alarm": args.alarm,
            "kinematics": args.kinematics, "declared_tools": args.declared_tools, "grid": FULL_GRID,
            "schunk": args.schunk}
    text = write_report(results, meta, args.tag)
    print(text)
    save_json(f"zoo{args.tag}.json", {"meta": meta, "robots": results})


if __name__ == "__main__":
    main()
