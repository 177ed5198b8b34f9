"""The live half of ``pwmp demo``: a whole bus on 127.0.0.1, nothing external.

An in-process zenoh router on a free loopback port, the agent runtime on its own client
session, a watcher session printing alarms and localisation as they arrive on the bus,
and a replay of healthy motion then the injected faults (faster than real time). Every
wait is bounded and every zenoh resource is closed on the way out, so the demo always
ends.
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import socket
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import zenoh

from pwmp.agent.config import ZenohSettings, single_robot_config
from pwmp.agent.observe import BusWatcher, Received, intervals_from_messages
from pwmp.agent.replay import Replayer, recording_dt, recording_messages
from pwmp.agent.runtime import AgentRuntime, build_zenoh_config
from pwmp.models.core.modelfile import load_model

WAIT = 30.0
"""Upper bound (s) of each wait: the agent catching up, messages arriving."""


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def open_loopback_router(attempts: int = 5) -> tuple[zenoh.Session, int]:
    """An in-process router on a free loopback port: ``(session, port)``.

    :func:`free_port` releases the port it found before zenoh binds it, so another
    process may take it in between; the router then fails to listen and is opened on
    a new port, up to ``attempts`` times (the last ``zenoh.ZError`` propagates)."""
    for attempt in range(attempts):
        port = free_port()
        try:
            return zenoh.open(loopback_router_config(port)), port
        except zenoh.ZError:
            if attempt == attempts - 1:
                raise
    raise ValueError("attempts must be >= 1")


def loopback_router_config(port: int) -> zenoh.Config:
    """A router listening on tcp/127.0.0.1:<port> only, with scouting off."""
    return zenoh.Config.from_json5(json.dumps({
        "mode": "router",
        "listen": {"endpoints": [f"tcp/127.0.0.1:{port}"]},
        "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": False}},
    }))


def client_config(endpoint: str) -> zenoh.Config:
    """A client session connecting to ``endpoint`` only (scouting off)."""
    return build_zenoh_config(ZenohSettings(connect=(endpoint,)))


@dataclass(frozen=True)
class Fault:
    kind: str
    axis: int
    start: int      # rows, inclusive
    end: int        # rows, inclusive


def concatenate(first, second):
    """``first`` then ``second`` as one recording (trajectory ids kept distinct)."""
    from pwmp.models.core.recording import Recording

    def cat(a, b):
        return None if a is None or b is None else np.concatenate([a, b])
    fa = first.fault if first.fault is not None else np.zeros(first.n_samples, np.int64)
    fb = second.fault if second.fault is not None else np.zeros(second.n_samples,
                                                                 np.int64)
    return Recording(t=np.concatenate([first.t, second.t]),
                     q=np.concatenate([first.q, second.q]),
                     tau=np.concatenate([first.tau, second.tau]),
                     trajectory=np.concatenate([first.trajectory,
                                                second.trajectory
                                                + first.trajectory.max() + 1]),
                     qd=cat(first.qd, second.qd), qdd=cat(first.qdd, second.qdd),
                     fault=np.concatenate([fa, fb]), source="demo")


def _fmt_alarm(m: Received, dt: float) -> str | None:
    b = m.body
    if m.kind == "alarm" and b.get("type") == "alarm":
        ratio = b.get("ratio")
        r = f"{ratio:.2f}" if ratio is not None else "n/a"
        return (f"  [bus {b['t']:7.2f} s] axis {b['axis']} alarm {b['kind']:<8} "
                f"(M/eta {r}, severity {b.get('severity_name', b.get('severity'))})")
    if m.kind == "localisation":
        fa = b["faulty_axis"]
        what = f"faulty axis {fa}" if fa is not None else "no axis in alarm"
        return (f"  [bus {b['t']:7.2f} s] localisation: {what}, active {b['active']}"
                + (" (several axes: common cause?)" if b.get("several") else ""))
    return None


def live_demo(model_path: str | Path, rec, faults: list[Fault], *, speed: float = 30.0,
              batch: int = 25, say: Callable[[str], None] | None = None,
              out=sys.stdout, attach: Callable | None = None) -> dict:
    """Run the bus part of the demo on ``rec`` (healthy rows then faulty rows).

    Returns a summary dict: ``faults`` (each with the alarm that saw it, if any, and
    its localisation), ``false_alarms`` (alarm intervals overlapping no fault),
    ``messages`` (counts by kind) and ``status`` (the agent's sample counters).

    ``attach(endpoint)``, a context manager, is entered with the router's endpoint
    once the agent runs and exited before the bus closes (``pwmp demo --scada``: the
    SCADA bridges); if what it yields is callable, it is called with the summary
    while the bus is still up.
    """
    say = say or (lambda s: print(s, file=sys.stderr, flush=True))
    dt = recording_dt(rec)
    cfg = single_robot_config(model_path, "demo")
    router, port = open_loopback_router()   # closed by the `with router` below
    endpoint = f"tcp/127.0.0.1:{port}"
    cfg = dataclasses.replace(
        cfg, queue_size=max(cfg.queue_size, 4 * rec.n_samples // batch + 16),
        zenoh=dataclasses.replace(cfg.zenoh, connect=(endpoint,)))

    def show(m: Received) -> None:
        line = _fmt_alarm(m, dt)
        if line is not None:
            print(line, file=out, flush=True)

    say(f"  zenoh router on {endpoint} (in-process); agent, watcher and replay "
        "connect to it")
    with router, \
            zenoh.open(build_zenoh_config(cfg.zenoh)) as agent_s, \
            zenoh.open(client_config(endpoint)) as client:
        runtime = AgentRuntime(cfg).start(agent_s)
        try:
            with (attach or _no_attachment)(endpoint) as attached, \
                    BusWatcher(client, "demo", on_message=show) as watch:
                _wait_routed(runtime, watch)
                say(f"  replaying {rec.n_samples} samples ({rec.n_samples * dt:.0f} s "
                    f"of motion) at x{speed:g}, {batch} samples a message")
                replayer = Replayer(client, "demo", speed=speed, wait_subscribers=WAIT)
                t0 = time.monotonic()
                # the watcher prints as the replay goes: it is drained from this
                # thread between messages
                stats = _replay_printing(replayer, recording_messages(rec, batch=batch),
                                         watch)
                status = _wait_processed(client, rec.n_samples)
                seen_rows = lambda w: intervals_from_messages(
                    w.messages, rec.n_samples, dt)
                # every event was published before the status reply; give the last
                # ones a bounded moment to arrive
                n_before = -1
                while n_before != len(watch.messages):
                    n_before = len(watch.messages)
                    watch.drain(0.2)
                intervals = seen_rows(watch)
                wall = time.monotonic() - t0
                summary = _summary(faults, intervals, watch.messages, status, stats, dt,
                                   wall, window=metric_window(load_model(model_path)))
                if callable(attached):
                    attached(summary)
        finally:
            runtime.stop()
    return summary


@contextlib.contextmanager
def _no_attachment(endpoint: str):
    yield None


def metric_window(model) -> int:
    """The longest window T of eq. (1) among the axes with a metric (0 when none has
    one): how long after a fault its alarm may still start. An unmonitored axis (no
    polynomial) has no metric and does not count."""
    return max((a.calibration.metric.window for a in model.axes
                if a.calibration.metric is not None), default=0)


def _wait_routed(runtime: AgentRuntime, watch: BusWatcher) -> None:
    from pwmp.agent.replay import wait_matching

    for key, pub in runtime.publishers("demo").items():
        if not wait_matching(pub, WAIT):
            raise RuntimeError(f"the watcher never subscribed to {key}")


def _replay_printing(replayer: Replayer, messages, watch: BusWatcher):
    def interleaved():
        for i, m in enumerate(messages):
            if i % 8 == 0:
                watch.drain(0.0)
            yield m
    return replayer.run([interleaved()])


def _wait_processed(session: zenoh.Session, n: int) -> dict:
    from pwmp.agent import wire

    deadline = time.monotonic() + WAIT
    while True:
        replies = list(session.get("robots/demo/agent/status", timeout=5.0))
        s = {}
        if replies and replies[0].ok is not None:
            s = wire.decode_output(bytes(replies[0].ok.payload),
                                   str(replies[0].ok.encoding))["samples"]
        if s.get("processed", 0) >= n or time.monotonic() > deadline:
            return s


def _summary(faults, intervals, messages, status, stats, dt, wall, window) -> dict:
    rows = []
    used = set()
    for f in faults:
        # a detection is an alarm that goes active while the fault is on (or within one
        # metric window after it: M lags by up to a window); an alarm already active
        # when the fault starts is not one
        hits = [(i, iv) for i, iv in enumerate(intervals)
                if f.start <= iv["start"] <= f.end + window]
        used.update(i for i, _ in hits)
        on_axis = [h for h in hits if h[1]["axis"] == f.axis]
        hit = (on_axis or hits or [None])[0]
        rows.append({"kind": f.kind, "axis": f.axis, "start_s": f.start * dt,
                     "end_s": (f.end + 1) * dt, "seen": hit is not None,
                     "alarm_axis": hit[1]["axis"] if hit else None,
                     "alarm_start_s": hit[1]["start"] * dt if hit else None,
                     "localised_axis": hit[1]["localised_axis"] if hit else None})
    counts = {}
    for m in messages:
        counts[m.kind] = counts.get(m.kind, 0) + 1
    return {"faults": rows,
            "false_alarms": [iv for i, iv in enumerate(intervals) if i not in used],
            "intervals": intervals, "messages": counts, "status": status,
            "replay": {"samples": stats.samples, "messages": stats.messages,
                       "wall_s": wall}}


def print_summary(summary: dict, out=sys.stdout) -> None:
    print("summary (alarms seen on the bus):", file=out)
    print(f"  {'fault injected':<22} {'time':>15}   {'alarm seen':<22} localised",
          file=out)
    for f in summary["faults"]:
        seen = (f"axis {f['alarm_axis']} from {f['alarm_start_s']:.2f} s"
                if f["seen"] else "none")
        loc = f["localised_axis"]
        ok = "" if loc is None else (" (correct)" if loc == f["axis"] else " (wrong)")
        print(f"  {f['kind'] + ' on axis ' + str(f['axis']):<22} "
              f"{f['start_s']:6.1f}-{f['end_s']:6.1f} s   {seen:<22} "
              f"{'-' if loc is None else 'axis ' + str(loc)}{ok}", file=out)
    n_seen = sum(f["seen"] for f in summary["faults"])
    n_loc = sum(f["localised_axis"] == f["axis"] for f in summary["faults"])
    s = summary["status"]
    lost = sum(v for d in s.get("dropped", {}).values() for v in d.values()) \
        + s.get("queue_overflow", 0) + sum(s.get("rejected", {}).values())
    print(f"  faults injected: {len(summary['faults'])}, seen: {n_seen}, localised "
          f"to the faulty axis: {n_loc}; alarms outside any fault: "
          f"{len(summary['false_alarms'])}", file=out)
    r = summary["replay"]
    print(f"  bus: {r['samples']} samples in {r['messages']} messages, "
          f"{s.get('processed', 0)} processed by the agent, {lost} lost; "
          f"messages seen {summary['messages']}; {r['wall_s']:.1f} s", file=out)
