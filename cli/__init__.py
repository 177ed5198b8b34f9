"""The ``pwmp`` command: one verb a module (ros2cli style), imported lazily.

Each verb module defines ``add_arguments(parser)`` and ``run(args) -> int``. Results go
to stdout, progress to stderr; every failure is one line ``pwmp VERB: reason`` and an
exit code of :data:`EXIT_CODES`, never a traceback.
"""

from __future__ import annotations

import argparse
import importlib
import importlib.util
import sys

from pwmp.models.core.errors import PwmpError

#: exit status -> meaning (documented in README "Exit codes"; tested)
EXIT_CODES: dict[int, str] = {
    0: "success",
    1: "the verb ran and found what it reports as a failure (e.g. a shortfall)",
    2: "bad input: arguments, files, recordings, models, configuration",
    3: "cannot connect: no zenoh router/peer reachable, or an endpoint already in use",
    130: "interrupted (SIGINT)",
}

#: verb -> (module, one-line help). Agent verbs live in the agent package.
VERBS: dict[str, tuple[str, str]] = {
    "simulate": ("pwmp.cli.simulate", "simulate the built-in SCARA robot to a CSV"),
    "inject": ("pwmp.cli.inject", "inject a fault of eqs. (30)-(32) into a recording"),
    "fit": ("pwmp.cli.fit", "fit a piece-wise polynomial model (Algorithm 1)"),
    "calibrate": ("pwmp.cli.calibrate", "re-set η on a healthy commissioning run, no refit"),
    "evaluate": ("pwmp.cli.evaluate", "residual percentiles (22), MAE/MSE, sensitivity"),
    "info": ("pwmp.cli.info", "print a readable summary of a model file"),
    "detect": ("pwmp.cli.detect", "run the detector over a recording"),
    "plot": ("pwmp.cli.plot", "plot torques, residual metric, threshold and alarms"),
    "demo": ("pwmp.cli.demo", "the main job: simulate, fit, evaluate, detect"),
    "agent": ("pwmp.cli.agent", "run the streaming edge agent on Eclipse Zenoh"),
    "replay": ("pwmp.cli.replay", "publish a recording on the input keys"),
    "record": ("pwmp.cli.record", "record a robot's keys to MCAP"),
    "alarm": ("pwmp.cli.alarm", "acknowledge or reset a robot's alarms on the bus"),
    "import": ("pwmp.cli.import_", "convert a rosbag2/MCAP/vendor log to the CSV layout"),
    "opcua": ("pwmp.cli.opcua", "OPC UA Alarms & Conditions server of the agent's alarms"),
    "mqtt": ("pwmp.cli.mqtt", "the agent's alarm states as retained MQTT messages"),
}


def _available() -> dict[str, tuple[str, str]]:
    out = {}
    for verb, (module, help_) in VERBS.items():
        try:
            found = importlib.util.find_spec(module) is not None
        except ModuleNotFoundError:  # its package is not installed / not written
            found = False
        if found:
            out[verb] = (module, help_)
    return out


def build_parser() -> argparse.ArgumentParser:
    from pwmp.cli._args import DefaultsFormatter

    parser = argparse.ArgumentParser(
        prog="pwmp",
        description="Implicit piece-wise sparse polynomial residual generators "
        "for anomaly detection in manipulator robots.",
    )
    from pwmp.models import __version__

    parser.add_argument("--version", action="version", version=f"pwmp {__version__}")
    sub = parser.add_subparsers(dest="verb", metavar="VERB", required=True)
    for verb, (module, help_) in _available().items():
        p = sub.add_parser(verb, help=help_, description=help_,
                           formatter_class=DefaultsFormatter)
        mod = importlib.import_module(module)
        mod.add_arguments(p)
        p.set_defaults(_run=mod.run, _parser=p)
    return parser


def _first_line(exc: BaseException) -> str:
    """An exception's message on one line (zenoh appends the Rust source location)."""
    text = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
    return text.split("  at /")[0].rstrip()


def _os_reason(exc: OSError) -> str:
    what = exc.strerror or _first_line(exc)
    return f"{exc.filename}: {what}" if exc.filename is not None else what


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args, extra = parser.parse_known_args(argv)
    if extra:  # the verb's own usage, not the top-level one
        args._parser.error(f"unrecognized arguments: {' '.join(extra)}")
    try:
        return int(args._run(args) or 0)
    except PwmpError as exc:
        print(f"pwmp {args.verb}: {exc}", file=sys.stderr)
        return 2
    except OSError as exc:  # missing folder, permission, disk full
        print(f"pwmp {args.verb}: {_os_reason(exc)}", file=sys.stderr)
        return 2
    except BrokenPipeError:  # `pwmp ... | head`: the reader left, nothing to report
        return 0
    except KeyboardInterrupt:
        print(f"pwmp {args.verb}: interrupted", file=sys.stderr)
        return 130
    except Exception as exc:
        zenoh = sys.modules.get("zenoh")  # only a verb that opened a session imports it
        if zenoh is not None and isinstance(exc, zenoh.ZError):
            print(f"pwmp {args.verb}: cannot open the zenoh session: {_first_line(exc)}",
                  file=sys.stderr)
            return 3
        raise


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
