"""The agent's command-line options: ``--config`` or ``--model``/``--robot``, and the
overrides of the file's values (:func:`pwmp.agent.config.apply_overrides`)."""

from __future__ import annotations

import argparse
import dataclasses
from pathlib import Path

from pwmp.agent.config import (
    MODES,
    AgentConfig,
    ConfigError,
    apply_overrides,
    load_config,
    single_robot_config,
)
from pwmp.agent.ros2 import FORMATS, LAYOUTS, NATIVE, ROS2
from pwmp.cli._args import positive_float


def joint_list(text: str) -> tuple[str, ...]:
    """``A,B,...`` -> joint names (argparse type)."""
    names = tuple(n.strip() for n in text.split(","))
    if not all(names):
        raise argparse.ArgumentTypeError(f"{text!r}: empty joint name")
    return names


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options that override the file, grouped next to what they configure."""
    g = parser.add_argument_group(
        "agent configuration", "either --config FILE, or --model and --robot for one "
        "robot with the built-in defaults")
    g.add_argument("--config", "-c", type=Path, help="agent TOML file")
    g.add_argument("--model", type=Path, help="model file of the single robot "
                   "(instead of --config)")
    g.add_argument("--robot", help="name of the single robot (key chunk), with --model")
    r = parser.add_argument_group(
        "ROS 2 input", "the single robot's input format (--model/--robot; in a "
        "--config file: [robots.input], docs/connecting.md)")
    r.add_argument("--input-format", choices=FORMATS, default=None,
                   help=f"the robot's input messages (default {NATIVE})")
    r.add_argument("--ros2-layout", choices=LAYOUTS, default=None,
                   help="zenoh keys of the JointState (default bridge: "
                   "zenoh-bridge-ros2dds; rmw_zenoh: ROS 2 over zenoh natively)")
    r.add_argument("--joints", type=joint_list, metavar="A,B,...",
                   help="joint names in axis order (default: the model's)")
    g.add_argument("--json", action="store_true",
                   help="publish JSON instead of msgpack (SCADA clients)")
    g.add_argument("--prefix", help="key prefix for every robot without its own")
    z = parser.add_argument_group("zenoh")
    z.add_argument("--mode", "-m", choices=MODES, help="zenoh session mode")
    z.add_argument("--connect", "-e", action="append", metavar="ENDPOINT",
                   help="endpoint to connect to (repeatable; replaces the file's)")
    z.add_argument("--listen", "-l", action="append", metavar="ENDPOINT",
                   help="endpoint to listen on (repeatable; replaces the file's)")
    z.add_argument("--zenoh-config", type=Path, metavar="FILE",
                   help="zenoh json5 configuration the options above override "
                   "(replaces the file's [zenoh] config_file)")
    d = parser.add_argument_group(
        "detector", "the metric window and η are the model's calibration (pwmp fit)")
    d.add_argument("--publish-period", type=positive_float,
                   help="seconds between residual telemetry messages")


def config_from_args(args: argparse.Namespace) -> AgentConfig:
    """``args.config`` (or ``--model``/``--robot``) with the overrides declared by
    :func:`add_arguments` applied."""
    model, robot = getattr(args, "model", None), getattr(args, "robot", None)
    fmt, layout = getattr(args, "input_format", None), getattr(args, "ros2_layout", None)
    joints = getattr(args, "joints", None)
    if args.config is not None:
        if model is not None or robot is not None:
            raise ConfigError("<command line>", "model",
                              "--model/--robot and --config are exclusive: put the "
                              "robot in the file")
        if fmt is not None or layout is not None or joints is not None:
            raise ConfigError("<command line>", "input-format", "--input-format, "
                              "--ros2-layout and --joints are for --model/--robot: "
                              "with --config, give [robots.input] in the file")
        cfg = load_config(args.config)
    elif model is not None and robot is not None:
        if (layout is not None or joints is not None) and fmt != ROS2:
            raise ConfigError("<command line>", "ros2-layout", "--ros2-layout and "
                              f"--joints need --input-format {ROS2}")
        table = None if fmt in (None, NATIVE) else {"format": fmt}
        if table is not None and layout is not None:
            table["layout"] = layout
        cfg = single_robot_config(model, robot, prefix=args.prefix or "robots",
                                  input=table, joints=joints)
    else:
        raise ConfigError("<command line>", "config",
                          "give --config FILE, or --model MODEL and --robot NAME")
    if args.zenoh_config is not None:
        if not args.zenoh_config.is_file():
            raise ConfigError("<command line>", "zenoh-config",
                              f"{args.zenoh_config}: no such file")
        cfg = dataclasses.replace(cfg, zenoh=dataclasses.replace(
            cfg.zenoh, config_file=args.zenoh_config))
    return apply_overrides(cfg, mode=args.mode,
                           connect=args.connect, listen=args.listen, json=args.json,
                           prefix=args.prefix,
                           publish_period=args.publish_period)
