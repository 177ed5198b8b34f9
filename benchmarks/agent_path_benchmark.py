"""CPU cost of the agent's per-message path, stage by stage (no zenoh, one thread).

    python benchmarks/agent_path_benchmark.py [--quick] [--compare JSON]

The worker path of the agent — callback → inbox → decode (:mod:`pwmp.agent.wire`) →
join (:mod:`pwmp.agent.join`) → pipeline (:mod:`pwmp.models.core.pipeline`: features,
model errors with the noise scale, detector) → encoded outputs into the output queue —
fed with the payloads of ``benchmarks/agent_benchmark.py`` (the same fitted model, 4
axes, bias faults that raise and clear alarms), for four message shapes: separate
``joint_states`` + ``joint_torques`` messages ("pair") or one ``joint_samples``
message ("samples"), one sample a message or batches of 25.

Each stage is timed in its own pass over the whole stream (thread CPU time, the best of
``--rounds`` passes with fresh state, spread over the run), so the figures are CPU µs
per sample, not wall time: the machine may be shared. ``callback+queue`` is the
runtime's input callback (:func:`pwmp.agent.worker.input_handler`) into its
:class:`pwmp.agent.inbox.Inbox`; ``worker`` the public zenoh-free worker
(:meth:`pwmp.agent.worker.AgentWorker.step` and ``due_residuals``, outputs encoded and
handed to a :class:`pwmp.agent.outbox.Outbox`, callbacks included) on one drained tick
at a time, ``worker paced`` the same with a 2 ms sleep per message (caches gone cold,
as at 250 Hz in real time) and ``worker backlog`` one step per 10 ticks (the coalescing
of a busy agent).

Every figure is also given as a multiple of ``bare``: copying the payload, one
``msgpack.unpackb`` and a ``queue.Queue`` put/get per message — a yardstick measured in
the same process that no change to the agent touches, so that runs on a loaded machine
and runs of different code compare through it. ``--compare JSON`` prints after/before
ratios of the ``× bare`` figures against an earlier run's JSON (e.g. one on the code
before a change, same model file via ``--model``).

Writes ``benchmarks/out/agent_path_benchmark[_quick].json``.
"""

from __future__ import annotations

import argparse
import gc
import json
import queue
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
from _common import log, machine, save_json, table  # noqa: E402

import msgpack  # noqa: E402
import numpy as np  # noqa: E402

import pwmp.agent  # noqa: E402
from pwmp.agent import wire  # noqa: E402
from pwmp.agent.counters import Counters  # noqa: E402
from pwmp.agent.inbox import Inbox  # noqa: E402
from pwmp.agent.ingest import merge_segments  # noqa: E402
from pwmp.agent.join import Joiner  # noqa: E402
from pwmp.agent.outbox import Outbox  # noqa: E402
from pwmp.agent.worker import AgentWorker, input_handler  # noqa: E402
from pwmp.models.core.features import StreamingFeatures  # noqa: E402
from pwmp.models.core.modelfile import load_model  # noqa: E402
from pwmp.models.core.pipeline import RobotPipeline, build_detector  # noqa: E402

MODES = (("pair", 1), ("pair", 25), ("samples", 1), ("samples", 25))
DECODE = {"joint_states": "decode_joint_states", "joint_torques": "decode_joint_torques",
          "joint_samples": "decode_joint_samples"}
ADD = {"joint_states": "add_states", "joint_torques": "add_torques",
       "joint_samples": "add_samples"}
STAGES = ("bare", "callback+queue", "decode", "join", "features", "model errors",
          "  of which candidates", "detector", "pipeline", "worker", "worker paced",
          "worker backlog")


# --------------------------------------------------------------------------- data


