"""Soak: long accelerated replay through the real agent path, nothing lost, O(1) memory.

    python benchmarks/soak_benchmark.py [--quick] [--minutes M] [--robots R]
                                        [--speed S] [--batch B] [--seed N]

An in-process zenoh router on a free 127.0.0.1 port (scouting off); a real ``pwmp
agent`` process watching ``--robots`` robots (one TOML config, one model fitted here on
the built-in simulator); per robot, :class:`pwmp.agent.replay.Replayer` — the code of
``pwmp replay`` — publishing ``--minutes`` of robot time at ``--speed`` × real time, a
simulated recording looped with a bias fault injected in every pass (so alarms rise and
clear all along). Beside them a subscriber takes every ``alarms/**`` and ``residuals``
message.

Checked and printed:

- **balance** per robot, from the agent's status before and after
  (:mod:`pwmp.agent.delivery`): messages published = received, samples processed +
  rejected + dropped + pending = published; ``lost`` must be 0;
- **memory**: the agent process' RSS (``/proc/PID/status`` VmRSS) at a quarter, half,
  three quarters and the end of the replay against the RSS once the first 10 % of robot
  time has gone through (warm-up: imports, buffers, zenoh's pools), as ratios, and the
  slope of a line fitted to every 1 s RSS reading from that point on (MiB per hour);
  O(1) memory means the ratios stay near 1 and the slope near 0;
- **latency**: end to end, from the time a sample was due to be published (the replay's
  start + robot time / speed) to the arrival of the ``residuals`` message carrying it
  (the agent publishes the latest row at most every ``detector.publish_period``), and
  the same for alarm transitions: percentiles p50, p90, p99, max;
- alarm onsets per fault episode.

Exit 1 when a sample is lost, the balance does not close, or the RSS grows by more than
25 % after warm-up. Writes ``benchmarks/out/soak_benchmark[_quick].json``.
"""

from __future__ import annotations

import argparse
import socket
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
from _common import OUT, log, machine, save_json, table  # noqa: E402

import numpy as np  # noqa: E402

RSS_LIMIT = 1.25
"""Largest RSS(end) / RSS(after warm-up) the soak accepts."""


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def zenoh_config(endpoint: str, listen: bool):
    import zenoh

    cfg = zenoh.Config()
    cfg.insert_json5("mode", '"router"' if listen else '"client"')
    cfg.insert_json5("listen/endpoints" if listen else "connect/endpoints",
                     f'["{endpoint}"]')
    cfg.insert_json5("scouting/multicast/enabled", "false")
    return cfg


def rss_kib(pid: int) -> int:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1])
    raise RuntimeError(f"no VmRSS for pid {pid}")


def cpu_s(pid: int) -> float:
    """User + system CPU seconds of process ``pid`` so far."""
    import os

    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def fit_soak_model(path: Path, seed: int) -> None:
    from pwmp.models.core.calibration import calibrate_model
    from pwmp.models.core.modelfile import save_model
    from pwmp.models.fit.fitting import FitConfig, fit_model
    from pwmp.models.sim.simulate import simulate

    model = fit_model(simulate(6, 30.0, seed=seed),
                      FitConfig(th=0.3, degree=2, jobs=1, max_iter=300),
                      calibrate=calibrate_model)
    save_model(model, path)


def soak_recording(seed: int):
    """One pass: 4 trajectories × 30 s, a bias fault on axis 1 from 40 s to 70 s."""
    from pwmp.models.sim.faults import inject_fault
    from pwmp.models.sim.simulate import simulate

    return inject_fault(simulate(4, 30.0, seed=seed), "bias", 1, 2.0, 40.0, 70.0)


class Taps:
    """Every residual and alarm message of the soak, with its arrival time."""

    def __init__(self):
        self.lock = threading.Lock()
        self.residuals: dict[str, list[tuple[float, float]]] = {}
        self.alarms: dict[str, list[tuple[float, float, str]]] = {}

    def __call__(self, sample) -> None:
        from pwmp.agent import wire

        now = time.monotonic()
        key = str(sample.key_expr)
        robot = key.split("/")[1]
        body = wire.decode_output(bytes(sample.payload), str(sample.encoding))
        with self.lock:
            if key.endswith("/residuals"):
                self.residuals.setdefault(robot, []).append((now, float(body["t"])))
            elif body.get("type") == "alarm":
                self.alarms.setdefault(robot, []).append(
                    (now, float(body["t"]), str(body.get("kind"))))


class StartClock:
    """``time.monotonic`` that remembers its first reading: the replay's start."""

    def __init__(self):
        self.start = None

    def __call__(self) -> float:
        now = time.monotonic()
        if self.start is None:
            self.start = now
        return now


