"""``pwmp agent --config agent.toml``: the streaming edge agent on Eclipse Zenoh.

Also ``python -m pwmp.cli.agent -c agent.toml``. SIGINT/SIGTERM stop it cleanly (every
zenoh resource closed), SIGHUP reloads every robot's model file.
"""

from __future__ import annotations

import argparse
import gc
import importlib
import logging
import signal
import sys
import threading
from collections.abc import Callable

import zenoh

from pwmp.agent.config import AgentConfig
from pwmp.agent.runtime import AgentRuntime, build_zenoh_config
from pwmp.cli._signals import stop_on_signals

log = logging.getLogger("pwmp.agent")


def run_agent(cfg: AgentConfig, stop: threading.Event,
              pipeline_factory: Callable | None = None,
              on_ready: Callable[[], None] | None = None,
              reload: threading.Event | None = None) -> int:
    """Open the session, run until ``stop`` is set, shut down cleanly; each time
    ``reload`` is set (SIGHUP), every robot's model file is reloaded. The SCADA
    bridges of the file's ``[opcua]``/``[mqtt]`` run on the same session."""
    with zenoh.open(build_zenoh_config(cfg.zenoh)) as session:
        runtime = AgentRuntime(cfg, pipeline_factory)
        runtime.start(session)
        bridges = None
        if cfg.bridges is not None:      # [opcua]/[mqtt]: the SCADA bridges, in-process
            from pwmp.agent.bridges.embedded import start_agent_bridges

            try:
                bridges = start_agent_bridges(cfg, session)
            except BaseException:
                runtime.stop()
                raise
        # models and pipelines live as long as the process: move them out of the
        # collector's reach so that full collections (tens of ms on a loaded machine)
        # do not rescan them on the latency path
        gc.collect()
        gc.freeze()
        try:
            if on_ready is not None:
                on_ready()
            log.info("agent running for %s", ", ".join(r.name for r in cfg.robots))
            reload = reload or threading.Event()
            while not stop.is_set():
                if reload.wait(0.2):
                    reload.clear()
                    log.info("reloading the model files")
                    runtime.request_reload()
        finally:
            if bridges is not None:
                bridges.stop()
            runtime.stop()
    return 0


def _factory_from_spec(spec: str) -> Callable:
    module, _, name = spec.partition(":")
    return getattr(importlib.import_module(module), name)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of ``pwmp agent`` / ``python -m pwmp.cli.agent``."""
    from pwmp.cli._agent_args import add_arguments as add_config_arguments

    add_config_arguments(parser)
    parser.add_argument("--pipeline-factory", metavar="MODULE:CALLABLE",
                        help="alternative pipeline factory (tests, experiments)")
    parser.add_argument("--log-level", default="INFO",
                        help="logging level of the agent's stderr log")


def run(args: argparse.Namespace) -> int:
    """Run until SIGINT/SIGTERM; every zenoh resource is closed on the way out."""
    from pwmp.agent.config import ConfigError
    from pwmp.cli._agent_args import config_from_args

    logging.basicConfig(level=args.log_level.upper(),
                        format="%(asctime)s %(name)s %(levelname)s %(message)s")
    try:
        cfg = config_from_args(args)
    except ConfigError as err:
        print(f"pwmp-agent: {err}", file=sys.stderr)
        return 2
    factory = _factory_from_spec(args.pipeline_factory) if args.pipeline_factory else None
    stop, reload = threading.Event(), threading.Event()
    stop_on_signals(stop)
    signal.signal(signal.SIGHUP, lambda *_: reload.set())
    return run_agent(cfg, stop, factory,
                     on_ready=lambda: print("pwmp-agent: ready", file=sys.stderr,
                                           flush=True),
                     reload=reload)


def main(argv: list[str] | None = None) -> int:
    """``python -m pwmp.cli.agent -c agent.toml [--mode ...]``: ``pwmp agent``, with its
    one-line failures and exit codes; SIGINT/SIGTERM stop it."""
    from pwmp.cli import main as pwmp_main

    return pwmp_main(["agent", *(sys.argv[1:] if argv is None else argv)])


if __name__ == "__main__":
    sys.exit(main())
