"""The zenoh session options shared by ``pwmp replay`` / ``pwmp record`` / ``demo``.

In the manner of zenoh-python's ``examples/common/common.py``: ``--mode``,
``--connect``, ``--listen``, ``--config`` (a zenoh json5 file the others override).
"""

from __future__ import annotations

import argparse
from pathlib import Path

from pwmp.agent.config import MODES, ZenohSettings, _check_endpoints


def add_zenoh_arguments(parser: argparse.ArgumentParser) -> None:
    z = parser.add_argument_group("zenoh")
    z.add_argument("--mode", "-m", choices=MODES, default="client",
                   help="zenoh session mode (default client)")
    z.add_argument("--connect", "-e", action="append", metavar="ENDPOINT", default=[],
                   help="endpoint to connect to, e.g. tcp/127.0.0.1:7447 (repeatable)")
    z.add_argument("--listen", "-l", action="append", metavar="ENDPOINT", default=[],
                   help="endpoint to listen on (repeatable)")
    z.add_argument("--zenoh-config", type=Path, metavar="FILE",
                   help="zenoh json5 configuration the options above override")


def zenoh_settings(args: argparse.Namespace) -> ZenohSettings:
    src = "<command line>"
    return ZenohSettings(
        mode=args.mode,
        connect=_check_endpoints(src, "zenoh.connect", tuple(args.connect)),
        listen=_check_endpoints(src, "zenoh.listen", tuple(args.listen)),
        config_file=args.zenoh_config)
