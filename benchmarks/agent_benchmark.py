"""How much one pwmp agent sustains on loopback, and how fast an alarm comes out.

Set-up: an in-process zenoh router on 127.0.0.1 (free port); the agent as a separate
process (``pwmp agent --config``) so that its CPU time and RSS are its own; generator
processes (this script with ``--generator``, each its own zenoh session, the robots
split between them: ``--generators``, by default one per 12 000 messages/s, at most 4)
publish every robot's ``joint_states`` + ``joint_torques`` at 250 Hz real time (one
sample a message, or batches of 25); this process subscribes to the alarms.

Per configuration (1, 10, 100 robots × 4 axes; batch 1 and 25):

- offered and achieved samples/s (the generator's own pace), samples processed by the
  agent per second, lost samples (sent − processed; the agent's own drop counters —
  queue overflow, join drops, rejections — are kept beside) — must be 0;
- agent CPU share (utime + stime over the publishing window / wall time; 100 % = one
  core) and CPU µs per sample, with the ratio against the 1-robot run of the same batch
  size (the baseline measured in this same process);
- agent peak RSS (VmHWM);
- what limited a run that did not carry its load: ``generator`` (the generators sent
  < 98 % of the offered rate; their CPU share says whether they were CPU-bound),
  ``agent`` (it lost samples, or finished more than 1 s after the last publish),
  ``machine`` (besides, all cores were ≥ 95 % busy, other jobs included);
- end-to-end latency publish-sample → receive-the-alarm-it-triggers: each robot's data
  carry bias faults that make the alarms go active and clear; an alarm event at row r is
  triggered by the sample that completes the stencil of row r (row r + h), whose
  publish time is known. Bus baseline: the same path for a bare message (put →
  router → subscriber) without the agent.

Targets (reported PASS/FAIL): 100 robots × 4 axes at 250 Hz on one core with batches
(CPU share < 100 %, nothing lost); p99 latency < 5 ms at 250 Hz single-sample; RSS <
150 MB.

    python benchmarks/agent_benchmark.py [--quick]

Writes ``benchmarks/out/agent_benchmark[_quick].json`` and ``.png``.
"""

from __future__ import annotations

import argparse
import json
import os
import queue
import subprocess
import sys
import tempfile
import threading
import time
from collections import Counter
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import msgpack
import zenoh
from _common import OUT, REPO, log, machine, save_json, table

from pwmp.agent import wire
from pwmp.agent.demo_live import client_config, free_port, loopback_router_config
from pwmp.agent.replay import wait_matching

RATE = 250.0
DT = 1.0 / RATE
GROUPS = 4          # distinct data phases shared by the robots (precomputed payloads)
WAIT = 30.0
TICK = os.sysconf("SC_CLK_TCK")


# --------------------------------------------------------------------------- data


def fit_model(path: Path):
    from pwmp.models.core.calibration import calibrate_model
    from pwmp.models.fit.fitting import FitConfig, fit_model
    from pwmp.models.core.modelfile import load_model, save_model
    from pwmp.models.sim.simulate import simulate

    model = fit_model(simulate(6, 20.0, seed=1),
                      FitConfig(th=0.3, degree=2, jobs=1, max_iter=300),
                      calibrate=calibrate_model)
    save_model(model, path)
    return load_model(path)


def fault_data(seconds: float):
    """One long trajectory with alternating bias faults on axis 1 (alarms that go
    active and clear every few seconds)."""
    from pwmp.models.sim.faults import inject_fault
    from pwmp.models.sim.simulate import simulate

    rec = simulate(1, seconds, seed=11)
    t = 1.0
    while t + 1.5 < seconds:     # 1.5 s of fault, then time for M to clear
        rec = inject_fault(rec, "bias", 1, 3.0, t, t + 1.5)
        t += 5.0
    return rec


