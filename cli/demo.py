"""``pwmp demo``: the main job on the embedded default, nothing external needed.

Simulates the built-in SCARA, fits a model on healthy trajectories (Algorithm 1),
evaluates it on unseen ones (Tables 1, 2, 5), injects the paper's three faults
(eqs. 30–32) on axis 1 and runs the detector over them (`pwmp detect`). Then, unless
``--offline``, the same data go over a real Eclipse Zenoh bus on 127.0.0.1: an
in-process router, the streaming agent, and a replay of healthy motion followed by the
faults, faster than real time, with alarms and localisation printed as they arrive.

With ``--scada`` the SCADA bridges join the bus too: the OPC UA Alarms & Conditions
server (anonymous read-only, no security: loopback only) and, when mosquitto is
installed, a broker on 127.0.0.1 with the MQTT bridge; after the replay they keep
serving the retained alarm states (``--hold``, default until Ctrl-C) for a client.
"""

from __future__ import annotations

import argparse
import contextlib
import logging
import sys
import tempfile
import threading
import time
from pathlib import Path

from pwmp.cli._args import non_negative_float, positive_float, positive_int
from pwmp.models.core.errors import PwmpError

# the faults of the demo on a 180 s test timeline; other lengths scale them
FAULTS_180 = (("relative", 0.10, 10.0, 40.0), ("friction", 0.10, 60.0, 90.0),
              ("bias", 0.12, 110.0, 140.0))


def add_arguments(parser):
    parser.add_argument("--out", default=None,
                        help="folder for the data and model (default: a temp folder)")
    parser.add_argument("--train", type=positive_int, default=12,
                        help="healthy trajectories (a quarter calibrates η)")
    parser.add_argument("--test", type=positive_int, default=6, help="test trajectories")
    parser.add_argument("--duration", type=positive_float, default=30.0,
                        help="seconds per simulated trajectory (default 30)")
    parser.add_argument("--th", type=float, default=0.3, help="precision threshold")
    parser.add_argument("--degree", type=positive_int, default=3,
                        help="polynomial degree (default 3)")
    parser.add_argument("--seed", type=int, default=0, help="seed of the simulation")
    bus = parser.add_argument_group("live part (zenoh on 127.0.0.1)")
    bus.add_argument("--offline", action="store_true",
                     help="skip the bus: simulate, fit, evaluate and detect only")
    bus.add_argument("--speed", type=positive_float, default=50.0,
                     help="replay at real time x SPEED (default 50)")
    bus.add_argument("--batch", type=positive_int, default=25,
                     help="samples per bus message (default 25)")
    scada = parser.add_argument_group("SCADA bridges (--scada)")
    scada.add_argument("--scada", action="store_true",
                       help="also serve the alarms over OPC UA and MQTT (docs/scada.md)")
    scada.add_argument("--opcua-port", type=port_number, default=4840,
                       help="OPC UA server port on 127.0.0.1 (default 4840)")
    scada.add_argument("--mqtt-port", type=port_number, default=0,
                       help="mosquitto port on 127.0.0.1 (default 0: a free one)")
    scada.add_argument("--mosquitto", type=Path, metavar="BINARY",
                       help="mosquitto binary (default: on PATH, else /usr/sbin)")
    scada.add_argument("--hold", type=non_negative_float, metavar="S",
                       help="seconds to keep serving after the replay (default: "
                            "until Ctrl-C)")


def _say(text):
    print(text, file=sys.stderr, flush=True)


def port_number(text: str) -> int:
    value = int(text)
    if not 0 <= value < 65536:
        raise argparse.ArgumentTypeError(f"{text}: a port is 0..65535")
    return value


def fault_windows(span: float) -> list[tuple[str, float, float, float]]:
    """The demo's three faults, scaled from a 180 s timeline to ``span`` seconds."""
    k = span / 180.0
    return [(kind, size, a * k, b * k) for kind, size, a, b in FAULTS_180]


