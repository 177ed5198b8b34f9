"""Options shared by ``pwmp opcua`` and ``pwmp mqtt``: which agent keys to follow,
the zenoh session, the bridge's TOML file and the Prometheus endpoint."""

from __future__ import annotations

import argparse
import logging
import threading
from dataclasses import replace

from pwmp.cli._signals import stop_on_signals
from pwmp.cli._zenoh import (
    add_wait_argument,
    add_zenoh_arguments,
    open_session,
    zenoh_settings,
)
from pwmp.models.core.errors import PwmpError


def robot_names(text: str) -> tuple[str, ...]:
    from pwmp.agent.config import is_key_chunk

    names = tuple(n.strip() for n in text.split(",") if n.strip())
    bad = [n for n in names if not is_key_chunk(n)]
    if not names or bad:
        raise argparse.ArgumentTypeError(f"{text!r}: robot names separated by commas, "
                                         "no '/', wildcards or spaces")
    return names


def add_bridge_arguments(parser: argparse.ArgumentParser) -> None:
    g = parser.add_argument_group("agent")
    g.add_argument("--config", "-c", metavar="FILE",
                   help="bridge TOML ([zenoh], [[robots]], [opcua], [mqtt], [metrics]; "
                        "deploy/bridges.toml); the options below override it")
    g.add_argument("--robots", "-r", type=robot_names, metavar="R1,R2",
                   help="robots to bridge (default: the file's [[robots]])")
    g.add_argument("--prefix", help="the agent's key prefix (default robots)")
    g.add_argument("--metrics-port", type=int, metavar="PORT",
                   help="serve Prometheus metrics on 127.0.0.1:PORT")
    g.add_argument("--log-level", default="info",
                   choices=("debug", "info", "warning", "error"),
                   help="logging level of the stderr log")
    add_zenoh_arguments(parser)
    add_wait_argument(parser)


def bridge_config(args):
    """The :class:`BridgeConfig` of the file (if any) with the options applied."""
    from pwmp.agent.bridges.config import BridgeConfig, MetricsSettings, load_bridge_config

    cfg = load_bridge_config(args.config) if args.config else BridgeConfig(robots=())
    changes = {}
    if args.robots:
        changes["robots"] = args.robots
    if args.prefix:
        changes["prefix"] = args.prefix
    if args.connect or args.listen or args.zenoh_config or not args.config:
        z = zenoh_settings(args)
        changes["zenoh"] = replace(cfg.zenoh, mode=z.mode, connect=z.connect or cfg.zenoh.connect,
                                   listen=z.listen or cfg.zenoh.listen,
                                   config_file=z.config_file or cfg.zenoh.config_file)
    if args.metrics_port is not None:
        changes["metrics"] = MetricsSettings(port=args.metrics_port,
                                             address=cfg.metrics.address)
    cfg = replace(cfg, **changes)
    if not cfg.robots:
        raise PwmpError("no robot to bridge: give --robots or [[robots]] in --config")
    return cfg


def run_bridge(args, cfg, body) -> int:
    """Logging, zenoh session, source, metrics; ``body(cfg, source, session, stop)``
    runs the bridge until SIGINT/SIGTERM sets ``stop``."""
    from pwmp.agent.bridges.embedded import quiet_asyncua
    from pwmp.agent.bridges.source import AgentSource

    logging.basicConfig(level=args.log_level.upper(),
                        format="%(asctime)s %(name)s %(levelname)s %(message)s")
    quiet_asyncua()
    stop = threading.Event()
    stop_on_signals(stop)
    source = AgentSource(cfg.robots, cfg.prefix, timeout=cfg.timeout)
    # a router not up yet is waited for (--wait); past it, the zenoh.ZError is exit 3
    # in one line (pwmp.cli.main), as for every verb
    with open_session(args, args.verb, settings=cfg.zenoh) as session:
        metrics = None
        if cfg.metrics.port is not None:
            from pwmp.agent.bridges.metrics import BridgeCollector, serve

            metrics, _ = serve(BridgeCollector(source), cfg.metrics.port, cfg.metrics.address)
            print(f"pwmp {args.verb}: metrics on http://{cfg.metrics.address}:"
                  f"{metrics.server_port}/metrics", flush=True)
        try:
            return body(cfg, source, session, stop)
        finally:
            if metrics is not None:
                metrics.shutdown()