def tick_fields(rec, k: int, batch: int, offset: int = 0):
    """(t, seq, q, tau) of tick k: rows [k·batch, (k+1)·batch) at t = row·dt, data from
    row + offset of ``rec`` (cyclically); scalars and flat lists for one sample."""
    rows = np.arange(k * batch, (k + 1) * batch)
    data = (rows + offset) % rec.n_samples
    if batch == 1:
        return (float(rows[0] * DT), int(rows[0]), rec.q[data[0]].tolist(),
                rec.tau[data[0]].tolist())
    return (rows * DT).tolist(), rows.tolist(), rec.q[data].tolist(), rec.tau[data].tolist()


def payloads(rec, n_ticks: int, batch: int, offset: int):
    """msgpack (states, torques) per tick (:func:`tick_fields`)."""
    pack = msgpack.Packer(use_bin_type=True).pack
    out = []
    for k in range(n_ticks):
        t, seq, q, tau = tick_fields(rec, k, batch, offset)
        out.append((pack({"t": t, "q": q, "seq": seq}),
                    pack({"t": t, "tau": tau, "seq": seq})))
    return out


# --------------------------------------------------------------------------- generators


def generator_main(spec_file: str) -> int:
    """A generator process: publish the robots of ``spec`` at 250 Hz from the start
    time read on stdin; write the publish times and this process' CPU time."""
    import pickle

    spec = json.loads(Path(spec_file).read_text())
    pays = pickle.loads(Path(spec["payloads"]).read_bytes())
    robots, groups = spec["robots"], spec["groups"]
    n_ticks, period = spec["n_ticks"], spec["period"]
    with zenoh.open(client_config(spec["endpoint"])) as session:
        pubs = []
        for i in robots:
            pubs.append(tuple(session.declare_publisher(
                f"robots/b{i}/{key}", congestion_control=zenoh.CongestionControl.BLOCK)
                for key in ("joint_states", "joint_torques")))
        for ps, pt in pubs:
            if not (wait_matching(ps, WAIT) and wait_matching(pt, WAIT)):
                print("unrouted", flush=True)
                return 1
        print("ready", flush=True)
        t0 = float(sys.stdin.readline())
        sent_at = np.full((len(robots), n_ticks), np.nan)
        wake = threading.Event()
        delay = t0 - time.monotonic()
        if delay > 0:
            wake.wait(delay)
        cpu0, ticks = time.process_time(), 0
        for k in range(n_ticks):
            delay = t0 + k * period - time.monotonic()
            if delay > 0:
                wake.wait(delay)
            for j, (ps, pt) in enumerate(pubs):
                s_pay, t_pay = pays[groups[j]][k]
                ps.put(s_pay)
                pt.put(t_pay)
                sent_at[j, k] = time.monotonic()
            ticks = k + 1
            if time.monotonic() - t0 > spec["stop_wall"]:
                break
        end, cpu = time.monotonic(), time.process_time() - cpu0
        np.savez(spec["out"], sent_at=sent_at, ticks=ticks, end=end, cpu=cpu)
        for ps, pt in pubs:
            ps.undeclare()
            pt.undeclare()
    print("done", flush=True)
    return 0