def run(args) -> int:
    from pwmp.models.core.pipeline import detect_recording
    from pwmp.models.core.calibration import calibrate_model
    from pwmp.models.fit.evaluate import evaluate, format_table
    from pwmp.models.sim.faults import inject_fault
    from pwmp.models.fit.fitting import FitConfig, ProgressPrinter, fit_model
    from pwmp.models.core.modelfile import load_model, save_model
    from pwmp.models.core.recording import save_recording
    from pwmp.models.sim.simulate import simulate

    steps = 4 if args.offline else 5
    if args.scada and args.offline:
        raise PwmpError("--scada needs the bus: drop --offline")
    if args.scada:
        _check_free(args.opcua_port, "--opcua-port")   # before minutes of fitting
    out = Path(args.out or tempfile.mkdtemp(prefix="pwmp-demo-"))
    out.mkdir(parents=True, exist_ok=True)
    _say(f"[1/{steps}] simulating {args.train} + {args.test} trajectories of "
         f"{args.duration:g} s (SCARA RRPR, 250 Hz) into {out}")
    train = simulate(args.train, args.duration, seed=args.seed)
    test = simulate(args.test, args.duration, seed=args.seed + 1)
    save_recording(train, out / "train.csv.gz")
    cfg = FitConfig(th=args.th, degree=args.degree, seed=args.seed)
    _say(f"[2/{steps}] fitting th={args.th}, degree {args.degree} (Algorithm 1, "
         f"{cfg.fit_mode} mode)")
    t0 = time.perf_counter()
    model = fit_model(train, cfg, progress=ProgressPrinter(range(1, train.n_axes + 1)),
                      calibrate=calibrate_model)
    model_id = save_model(model, out / "model.pwmp")
    model = load_model(out / "model.pwmp")
    print(f"model {model_id} fitted in {time.perf_counter() - t0:.1f} s "
          f"-> {out / 'model.pwmp'}")
    _say(f"[3/{steps}] evaluating on unseen trajectories")
    print(format_table(evaluate(model, test)))
    span = test.n_samples * model.features.dt
    windows = fault_windows(span)
    _say(f"[4/{steps}] injecting eqs. (30)-(32) on axis 1 and detecting")
    faulty = test
    for kind, size, a, b in windows:
        faulty = inject_fault(faulty, kind, 1, size, a, b)
    save_recording(faulty, out / "faulty.csv.gz")
    report, *_ = detect_recording(model, faulty)
    dt = model.features.dt
    where = ", ".join(f"{a:g}-{b:g} s" for _, _, a, b in windows)
    print(f"{len(report['alarms'])} alarm interval(s) on {report['rows']} rows "
          f"(faults on axis 1 at {where}):")
    for a in report["alarms"]:
        print(f"  axis {a['axis']}: {a['start'] * dt:7.2f}-{a['end'] * dt:7.2f} s, "
              f"peak M/eta {a['peak_ratio']:.2f}, localised to axis "
              f"{a['localised_axis']}")
    if not args.offline:
        _live(args, out, model, faulty, windows, steps)
    print(f"files: {out}")
    return 0


def _live(args, out, model, faulty, windows, steps) -> None:
    import numpy as np

    from pwmp.agent.demo_live import Fault, concatenate, live_demo, print_summary
    from pwmp.models.sim.simulate import simulate

    n_healthy = 1
    healthy = simulate(n_healthy, args.duration, seed=args.seed + 2)
    rec = concatenate(healthy, faulty)
    off = healthy.n_samples
    faults = []
    # fault rows of the concatenated recording, one Fault per injected window
    dt = model.features.dt
    for kind, _size, a, b in windows:
        rows = np.flatnonzero(rec.fault[off:] != 0) + off
        rows = rows[(rows - off >= np.ceil(a / dt - 1e-9))
                    & (rows - off < np.ceil(b / dt - 1e-9))]
        if rows.size:
            faults.append(Fault(kind, int(rec.fault[rows[0]]), int(rows[0]),
                                int(rows[-1])))
    _say(f"[5/{steps}] live: {n_healthy} healthy trajectory(ies) "
         f"({healthy.n_samples * dt:.0f} s) then the faulty ones over zenoh; faults at "
         + ", ".join(f"{f.start * dt:.1f}-{(f.end + 1) * dt:.1f} s" for f in faults)
         + " on the bus timeline")
    print("alarms and localisation as they arrive on the bus:", flush=True)
    attach = (lambda endpoint: _scada(args, out, endpoint)) if args.scada else None
    summary = live_demo(out / "model.pwmp", rec, faults, speed=args.speed,
                        batch=args.batch, say=_say, attach=attach)
    if not args.scada:                   # else printed before the hold
        print_summary(summary)