def messages(rec, n_ticks: int, batch: int, kind: str) -> list[list[tuple[str, bytes]]]:
    """Per tick, the messages ``(key suffix, msgpack payload)`` of rows
    ``[k·batch, (k+1)·batch)`` at t = row·dt (data from ``rec``, cyclically)."""
    from agent_benchmark import tick_fields

    pack = msgpack.Packer(use_bin_type=True).pack
    ticks = []
    for k in range(n_ticks):
        t, seq, q, tau = tick_fields(rec, k, batch)
        if kind == "pair":
            ticks.append([("joint_states", pack({"t": t, "q": q, "seq": seq})),
                          ("joint_torques", pack({"t": t, "tau": tau, "seq": seq}))])
        else:
            ticks.append([("joint_samples",
                           pack({"t": t, "q": q, "tau": tau, "seq": seq}))])
    return ticks


class _Key:
    __slots__ = ("k",)

    def __init__(self, k):
        self.k = k

    def __str__(self):
        return self.k


class FakeSample:
    """What the runtime's callback reads of a ``zenoh.Sample``."""

    __slots__ = ("encoding", "key_expr", "payload")

    def __init__(self, key: str, payload: bytes):
        self.key_expr = _Key(key)
        self.payload = payload
        self.encoding = wire.MSGPACK


class FakePublisher:
    def __init__(self):
        self.n = 0

    def put(self, payload) -> None:
        self.n += 1


class WorkerPath:
    """One robot's worker path as the runtime's worker thread runs it, without zenoh:
    callback → inbox → :meth:`AgentWorker.step` → encoded outputs → output queue."""

    def __init__(self, model_path: Path):
        from pwmp.agent.config import AgentConfig, RobotConfig
        from pwmp.agent.runtime import default_pipeline_factory

        rc = RobotConfig("b0", model_path, "robots")
        self.cfg = cfg = AgentConfig(robots=(rc,))
        self.worker = AgentWorker(cfg, [default_pipeline_factory(rc, cfg)])
        self.inbox = Inbox(cfg.queue_size)
        self.outbox = Outbox(cfg.output_queue_size, Counters())
        self.callback = input_handler(0, Counters(), self.inbox.put, time.monotonic)
        self.pubs: dict[str, FakePublisher] = {}

    def step(self) -> None:
        """One worker step on everything in the inbox."""
        worker, fmt, pubs = self.worker, self.cfg.format, self.pubs
        put = self.outbox.put
        outs = worker.step(self.inbox.take(1 << 30, 0.0), time.monotonic())
        outs += worker.due_residuals(time.monotonic())
        for out in outs:
            pub = pubs.get(out.key) or pubs.setdefault(out.key, FakePublisher())
            put(pub, out.payload(fmt), out.droppable)
        self.outbox.drain()


# --------------------------------------------------------------------------- passes


def timed(setup, run):
    """A pass: ``run(setup())``, returning its thread CPU seconds (setup excluded)."""
    def one() -> float:
        state = setup()
        c0 = time.thread_time()
        cpu = run(state)
        return time.thread_time() - c0 if cpu is None else cpu
    return one