class Generators:
    """``n`` generator processes sharing the robots; ``start()`` gives them one start
    time, ``join()`` collects publish times (robot × tick), ticks, CPU and end."""

    def __init__(self, endpoint: str, payload_file: Path, n_robots: int, n_gen: int,
                 n_ticks: int, period: float, stop_wall: float, folder: Path):
        chunks = [c.tolist() for c in np.array_split(np.arange(n_robots), n_gen)
                  if c.size]
        self.procs, self.outs, self.robots = [], [], chunks
        env = dict(os.environ, PYTHONPATH=os.pathsep.join(
            [str(REPO), os.environ.get("PYTHONPATH", "")]))
        for g, robots in enumerate(chunks):
            out = folder / f"gen_{g}.npz"
            spec = folder / f"gen_{g}.json"
            spec.write_text(json.dumps({
                "endpoint": endpoint, "payloads": str(payload_file), "robots": robots,
                "groups": [i % GROUPS for i in robots], "n_ticks": n_ticks,
                "period": period, "stop_wall": stop_wall, "out": str(out)}))
            self.outs.append(out)
            self.procs.append(subprocess.Popen(
                [sys.executable, str(Path(__file__).resolve()), "--generator", str(spec)],
                stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True, env=env))
        for p in self.procs:
            line = _readline(p, 2 * WAIT)
            if line.strip() != "ready":
                self.kill()
                raise RuntimeError(f"generator did not start: {line!r}")

    def start(self, t0: float) -> None:
        for p in self.procs:
            p.stdin.write(f"{t0!r}\n")
            p.stdin.flush()

    def join(self, timeout: float) -> dict:
        for p in self.procs:
            line = _readline(p, timeout)
            if line.strip() != "done":
                self.kill()
                raise RuntimeError(f"generator failed: {line!r}")
            p.wait(timeout=WAIT)
        res = [np.load(o) for o in self.outs]
        n_robots = sum(len(r) for r in self.robots)
        sent_at = np.full((n_robots, res[0]["sent_at"].shape[1]), np.nan)
        for robots, r in zip(self.robots, res):
            sent_at[robots] = r["sent_at"]
        return {"sent_at": sent_at, "end": max(float(r["end"]) for r in res),
                "cpu": [float(r["cpu"]) for r in res]}

    def kill(self) -> None:
        for p in self.procs:
            if p.poll() is None:
                p.kill()
                p.wait(timeout=WAIT)


def _readline(p: subprocess.Popen, timeout: float) -> str:
    out: queue.Queue = queue.Queue()
    threading.Thread(target=lambda: out.put(p.stdout.readline()), daemon=True).start()
    try:
        return out.get(timeout=timeout)
    except queue.Empty:
        return "<timeout>"


def auto_generators(n_robots: int, batch: int) -> int:
    """One generator process per 12 000 messages/s (one Python process publishes
    ~10-20 k small messages/s on this machine), at most 4."""
    per_s = n_robots * 2 * RATE / batch
    return int(min(4, max(1, np.ceil(per_s / 12_000))))


def machine_busy() -> tuple[float, float]:
    """(busy, total) jiffies of all CPUs since boot (/proc/stat), other jobs included."""
    with open("/proc/stat") as f:
        v = [int(x) for x in f.readline().split()[1:]]
    idle = v[3] + (v[4] if len(v) > 4 else 0)
    return sum(v) - idle, sum(v)


# --------------------------------------------------------------------------- agent process


class AgentProcess:
    code = REPO
    """The checkout the agent process runs (``--agent-code``)."""

    def __init__(self, endpoint: str, model: Path, n_robots: int, folder: Path):
        robots = "".join(f'[[robots]]\nname = "b{i}"\nmodel = "{model}"\n'
                         for i in range(n_robots))
        cfg = folder / f"agent_{n_robots}.toml"
        # the agent's defaults (queue_size 8192, coalesce 8192, subscribe auto)
        cfg.write_text(f'[zenoh]\nmode = "client"\nconnect = ["{endpoint}"]\n{robots}')
        env = dict(os.environ, PYTHONPATH=os.pathsep.join(
            [str(self.code), os.environ.get("PYTHONPATH", "")]))
        # cwd too: ``python -m`` puts the working directory before PYTHONPATH
        # stderr merged: the ready line is on stderr (stdout before 2026-12-17)
        self.p = subprocess.Popen([sys.executable, "-m", "pwmp.cli", "agent",
                                   "--config", str(cfg), "--log-level", "WARNING"],
                                  stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                                  text=True, env=env, cwd=str(self.code))
        lines: queue.Queue = queue.Queue()
        threading.Thread(target=lambda: [lines.put(x) for x in self.p.stdout],
                         daemon=True).start()
        seen = []
        while "ready" not in (line := lines.get(timeout=WAIT)):
            seen.append(line)
            if self.p.poll() is not None:
                raise RuntimeError(f"agent did not start: {''.join(seen)}")

    def cpu_s(self) -> float:
        with open(f"/proc/{self.p.pid}/stat") as f:
            fields = f.read().rsplit(")", 1)[1].split()
        return (int(fields[11]) + int(fields[12])) / TICK

    def rss_mb(self) -> tuple[float, float]:
        vals = {}
        with open(f"/proc/{self.p.pid}/status") as f:
            for line in f:
                if line.startswith(("VmRSS", "VmHWM")):
                    k, v = line.split(":")
                    vals[k] = int(v.split()[0]) / 1024
        return vals.get("VmRSS", float("nan")), vals.get("VmHWM", float("nan"))

    def stop(self) -> None:
        import signal

        if self.p.poll() is None:
            self.p.send_signal(signal.SIGINT)
            try:
                self.p.wait(timeout=WAIT)
            except subprocess.TimeoutExpired:
                self.p.kill()
                self.p.wait(timeout=WAIT)