def _check_free(port: int, option: str) -> None:
    import socket

    if port == 0:
        return
    with socket.socket() as s:
        try:
            s.bind(("127.0.0.1", port))
        except OSError as exc:
            raise PwmpError(f"127.0.0.1:{port} is not free ({exc.strerror}): choose "
                            f"another {option}") from None


@contextlib.contextmanager
def _scada(args, out: Path, endpoint: str):
    """The bridges on their own zenoh session to the demo's router (as a SCADA
    bridge process would be); yields the hold run after the summary."""
    import zenoh

    from pwmp.agent.bridges.broker import BrokerError, LocalBroker
    from pwmp.agent.bridges.config import BridgeConfig, MqttSettings, OpcUaSettings
    from pwmp.agent.bridges.embedded import EmbeddedBridges
    from pwmp.agent.demo_live import client_config, free_port, print_summary

    opcua = OpcUaSettings(endpoint=f"opc.tcp://127.0.0.1:{args.opcua_port}/pwmp",
                          policies=("NoSecurity",), allow_anonymous=True,
                          name="pwmp demo")
    with contextlib.ExitStack() as stack:
        mqtt = None
        try:
            broker = stack.enter_context(LocalBroker(
                out / "mosquitto", args.mqtt_port or free_port(), binary=args.mosquitto))
            mqtt = MqttSettings(broker=broker.url, client_id="pwmp-demo")
        except BrokerError as exc:
            print(f"pwmp demo: {exc}: going on without MQTT", file=sys.stderr, flush=True)
        session = stack.enter_context(zenoh.open(client_config(endpoint)))
        # ERROR: asyncua warns that NoSecurity sends passwords in clear (none here)
        bridges = EmbeddedBridges(BridgeConfig(robots=("demo",)), opcua, mqtt,
                                  quiet=logging.ERROR)
        bridges.start(session)
        stack.callback(bridges.stop)
        for line in _how_to_connect(opcua, mqtt):
            _say(line)

        def hold(summary) -> None:
            print_summary(summary)
            _hold(args.hold)
        yield hold


def _how_to_connect(opcua, mqtt) -> list[str]:
    url = opcua.endpoint
    lines = [f"  OPC UA: {url} (anonymous, read-only, no security; loopback only): "
             "conditions under Objects/PWMP/demo/Axis<S>/Alarm, events from the Server "
             f"object, e.g. uals -u {url} -p 0:Objects,2:PWMP,2:demo -d 3 -l"]
    if mqtt is not None:
        _, port, _ = mqtt.host_port
        lines.append(f"  MQTT: {mqtt.broker}, retained: mosquitto_sub -h 127.0.0.1 "
                     f"-p {port} -t 'pwmp/#' -v")
    return lines


def _hold(seconds: float | None) -> None:
    """Serve until ``seconds`` pass (None: until SIGINT/SIGTERM)."""
    stop = threading.Event()
    from pwmp.cli._signals import restore, stop_on_signals, wait_stop

    old = stop_on_signals(stop)
    try:
        _say("SCADA bridges serving the retained alarm states "
             + ("until Ctrl-C" if seconds is None else f"for {seconds:g} s"))
        wait_stop(stop, seconds)
    finally:
        restore(old)