def stage_passes(model_path: Path, model, ticks, paced_ticks: int) -> dict:
    """One timed pass per stage over ``ticks`` (see the module docstring); the inputs
    of each stage are prepared here, outside the timing."""
    n_axes = model.n_axes
    flat = [m for tick in ticks for m in tick]
    passes = {}

    # bare: payload copy + msgpack + queue put/get
    def bare(q):
        unpack, put, get = msgpack.unpackb, q.put_nowait, q.get_nowait
        for _, payload in flat:
            put(unpack(bytes(payload), raw=False, strict_map_key=False))
            get()
    passes["bare"] = timed(lambda: queue.Queue(maxsize=8192), bare)

    order = [FakeSample(f"robots/b0/{key}", p) for key, p in flat]

    def callbacks(path):
        cb, take = path.callback, path.inbox.take
        for s in order:
            cb(str(s.key_expr), s)       # the subscriber's lambda (pwmp.agent.runtime)
            take(1, 0.0)
    passes["callback+queue"] = timed(lambda: WorkerPath(model_path), callbacks)

    decoders = {k: getattr(wire, v) for k, v in DECODE.items()}

    def decode(_):
        for key, payload in flat:
            decoders[key](payload, n_axes)
    passes["decode"] = timed(lambda: None, decode)
    decoded = [[(key, decoders[key](p, n_axes)) for key, p in tick] for tick in ticks]

    def join(j):
        adds = {k: getattr(j, v) for k, v in ADD.items()}
        for tick in decoded:
            segs = []
            for key, batch in tick:
                segs.extend(adds[key](batch))
            merge_segments(segs)
    passes["join"] = timed(Joiner, join)
    j = Joiner()
    segments = []
    for tick in decoded:
        segs = []
        for key, batch in tick:
            segs.extend(getattr(j, ADD[key])(batch))
        segments.extend(merge_segments(segs))

    uses_qd = bool(model.metadata.get("training", {}).get("uses_qd", False))

    def features(f):
        for s in segments:
            f.update(s.t, s.q, s.tau, s.qd if uses_qd else None)
    passes["features"] = timed(
        lambda: StreamingFeatures(model.features, has_qd=uses_qd), features)
    f = StreamingFeatures(model.features, has_qd=uses_qd)
    feats = [f.update(s.t, s.q, s.tau, s.qd if uses_qd else None) for s in segments]
    feats = [x for x in feats if x[0].shape[0]]

    def errors(_):
        for _, x, tau in feats:
            model.detection_errors(x, tau)
    passes["model errors"] = timed(lambda: None, errors)

    def candidates(_):
        for _, x, tau in feats:
            model.candidate_errors(x, tau)
    passes["  of which candidates"] = timed(lambda: None, candidates)
    cands = [(t, model.detection_errors(x, tau)) for t, x, tau in feats]

    def detect(det):
        for t, c in cands:
            det.update(t, c)
    passes["detector"] = timed(lambda: build_detector(model), detect)

    def pipeline(p):
        for s in segments:
            p.update(s.t, s.q, s.tau, s.qd)
    passes["pipeline"] = timed(lambda: RobotPipeline(model), pipeline)

    by_tick = [[FakeSample(f"robots/b0/{key}", p) for key, p in tick] for tick in ticks]

    def worker(path, every=1, pause=0.0, timed_from=0):
        """Callbacks then one worker step per ``every`` ticks; returns the thread CPU
        time of the ticks from ``timed_from`` on, which sleep ``pause`` s after each
        message when ``pause`` (caches go cold in between)."""
        cb, step = path.callback, path.step
        pending, cpu = 0, 0.0
        for k, tick in enumerate(by_tick):
            on = k >= timed_from
            c0 = time.thread_time()
            for s in tick:
                cb(str(s.key_expr), s)
                if pause and on:
                    cpu += time.thread_time() - c0
                    time.sleep(pause)
                    c0 = time.thread_time()
            pending += 1
            if pending == every or k == len(by_tick) - 1:
                step()
                pending = 0
            if on:
                cpu += time.thread_time() - c0
        return cpu
    passes["worker"] = timed(lambda: WorkerPath(model_path), worker)
    # paced: only the last ``paced_ticks`` ticks sleep (and are timed); scaled to all
    start = len(by_tick) - min(paced_ticks, len(by_tick))
    scale = len(by_tick) / (len(by_tick) - start)
    passes["worker paced"] = timed(
        lambda: WorkerPath(model_path),
        lambda rt: scale * worker(rt, pause=0.002, timed_from=start))
    passes["worker backlog"] = timed(lambda: WorkerPath(model_path),
                                     lambda rt: worker(rt, every=10))
    return passes