def statuses(session, n_robots: int) -> list[dict]:
    out = []
    for i in range(n_robots):
        replies = list(session.get(f"robots/b{i}/agent/status", timeout=5.0))
        ok = [r.ok for r in replies if r.ok is not None]
        out.append(wire.decode_output(bytes(ok[0].payload), str(ok[0].encoding))
                   ["samples"] if ok else {})
    return out


def drop_breakdown(s: dict) -> dict[str, int]:
    """The agent's drop counters of one status (messages), by name."""
    out = {"queue_overflow": s.get("queue_overflow", 0)}
    out.update({f"rejected.{k}": v for k, v in s.get("rejected", {}).items()})
    out.update({f"dropped.{stream}.{k}": v
                for stream, d in s.get("dropped", {}).items() for k, v in d.items()})
    return out


def lost_counted(s: dict) -> int:
    return sum(drop_breakdown(s).values())


# --------------------------------------------------------------------------- one run


def run_config(endpoint, session, model_path, h, rec, n_robots, batch, seconds,
               folder, n_gen=None) -> dict:
    import pickle

    n_ticks = round(seconds * RATE / batch)
    period = batch / RATE
    n_gen = n_gen or auto_generators(n_robots, batch)
    offsets = [int(g * rec.n_samples / GROUPS) for g in range(GROUPS)]
    payload_file = folder / f"payloads_{batch}_{n_ticks}.pkl"
    if not payload_file.exists():
        payload_file.write_bytes(pickle.dumps(
            [payloads(rec, n_ticks, batch, off) for off in offsets]))
    agent = AgentProcess(endpoint, model_path, n_robots, folder)
    alarms: queue.Queue = queue.Queue()
    sub = session.declare_subscriber(
        "robots/*/alarms/*", lambda s: alarms.put((time.monotonic(),
                                                   str(s.key_expr),
                                                   bytes(s.payload))))
    gens = None
    try:
        stop_wall = seconds * 2.0 + 5.0       # a generator that falls behind stops
        gens = Generators(endpoint, payload_file, n_robots, n_gen, n_ticks, period,
                          stop_wall, folder)
        t0 = time.monotonic() + 0.5
        gens.start(t0)
        time.sleep(max(0.0, t0 - time.monotonic()))
        cpu0, own0, busy0 = agent.cpu_s(), time.process_time(), machine_busy()
        g = gens.join(stop_wall + WAIT)
        sent_at = g["sent_at"]
        sent = int(np.isfinite(sent_at).sum()) * batch
        ticks = int(np.isfinite(sent_at).all(axis=0).sum())
        # publishing span: k ticks cover k periods (the last put ends a period early)
        t_last = g["end"] - t0
        t_pub = max(t_last, ticks * period)
        # drain: every robot processed what it was sent (bounded)
        deadline = time.monotonic() + WAIT
        while True:
            st = statuses(session, n_robots)
            processed = sum(s.get("processed", 0) for s in st)
            if processed >= sent or time.monotonic() > deadline:
                break
            time.sleep(0.05)     # a poll, bounded by the deadline: n_robots status
                                 # queries back to back would slow the drain they watch
        t_done = time.monotonic() - t0
        cpu = agent.cpu_s() - cpu0
        own = time.process_time() - own0
        busy1 = machine_busy()
        machine = (busy1[0] - busy0[0]) / max(1, busy1[1] - busy0[1])
        rss, hwm = agent.rss_mb()
        lost = sent - processed          # samples that never reached a pipeline
        drops = sum(lost_counted(s) for s in st)  # the agent's own counters (messages)
        lat, kinds = [], []
        while True:
            try:
                recv, key, payload = alarms.get_nowait()
            except queue.Empty:
                break
            msg = wire.decode_output(payload)
            if msg.get("type") != "alarm" or \
                    msg.get("kind") not in ("active", "cleared", "severity"):
                continue
            robot = int(key.split("/")[1][1:])
            trigger_row = round(msg["t"] / DT) + h
            tick = trigger_row // batch
            if tick < sent_at.shape[1] and np.isfinite(sent_at[robot, tick]):
                lat.append(recv - sent_at[robot, tick])
                kinds.append(msg["kind"])
        lat = np.array(lat) * 1e3
        offered = n_robots * RATE
        achieved = sent / t_pub
        r = {
            "robots": n_robots, "batch": batch, "seconds": seconds,
            "offered_sps": offered, "achieved_sps": achieved,
            "processed_sps": processed / t_done, "sent": sent, "processed": processed,
            "complete_ticks": ticks, "n_ticks": n_ticks,
            "lost": int(lost), "agent_drop_counters": int(drops),
            "agent_drops_by_counter": {k: v for k, v in sum(
                (Counter(drop_breakdown(x)) for x in st), Counter()).items() if v},
            "drain_s": t_done - t_last,          # after the last publish
            "cpu_share": cpu / t_done, "cpu_us_per_sample": 1e6 * cpu / max(processed, 1),
            "samples_per_cpu_s": processed / cpu if cpu > 0 else None,
            "generators": len(g["cpu"]),
            "generator_cpu_share": [c / t_pub for c in g["cpu"]],
            "router_process_cpu_share": own / t_done,
            "machine_busy": machine, "cpus": os.cpu_count(),
            "rss_mb": rss, "rss_peak_mb": hwm,
            "latency_ms": {"n": int(lat.size),
                           "p50": float(np.percentile(lat, 50)) if lat.size else None,
                           "p99": float(np.percentile(lat, 99)) if lat.size else None,
                           "max": float(lat.max()) if lat.size else None,
                           "values": lat.round(3).tolist()[:2000],
                           "kinds": kinds[:2000]},
        }
        r["limited_by"] = limits(r)
        return r
    finally:
        if gens is not None:
            gens.kill()
        sub.undeclare()
        agent.stop()