def percentiles(x) -> dict:
    x = np.asarray(x, float)
    if x.size == 0:
        return dict.fromkeys(("n", "p50", "p90", "p99", "max"), float("nan"))
    return {"n": int(x.size), "p50": float(np.percentile(x, 50)),
            "p90": float(np.percentile(x, 90)), "p99": float(np.percentile(x, 99)),
            "max": float(x.max())}


def run_soak(minutes: float, n_robots: int, speed: float, batch: int, seed: int,
             workdir: Path) -> dict:
    import zenoh

    from pwmp.agent.replay import Replayer, recording_messages, recording_dt

    model = workdir / "soak.pwmp"
    t0 = time.monotonic()
    fit_soak_model(model, seed)
    log(f"model fitted in {time.monotonic() - t0:.1f} s")
    rec = soak_recording(seed + 1)
    dt = recording_dt(rec)
    pass_s = rec.n_samples * dt
    passes = max(1, int(np.ceil(minutes * 60.0 / pass_s)))
    robots = [f"s{i + 1}" for i in range(n_robots)]
    toml = ["[agent]", "queue_size = 65536", ""]
    for r in robots:
        toml += ["[[robots]]", f'name = "{r}"', f'model = "{model.name}"', ""]
    (workdir / "soak.toml").write_text("\n".join(toml))

    endpoint = f"tcp/127.0.0.1:{free_port()}"
    router = zenoh.open(zenoh_config(endpoint, listen=True))
    agent = subprocess.Popen([sys.executable, "-m", "pwmp.cli", "agent", "--config",
                              str(workdir / "soak.toml"), "--connect", endpoint,
                              "--log-level", "WARNING"],
                             stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        log(_wait_ready(agent).strip())
        taps = Taps()
        obs = zenoh.open(zenoh_config(endpoint, listen=False))
        subs = [obs.declare_subscriber("robots/*/residuals", taps),
                obs.declare_subscriber("robots/*/alarms/**", taps)]
        sessions = [zenoh.open(zenoh_config(endpoint, listen=False)) for _ in robots]
        clocks = [StartClock() for _ in robots]
        replayers = [Replayer(s, r, speed=speed, wait_subscribers=30.0,
                              check_timeout=10.0, clock=c)
                     for s, r, c in zip(sessions, robots, clocks)]
        stats: dict[str, object] = {}

        def replay(i: int) -> None:
            gen = (recording_messages(rec, batch=batch, dt=dt, loop_index=k)
                   for k in range(passes))
            stats[robots[i]] = replayers[i].run(gen)

        rss: list[tuple[float, int]] = []
        threads = [threading.Thread(target=replay, args=(i,)) for i in range(n_robots)]
        start = time.monotonic()
        for th in threads:
            th.start()
        while any(th.is_alive() for th in threads):
            rss.append((time.monotonic() - start, rss_kib(agent.pid)))
            for th in threads:
                th.join(timeout=1.0 / len(threads))
        wall = time.monotonic() - start
        rss.append((wall, rss_kib(agent.pid)))
        deliveries = [rp.verify(timeout=120.0) for rp in replayers]
        settled = time.monotonic() - start
        rss.append((settled, rss_kib(agent.pid)))
        agent_cpu = cpu_s(agent.pid)
        for s in subs:
            s.undeclare()
        status = _status(obs, robots)
        obs.close()
        for s in sessions:
            s.close()
    finally:
        if agent.poll() is None:
            agent.send_signal(2)
            try:
                agent.wait(timeout=30)
            except subprocess.TimeoutExpired:
                agent.kill()
                agent.wait()
        router.close()

    robot_s = passes * pass_s
    res = {"machine": machine(), "minutes_per_robot": robot_s / 60.0,
           "robots": n_robots, "speed": speed, "batch": batch, "seed": seed,
           "passes": passes, "pass_s": pass_s, "wall_s": wall, "settled_s": settled,
           "agent_cpu_s": agent_cpu, "balance": {},
           "latency_s": {}, "alarms": {}, "agent_rc": agent.returncode}
    for r, ds, c in zip(robots, deliveries, clocks):
        d = ds[0]
        counts = d.counts
        sent_samples = d.samples
        processed = counts.processed if counts else 0
        rejected = sum(counts.rejected.values()) if counts else 0
        dropped = sum(counts.dropped.values()) if counts else 0
        pending = counts.pending if counts else 0
        res["balance"][r] = {
            "messages_sent": sum(d.sent.values()),
            "messages_received": sum(counts.received.values()) if counts else 0,
            "samples_sent": sent_samples, "processed": processed,
            "rejected": dict(counts.rejected) if counts else {},
            "dropped": dict(counts.dropped) if counts else {},
            "pending": pending, "lost": d.lost,
            "closes": processed + rejected + dropped + pending == sent_samples,
            "queue_overflow": status[r]["samples"]["queue_overflow"],
            "epochs": status[r]["samples"]["epochs"],
            "lag_max_s": status[r]["lag_s"]["max"]}
        t_first = 0.0
        due = lambda t: c.start + (t - t_first) / speed  # noqa: E731
        res["latency_s"][r] = {
            "residuals": percentiles([a - due(t) for a, t in taps.residuals.get(r, [])]),
            "alarms": percentiles([a - due(t) for a, t, _ in taps.alarms.get(r, [])])}
        onsets = sum(1 for _, _, k in taps.alarms.get(r, []) if k == "active")
        res["alarms"][r] = {"events": len(taps.alarms.get(r, [])), "onsets": onsets,
                            "fault_episodes": passes,
                            "onsets_per_episode": onsets / passes}
    res["rss"] = rss_summary(rss, wall)
    return res


def _wait_ready(agent: subprocess.Popen, timeout: float = 120.0) -> str:
    """The agent's ready line (stdout or stderr, whichever it uses), or an error."""
    import selectors

    sel = selectors.DefaultSelector()
    sel.register(agent.stdout, selectors.EVENT_READ)
    sel.register(agent.stderr, selectors.EVENT_READ)
    end = time.monotonic() + timeout
    seen = []
    while time.monotonic() < end:
        for key, _ in sel.select(timeout=1.0):
            line = key.fileobj.readline()
            seen.append(line)
            if "ready" in line:
                sel.close()
                _drain(agent)
                return line
        if agent.poll() is not None:
            break
    raise RuntimeError("the agent did not start:\n" + "".join(seen)
                       + (agent.stderr.read() if agent.poll() is not None else ""))


def _drain(agent: subprocess.Popen) -> None:
    """Keep reading the agent's pipes so that its log lines never block it."""
    for stream in (agent.stdout, agent.stderr):
        threading.Thread(target=lambda s=stream: [None for _ in s], daemon=True).start()


def _status(session, robots) -> dict:
    from pwmp.agent.delivery import query_status

    return {r: query_status(session, f"robots/{r}", 10.0) for r in robots}


def rss_summary(rss: list[tuple[float, int]], wall: float) -> dict:
    """RSS at fractions of the replay against the reading after 10 % of it."""
    t = np.array([x[0] for x in rss])
    m = np.array([x[1] for x in rss]) / 1024.0            # MiB

    def at(frac):
        return float(m[min(np.searchsorted(t, frac * wall), len(m) - 1)])

    base = at(0.10)
    rows = [{"at": f"{int(f * 100)} %", "rss_mib": at(f), "ratio": at(f) / base}
            for f in (0.10, 0.25, 0.50, 0.75, 1.0)]
    rows.append({"at": "after the balance", "rss_mib": float(m[-1]),
                 "ratio": float(m[-1]) / base})
    after = t >= 0.10 * wall
    slope = float(np.polyfit(t[after], m[after], 1)[0] * 3600.0) if after.sum() > 2 \
        else float("nan")
    return {"start_mib": float(m[0]), "base_mib": base, "max_mib": float(m.max()),
            "end_over_base": float(m[-1]) / base, "slope_mib_per_h": slope,
            "readings": len(m), "table": rows}


def worker_rss(passes: int, seed: int, workdir: Path) -> list[dict]:
    """The agent's worker path alone, in this process (decode, join, pipeline, encoded
    outputs; no zenoh, no queues): RSS and the number of live Python objects after each
    pass of the soak's recording, so that growth of the real agent can be told apart
    from its own state."""
    import gc

    from pwmp.agent.config import parse_config
    from pwmp.agent.replay import recording_messages
    from pwmp.agent.runtime import default_pipeline_factory
    from pwmp.agent.worker import AgentWorker

    model = workdir / "soak.pwmp"
    if not model.exists():
        fit_soak_model(model, seed)
    cfg = parse_config({"zenoh": {"mode": "client", "connect": ["tcp/127.0.0.1:9"]},
                        "robots": [{"name": "w1", "model": str(model)}]})
    worker = AgentWorker(cfg, [default_pipeline_factory(cfg.robots[0], cfg)])
    rec = soak_recording(seed + 1)
    kinds = {"joint_states": "state", "joint_torques": "torque"}
    rows, now = [], 0.0
    import os

    for k in range(passes):
        msgs = [(0, kinds[m.suffix], m.payload, m.encoding, now)
                for m in recording_messages(rec, batch=10, loop_index=k)]
        for a in range(0, len(msgs), 200):
            now += 0.02
            worker.step(msgs[a:a + 200], now)
            worker.due_residuals(now)
        gc.collect()
        rows.append({"pass": k + 1, "rss_mib": rss_kib(os.getpid()) / 1024.0,
                     "objects": len(gc.get_objects())})
    return rows


def report(res: dict) -> tuple[str, bool]:
    lines = [f"soak: {res['robots']} robot(s) x {res['minutes_per_robot']:.1f} min of "
             f"robot time ({res['passes']} passes of {res['pass_s']:.0f} s) at "
             f"x{res['speed']:g}, batch {res['batch']}, in {res['wall_s']:.1f} s wall "
             f"(agent settled at {res['settled_s']:.1f} s; agent CPU "
             f"{res['agent_cpu_s']:.1f} s = "
             f"{1e6 * res['agent_cpu_s'] / max(1, sum(b['processed'] for b in res['balance'].values())):.0f}"
             " µs per sample)", ""]
    rows = []
    ok = True
    for r, b in res["balance"].items():
        rej = sum(b["rejected"].values())
        drop = sum(b["dropped"].values())
        rows.append([r, b["messages_sent"], b["messages_received"], b["samples_sent"],
                     b["processed"], rej, drop, b["pending"], b["lost"],
                     b["queue_overflow"], round(b["lag_max_s"], 3),
                     "yes" if b["closes"] else "NO"])
        ok &= b["lost"] == 0 and b["closes"] and rej == 0 and drop == 0
    lines.append(table(["robot", "msgs sent", "msgs recv", "samples sent",
                        "processed", "rejected", "dropped", "pending", "lost",
                        "q overflow", "queue lag max s", "balance"], rows))
    lines.append("")
    rss = res["rss"]
    lines.append(table(["agent RSS at", "MiB", "ratio to 10 %"],
                       [[x["at"], round(x["rss_mib"], 1), round(x["ratio"], 3)]
                        for x in rss["table"]]))
    lines.append(f"RSS at start {rss['start_mib']:.1f} MiB, max {rss['max_mib']:.1f} "
                 f"MiB; slope after warm-up {rss['slope_mib_per_h']:+.2f} MiB/h over "
                 f"{rss['readings']} readings")
    ok &= rss["end_over_base"] <= RSS_LIMIT
    lines.append("")
    rows = []
    for r, lat in res["latency_s"].items():
        for kind, p in lat.items():
            rows.append([r, kind, p["n"]] + [round(1e3 * p[k], 1) if p["n"] else "-"
                                             for k in ("p50", "p90", "p99", "max")])
    lines.append(table(["robot", "latency of", "n", "p50 ms", "p90 ms", "p99 ms",
                        "max ms"], rows))
    lines.append("")
    lines.append(table(["robot", "alarm events", "onsets", "fault episodes",
                        "onsets/episode"],
                       [[r, a["events"], a["onsets"], a["fault_episodes"],
                         round(a["onsets_per_episode"], 2)]
                        for r, a in res["alarms"].items()]))
    if res.get("worker"):
        w = res["worker"]
        lines.append("")
        lines.append("the worker path alone, in this process (no zenoh, no queues):")
        lines.append(table(["pass", "RSS MiB", "ratio to pass 2", "live objects"],
                           [[x["pass"], round(x["rss_mib"], 1),
                             round(x["rss_mib"] / w[min(1, len(w) - 1)]["rss_mib"], 3),
                             x["objects"]] for x in w]))
    lines.append("")
    lines.append("PASS: nothing lost, balance closed, RSS bounded" if ok else
                 "FAIL: see the tables above")
    return "\n".join(lines), ok


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0],
                                formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    p.add_argument("--quick", action="store_true",
                   help="3 min of robot time per robot (a smoke run)")
    p.add_argument("--minutes", type=float, default=30.0,
                   help="robot time per robot, minutes")
    p.add_argument("--robots", type=int, default=2)
    p.add_argument("--speed", type=float, default=5.0, help="x real time")
    p.add_argument("--batch", type=int, default=10, help="samples per message")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--worker-passes", type=int, default=None,
                   help="passes of the in-process worker-only run (default: 2 with "
                        "--quick, else the soak's number of passes)")
    p.add_argument("--tag", default="",
                   help="suffix of the output files (benchmarks/out/soak_benchmark{_quick}"
                        "{TAG}.json and .txt)")
    args = p.parse_args(argv)
    minutes = 3.0 if args.quick else args.minutes
    with tempfile.TemporaryDirectory() as tmp:
        res = run_soak(minutes, args.robots, args.speed, args.batch, args.seed,
                       Path(tmp))
        n = args.worker_passes if args.worker_passes is not None else (
            2 if args.quick else res["passes"])
        res["worker"] = worker_rss(n, args.seed, Path(tmp)) if n > 0 else []
    res["command"] = "python benchmarks/soak_benchmark.py " + " ".join(
        argv if argv is not None else sys.argv[1:])
    text, ok = report(res)
    print(text)
    res["passed"] = ok
    stem = ("soak_benchmark_quick" if args.quick else "soak_benchmark") + args.tag
    save_json(f"{stem}.json", res)
    (OUT / f"{stem}.txt").write_text(text + "\n")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
