"""How much one pwmp agent sustains on loopback, and how fast an alarm comes out.

Set-up: an in-process zenoh router on 127.0.0.1 (free port); the agent as a separate
process (``pwmp agent --config``) so that its CPU time and RSS are its own; this process
publishes every robot's ``joint_states`` + ``joint_torques`` at 250 Hz real time (one
sample a message, or batches of 25) and subscribes to the alarms.

Per configuration (1, 10, 100 robots × 4 axes; batch 1 and 25):

- offered and achieved samples/s (the generator's own pace), samples processed by the
  agent per second, lost samples (sent − processed; the agent's own drop counters —
  queue overflow, join drops, rejections — are kept beside) — must be 0;
- agent CPU share (utime + stime over the publishing window / wall time; 100 % = one
  core) and CPU µs per sample, with the ratio against the 1-robot run of the same batch
  size (the baseline measured in this same process);
- agent peak RSS (VmHWM);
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
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import msgpack
import zenoh
from _common import OUT, REPO, log, machine, save_json, table

from agent import wire
from agent.demo_live import client_config, free_port, loopback_router_config
from agent.replay import wait_matching

RATE = 250.0
DT = 1.0 / RATE
GROUPS = 4          # distinct data phases shared by the robots (precomputed payloads)
WAIT = 30.0
TICK = os.sysconf("SC_CLK_TCK")


# --------------------------------------------------------------------------- data


def fit_model(path: Path):
    from models.calibration import calibrate_model
    from models.fit import FitConfig, fit_model
    from models.modelfile import load_model, save_model
    from models.simulate import simulate

    model = fit_model(simulate(6, 20.0, seed=1),
                      FitConfig(th=0.3, degree=2, jobs=1, max_iter=300),
                      calibrate=calibrate_model)
    save_model(model, path)
    return load_model(path)


def fault_data(seconds: float):
    """One long trajectory with alternating bias faults on axis 1 (alarms that go
    active and clear every few seconds)."""
    from models.faults import inject_fault
    from models.simulate import simulate

    rec = simulate(1, seconds, seed=11)
    t = 1.0
    while t + 1.5 < seconds:     # 1.5 s of fault, then time for M to clear
        rec = inject_fault(rec, "bias", 1, 3.0, t, t + 1.5)
        t += 5.0
    return rec


def payloads(rec, n_ticks: int, batch: int, offset: int):
    """msgpack (states, torques) per tick: tick k carries rows [k·batch, (k+1)·batch)
    at t = row·dt, data taken from row + offset of ``rec``."""
    pack = msgpack.Packer(use_bin_type=True).pack
    out = []
    for k in range(n_ticks):
        rows = np.arange(k * batch, (k + 1) * batch)
        data = (rows + offset) % rec.n_samples
        if batch == 1:
            t, seq = float(rows[0] * DT), int(rows[0])
            q, tau = rec.q[data[0]].tolist(), rec.tau[data[0]].tolist()
        else:
            t, seq = (rows * DT).tolist(), rows.tolist()
            q, tau = rec.q[data].tolist(), rec.tau[data].tolist()
        out.append((pack({"t": t, "q": q, "seq": seq}),
                    pack({"t": t, "tau": tau, "seq": seq})))
    return out


# --------------------------------------------------------------------------- agent process


class AgentProcess:
    def __init__(self, endpoint: str, model: Path, n_robots: int, folder: Path):
        robots = "".join(f'[[robots]]\nname = "b{i}"\nmodel = "{model}"\n'
                         for i in range(n_robots))
        cfg = folder / f"agent_{n_robots}.toml"
        cfg.write_text(f'[agent]\nqueue_size = 65536\n[zenoh]\nmode = "client"\n'
                       f'connect = ["{endpoint}"]\n{robots}')
        env = dict(os.environ, PYTHONPATH=os.pathsep.join(
            [str(REPO), os.environ.get("PYTHONPATH", "")]))
        self.p = subprocess.Popen([sys.executable, "-m", "models.cli", "agent",
                                   "--config", str(cfg), "--log-level", "WARNING"],
                                  stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                  text=True, env=env)
        lines: queue.Queue = queue.Queue()
        threading.Thread(target=lambda: [lines.put(x) for x in self.p.stdout],
                         daemon=True).start()
        line = lines.get(timeout=WAIT)
        if "ready" not in line:
            raise RuntimeError(f"agent did not start: {line} {self.p.stderr.read()}")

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


def lost_counted(s: dict) -> int:
    return (s.get("queue_overflow", 0) + sum(s.get("rejected", {}).values())
            + sum(v for d in s.get("dropped", {}).values() for v in d.values()))


# --------------------------------------------------------------------------- one run


def run_config(endpoint, session, model_path, h, rec, n_robots, batch, seconds,
               folder) -> dict:
    n_ticks = round(seconds * RATE / batch)
    period = batch / RATE
    offsets = [int(g * rec.n_samples / GROUPS) for g in range(GROUPS)]
    pays = [payloads(rec, n_ticks, batch, off) for off in offsets]
    group = [i % GROUPS for i in range(n_robots)]
    agent = AgentProcess(endpoint, model_path, n_robots, folder)
    alarms: queue.Queue = queue.Queue()
    sub = session.declare_subscriber(
        "robots/*/alarms/*", lambda s: alarms.put((time.monotonic(),
                                                   str(s.key_expr),
                                                   bytes(s.payload))))
    pubs = []
    try:
        for i in range(n_robots):
            ps = session.declare_publisher(
                f"robots/b{i}/joint_states",
                congestion_control=zenoh.CongestionControl.BLOCK)
            pt = session.declare_publisher(
                f"robots/b{i}/joint_torques",
                congestion_control=zenoh.CongestionControl.BLOCK)
            pubs.append((ps, pt))
        for ps, pt in pubs:
            if not (wait_matching(ps, WAIT) and wait_matching(pt, WAIT)):
                raise RuntimeError("agent subscriptions not routed")
        sent_at = np.full((n_robots, n_ticks), np.nan)
        stop_wall = seconds * 2.0 + 5.0       # a generator that falls behind stops
        cpu0 = agent.cpu_s()
        t0 = time.monotonic()
        wake = threading.Event()
        ticks = 0
        for k in range(n_ticks):
            delay = t0 + k * period - time.monotonic()
            if delay > 0:
                wake.wait(delay)
            for i, (ps, pt) in enumerate(pubs):
                s_pay, t_pay = pays[group[i]][k]
                ps.put(s_pay)
                pt.put(t_pay)
                sent_at[i, k] = time.monotonic()
            ticks = k + 1
            if time.monotonic() - t0 > stop_wall:
                break
        t_pub = time.monotonic() - t0
        sent = ticks * batch * n_robots
        # drain: every robot processed what it was sent (bounded)
        deadline = time.monotonic() + WAIT
        while True:
            st = statuses(session, n_robots)
            processed = sum(s.get("processed", 0) for s in st)
            if processed >= sent or time.monotonic() > deadline:
                break
        t_done = time.monotonic() - t0
        cpu = agent.cpu_s() - cpu0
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
            if tick < ticks and np.isfinite(sent_at[robot, tick]):
                lat.append(recv - sent_at[robot, tick])
                kinds.append(msg["kind"])
        lat = np.array(lat) * 1e3
        return {
            "robots": n_robots, "batch": batch, "seconds": seconds,
            "offered_sps": n_robots * RATE, "achieved_sps": sent / t_pub,
            "processed_sps": processed / t_done, "sent": sent, "processed": processed,
            "lost": int(lost), "agent_drop_counters": int(drops),
            "drain_s": t_done - t_pub,
            "cpu_share": cpu / t_done, "cpu_us_per_sample": 1e6 * cpu / max(processed, 1),
            "samples_per_cpu_s": processed / cpu if cpu > 0 else None,
            "rss_mb": rss, "rss_peak_mb": hwm,
            "latency_ms": {"n": int(lat.size),
                           "p50": float(np.percentile(lat, 50)) if lat.size else None,
                           "p99": float(np.percentile(lat, 99)) if lat.size else None,
                           "max": float(lat.max()) if lat.size else None,
                           "values": lat.round(3).tolist()[:2000],
                           "kinds": kinds[:2000]},
        }
    finally:
        for ps, pt in pubs:
            ps.undeclare()
            pt.undeclare()
        sub.undeclare()
        agent.stop()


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
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true", help="short runs (< 2 min)")
    ap.add_argument("--seconds", type=float, help="publishing time per configuration")
    ap.add_argument("--robots", default="1,10,100")
    ap.add_argument("--batches", default="1,25")
    args = ap.parse_args(argv)
    seconds = args.seconds or (5.0 if args.quick else 20.0)
    robots = [int(x) for x in args.robots.split(",")]
    batches = [int(x) for x in args.batches.split(",")]
    suffix = "_quick" if args.quick else ""

    folder = Path(tempfile.mkdtemp(prefix="pwmp-agent-bench-"))
    log(f"fitting the benchmark model into {folder}")
    model = fit_model(folder / "bench.pwmp")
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
                r = run_config(endpoint, session, folder / "bench.pwmp", h, rec, n,
                               batch, secs, folder)
                log(f"  -> {json.dumps({k: r[k] for k in ('achieved_sps', 'processed_sps', 'lost', 'cpu_share')})}")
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
             f(r["latency_ms"]["p99"]), r["latency_ms"]["n"]] for r in results]
    tab = table(["robots", "batch", "offered/s", "sent/s", "processed/s", "lost",
                 "agent CPU", "CPU us/sample", "x 1 robot", "samples/CPU-s", "RSS MB",
                 "lat p50 ms",
                 "lat p99 ms", "n lat"], rows)
    print(tab)
    print(f"bus baseline (put -> router -> subscriber, no agent): p50 "
          f"{base['p50']:.3f} ms, p99 {base['p99']:.3f} ms")

    def find(n, b):
        return next((r for r in results if r["robots"] == n and r["batch"] == b), None)
    verdicts = []
    big = find(100, 25)
    if big is not None:
        ok = big["lost"] == 0 and big["cpu_share"] < 1.0 and \
            big["processed_sps"] >= 0.98 * big["offered_sps"]
        verdicts.append(("100 robots x 4 axes at 250 Hz, batches of 25, on one core",
                         ok, (f"CPU {100 * big['cpu_share']:.0f}%, lost {big['lost']}, "
                              f"{big['processed_sps']:.0f} of {big['offered_sps']:.0f} "
                              "samples/s")))
        need = big["cpu_us_per_sample"] * big["offered_sps"] / 1e6
        verdicts.append((("  (projection) measured CPU per sample x 25 000 samples/s"
                          " < 1 core"), need < 1.0,
                         (f"{100 * need:.0f}% of a core at "
                          f"{big['cpu_us_per_sample']:.1f} us/sample")))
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
    for name, ok, detail in verdicts:
        print(f"{'PASS' if ok else 'FAIL'}  {name}: {detail}")

    save_json(f"agent_benchmark{suffix}.json",
              {"machine": machine(), "seconds": seconds, "rate_hz": RATE,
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