def kept_up(r: dict) -> bool:
    """The agent processed every sample it was sent, at most 1 s after the last one
    was published."""
    return r["lost"] == 0 and r["processed"] >= r["sent"] and r["drain_s"] <= 1.0


def limits(r: dict) -> list[str]:
    """What kept a run from carrying its offered load (empty: it carried it):
    ``generator`` (< 98 % of the offered rate sent), ``agent`` (did not keep up),
    ``machine`` (besides, every core ≥ 95 % busy, other jobs included)."""
    out = []
    if r["achieved_sps"] < 0.98 * r["offered_sps"]:
        out.append("generator")
    if not kept_up(r):
        out.append("agent")
    if out and r["machine_busy"] >= 0.95:
        out.append("machine")
    return out


def bus_baseline(session, endpoint: str, n: int) -> dict:
    """put → router → subscriber latency of a bare message, at 250 Hz."""
    got: queue.Queue = queue.Queue()
    sub = session.declare_subscriber("bench/echo", lambda s: got.put(time.monotonic()))
    with zenoh.open(client_config(endpoint)) as other:
        pub = other.declare_publisher("bench/echo",
                                      congestion_control=zenoh.CongestionControl.BLOCK)
        try:
            if not wait_matching(pub, WAIT):
                raise RuntimeError("baseline subscriber not routed")
            lat, wake, t0 = [], threading.Event(), time.monotonic()
            for k in range(n):
                delay = t0 + k * DT - time.monotonic()
                if delay > 0:
                    wake.wait(delay)
                t = time.monotonic()
                pub.put(b"x" * 64)
                lat.append(got.get(timeout=WAIT) - t)
        finally:
            pub.undeclare()
            sub.undeclare()
    lat = np.array(lat) * 1e3
    return {"n": n, "p50": float(np.percentile(lat, 50)),
            "p99": float(np.percentile(lat, 99)), "max": float(lat.max())}