def run_all(model_path: Path, quick: bool, rounds: int) -> dict:
    """Every stage of every shape once per round, rounds spread over the run; the
    least CPU time of each is kept (the machine's other load only ever adds)."""
    from agent_benchmark import fault_data

    model = load_model(model_path)
    rec = fault_data(40.0)
    n_samples = 3000 if quick else 10000
    shapes = []
    for kind, batch in MODES:
        n_ticks = n_samples // batch
        ticks = messages(rec, n_ticks, batch, kind)
        paced_ticks = min(n_ticks, (600 if quick else 1500) // len(ticks[0]))
        shapes.append((kind, batch, sum(map(len, ticks)),
                       stage_passes(model_path, model, ticks, paced_ticks)))
    gc.collect()
    gc.freeze()
    best = [dict.fromkeys(STAGES, np.inf) for _ in shapes]
    for r in range(rounds):
        log(f"round {r + 1}/{rounds}")
        for (_, _, _, passes), b in zip(shapes, best):
            for stage in STAGES:
                # the yardstick is short: sampled more often, its minimum is stable
                for _ in range(5 if stage == "bare" else 1):
                    b[stage] = min(b[stage], passes[stage]())
    results = []
    for (kind, batch, n_msg, _), cpu in zip(shapes, best):
        results.append({
            "kind": kind, "batch": batch, "samples": n_samples, "messages": n_msg,
            "cpu_s": cpu,
            "us_per_sample": {k: 1e6 * v / n_samples for k, v in cpu.items()},
            "us_per_message": {k: 1e6 * v / n_msg for k, v in cpu.items()},
            "x_bare": {k: v / cpu["bare"] for k, v in cpu.items()},
        })
    return {"code": str(Path(pwmp.agent.__file__).resolve().parent),
            "machine": machine(), "quick": quick, "rounds": rounds,
            "results": results}


def print_table(res: dict, ref: dict | None = None) -> str:
    headers = ["messages", "batch", "stage", "us/sample", "us/message", "x bare"]
    if ref is not None:
        headers += ["before us/sample", "before x bare", "after/before"]
    rows = []
    for r in res["results"]:
        rr = None if ref is None else next(
            x for x in ref["results"] if x["kind"] == r["kind"]
            and x["batch"] == r["batch"])
        for stage in STAGES:
            row = [r["kind"], r["batch"], stage, f"{r['us_per_sample'][stage]:.1f}",
                   f"{r['us_per_message'][stage]:.1f}", f"{r['x_bare'][stage]:.2f}"]
            if rr is not None:
                row += [f"{rr['us_per_sample'][stage]:.1f}",
                        f"{rr['x_bare'][stage]:.2f}",
                        f"{r['x_bare'][stage] / rr['x_bare'][stage]:.2f}"]
            rows.append(row)
    return table(headers, rows)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true", help="3 000 samples a shape (~1 min)")
    ap.add_argument("--rounds", type=int,
                    help="passes per stage, spread over the run (best kept)")
    ap.add_argument("--model", type=Path, help="model file (default: fit the one of "
                    "agent_benchmark.py into a temporary folder)")
    ap.add_argument("--compare", type=Path, metavar="JSON",
                    help="an earlier run's JSON: print after/before ratios")
    args = ap.parse_args(argv)
    rounds = args.rounds or (3 if args.quick else 5)
    ref = None
    if args.compare is not None:
        ref = json.loads(args.compare.read_text())
        if ref.get("quick") != args.quick:
            raise SystemExit(f"--compare {args.compare}: quick={ref.get('quick')}, "
                             f"this run quick={args.quick}")
    model_path = args.model
    if model_path is None:
        from agent_benchmark import fit_model

        folder = Path(tempfile.mkdtemp(prefix="pwmp-path-bench-"))
        log(f"fitting the benchmark model into {folder}")
        model_path = folder / "bench.pwmp"
        fit_model(model_path)
    log(f"run on {Path(pwmp.agent.__file__).resolve().parent}")
    res = run_all(model_path, args.quick, rounds)
    tab = print_table(res, ref)
    print(tab)
    print(f"thread CPU time per pass, best of {rounds} rounds; x bare = the stage / "
          "(payload copy + msgpack.unpackb + queue put/get) in the same process")
    res["table"] = tab
    if ref is not None:
        res["compared_with"] = {"file": str(args.compare), "code": ref.get("code")}
    save_json(f"agent_path_benchmark{'_quick' if args.quick else ''}.json", res)
    return 0


if __name__ == "__main__":
    sys.exit(main())