# --------------------------------------------------------------------------- main


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if argv[:1] == ["--generator"]:
        return generator_main(argv[1])
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true", help="short runs (< 2 min)")
    ap.add_argument("--seconds", type=float, help="publishing time per configuration")
    ap.add_argument("--robots", default="1,10,100")
    ap.add_argument("--batches", default="1,25")
    ap.add_argument("--model", type=Path,
                    help="use this model file instead of fitting the benchmark model")
    ap.add_argument("--agent-code", type=Path, metavar="DIR",
                    help="run the agent from this checkout (A/B runs on the same load "
                    "and model; default: this repository)")
    ap.add_argument("--tag", help="appended to the output file names")
    ap.add_argument("--generators", type=int,
                    help="generator processes per run (default: one per 12 000 "
                    "messages/s, at most 4)")
    args = ap.parse_args(argv)
    seconds = args.seconds or (5.0 if args.quick else 20.0)
    robots = [int(x) for x in args.robots.split(",")]
    batches = [int(x) for x in args.batches.split(",")]
    suffix = ("_quick" if args.quick else "") + (f"_{args.tag}" if args.tag else "")
    if args.agent_code is not None:
        AgentProcess.code = args.agent_code.resolve()

    folder = Path(tempfile.mkdtemp(prefix="pwmp-agent-bench-"))
    model_path = folder / "bench.pwmp"
    if args.model is not None:
        import shutil

        from pwmp.models.core.modelfile import load_model

        shutil.copyfile(args.model, model_path)
        model = load_model(model_path)
    else:
        log(f"fitting the benchmark model into {folder}")
        model = fit_model(model_path)
    h = model.features.half_width
    rec = fault_data(max(30.0, 3 * seconds + 10.0))
    port = free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    results = []
    with zenoh.open(loopback_router_config(port)), \
            zenoh.open(client_config(endpoint)) as session:
        base = bus_baseline(session, endpoint, 250 if args.quick else 1000)
        log(f"bus baseline: p50 {base['p50']:.3f} ms, p99 {base['p99']:.3f} ms")
        for batch in batches:
            for n in robots:
                log(f"run: {n} robot(s), batch {batch}, {seconds:g} s at 250 Hz")
                # the single-robot single-sample run is the latency measurement:
                # longer, for more alarms
                secs = 3 * seconds if (n == 1 and batch == 1) else seconds
                r = run_config(endpoint, session, model_path, h, rec, n,
                               batch, secs, folder, args.generators)
                log(f"  -> {json.dumps({k: r[k] for k in ('achieved_sps', 'processed_sps', 'lost', 'cpu_share', 'generator_cpu_share', 'machine_busy', 'limited_by')})}")
                results.append(r)
    for r in results:
        ref = next(x for x in results if x["batch"] == r["batch"])
        r["cpu_per_sample_vs_1robot"] = r["cpu_us_per_sample"] / ref["cpu_us_per_sample"]
        lat = r["latency_ms"]
        r["latency_p99_vs_bus"] = (lat["p99"] / base["p99"]) if lat["p99"] else None

    def f(x, fmt="{:.2f}"):
        return "-" if x is None else fmt.format(x)
    rows = [[r["robots"], r["batch"], f(r["offered_sps"], "{:.0f}"),
             f(r["achieved_sps"], "{:.0f}"), f(r["processed_sps"], "{:.0f}"),
             r["lost"], f(100 * r["cpu_share"], "{:.0f}%"),
             f(r["cpu_us_per_sample"], "{:.1f}"), f(r["cpu_per_sample_vs_1robot"]),
             f(r["samples_per_cpu_s"], "{:.0f}"),
             f(r["rss_peak_mb"], "{:.0f}"), f(r["latency_ms"]["p50"]),
             f(r["latency_ms"]["p99"]), r["latency_ms"]["n"],
             f"{r['generators']}x{100 * max(r['generator_cpu_share']):.0f}%",
             f(100 * r["machine_busy"] * r["cpus"], "{:.0f}%"),
             ",".join(r["limited_by"]) or "-"] for r in results]
    tab = table(["robots", "batch", "offered/s", "sent/s", "processed/s", "lost",
                 "agent CPU", "CPU us/sample", "x 1 robot", "samples/CPU-s", "RSS MB",
                 "lat p50 ms", "lat p99 ms", "n lat", "gen CPU", "machine",
                 "limited by"], rows)
    print(tab)
    print(f"bus baseline (put -> router -> subscriber, no agent): p50 "
          f"{base['p50']:.3f} ms, p99 {base['p99']:.3f} ms")
    print(f"gen CPU: generator processes x the busiest one's share of a core; machine: "
          f"all {os.cpu_count()} cores' busy time, other jobs included (100% = one core)")

    def find(n, b):
        return next((r for r in results if r["robots"] == n and r["batch"] == b), None)

    def limited(r):
        """What limited a run, in words, for the verdict lines."""
        why = []
        if "generator" in r["limited_by"]:
            gen = max(r["generator_cpu_share"])
            why.append(f"the generators sent {r['achieved_sps']:.0f} of "
                       f"{r['offered_sps']:.0f} samples/s ({r['generators']} "
                       f"process(es), busiest at {100 * gen:.0f}% of a core"
                       + (": CPU-bound" if gen >= 0.9 else ": held back by the link")
                       + ")")
        if "agent" in r["limited_by"]:
            why.append(f"the agent processed {r['processed']} of {r['sent']} samples "
                       f"sent ({r['lost']} lost, {r['agent_drop_counters']} messages "
                       f"dropped by its counters) at {100 * r['cpu_share']:.0f}% of a "
                       f"core ({r['cpu_us_per_sample']:.1f} us/sample), finishing "
                       f"{r['drain_s']:.1f} s after the last publish")
        if "machine" in r["limited_by"]:
            why.append(f"the machine was {100 * r['machine_busy']:.0f}% busy over its "
                       f"{r['cpus']} cores (other jobs included)")
        return "; limited by: " + "; ".join(why) if why else "; nothing limited it"
    verdicts = []
    big = find(100, 25)
    if big is not None:
        ok = not big["limited_by"] and big["cpu_share"] < 1.0
        verdicts.append(("100 robots x 4 axes at 250 Hz, batches of 25, on one core",
                         ok, (f"CPU {100 * big['cpu_share']:.0f}%, lost {big['lost']}, "
                              f"{big['processed_sps']:.0f} of {big['offered_sps']:.0f} "
                              "samples/s" + limited(big))))
        need = big["cpu_us_per_sample"] * big["offered_sps"] / 1e6
        verdicts.append((("  (projection) measured CPU per sample x 25 000 samples/s"
                          " < 1 core"), need < 1.0,
                         (f"{100 * need:.0f}% of a core at "
                          f"{big['cpu_us_per_sample']:.1f} us/sample")))
    kept = [r for r in results if r["batch"] == 1 and not r["limited_by"]]
    if find(100, 1) is not None and find(100, 1)["limited_by"] and kept:
        r = max(kept, key=lambda x: x["robots"])
        need = r["cpu_us_per_sample"] * 100 * RATE / 1e6
        verdicts.append((("  (projection) 100 robots single-sample at the cost measured "
                          f"with {r['robots']} robot(s)"), None,
                         f"{r['cpu_us_per_sample']:.1f} us/sample x 25 000 samples/s = "
                         f"{need:.1f} cores"))
    single = [r for r in results if r["batch"] == 1 and r["latency_ms"]["p99"]]
    if single:
        r = min(single, key=lambda x: x["robots"])
        verdicts.append(((f"p99 latency < 5 ms at 250 Hz single-sample ({r['robots']} "
                          "robot)"), r["latency_ms"]["p99"] < 5.0,
                         (f"p99 {r['latency_ms']['p99']:.2f} ms over "
                          f"{r['latency_ms']['n']} alarms")))
    peak = max(r["rss_peak_mb"] for r in results)
    verdicts.append(("RSS < 150 MB (every run)", peak < 150.0, f"peak {peak:.0f} MB"))
    verdicts.append(("no sample lost (every run)", all(r["lost"] == 0 for r in results),
                     ", ".join(f"{r['robots']}x{r['batch']}: {r['lost']}"
                               for r in results)))
    for r in results:                    # every run that did not carry its load
        if r["limited_by"]:
            verdicts.append((f"  ({r['robots']} robots x batch {r['batch']}) ran at "
                             f"{r['processed_sps']:.0f} of {r['offered_sps']:.0f} "
                             "samples/s", None, limited(r)[2:]))
    for name, ok, detail in verdicts:
        print(f"{'INFO' if ok is None else 'PASS' if ok else 'FAIL'}  {name}: {detail}")

    models = [a.polyset.n_models for a in model.axes]
    print(f"model: {models} polynomials per axis ({model_path.name}"
          f"{', copied from ' + str(args.model) if args.model else ', fitted'}); agent "
          f"code: {AgentProcess.code}")
    save_json(f"agent_benchmark{suffix}.json",
              {"machine": machine(), "seconds": seconds, "rate_hz": RATE,
               "model": {"file": str(args.model or model_path), "polynomials": models},
               "agent_code": str(AgentProcess.code),
               "bus_baseline_ms": base, "results": results,
               "verdicts": [{"target": n, "pass": ok, "detail": d}
                            for n, ok, d in verdicts], "table": tab})
    plot(results, base, OUT / f"agent_benchmark{suffix}.png")
    return 0


def plot(results, base, path: Path) -> None:
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 3, figsize=(13, 4))
    labels = [f"{r['robots']}r\nb{r['batch']}" for r in results]
    x = np.arange(len(results))
    axes[0].bar(x, [100 * r["cpu_share"] for r in results], color="tab:blue")
    axes[0].axhline(100, color="k", ls="--", lw=1)
    axes[0].set_title("agent CPU share (% of one core)")
    axes[1].bar(x, [r["processed_sps"] for r in results], color="tab:green",
                label="processed")
    axes[1].plot(x, [r["offered_sps"] for r in results], "k_", ms=20, mew=2,
                 label="offered")
    axes[1].set_yscale("log")
    axes[1].set_title("samples / s")
    axes[1].legend()
    p50 = [r["latency_ms"]["p50"] or 0 for r in results]
    p99 = [r["latency_ms"]["p99"] or 0 for r in results]
    axes[2].bar(x - 0.2, p50, 0.4, label="p50")
    axes[2].bar(x + 0.2, p99, 0.4, label="p99")
    axes[2].axhline(5.0, color="r", ls="--", lw=1, label="5 ms target")
    axes[2].axhline(base["p99"], color="gray", ls=":", lw=1, label="bus p99")
    axes[2].set_yscale("log")
    axes[2].set_title("publish -> alarm latency (ms)")
    axes[2].legend(fontsize=8)
    for ax in axes:
        ax.set_xticks(x, labels, fontsize=8)
    fig.tight_layout()
    OUT.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    log(f"wrote {path}")


if __name__ == "__main__":
    sys.exit(main())
