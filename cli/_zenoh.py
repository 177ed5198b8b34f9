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


def add_wait_argument(parser: argparse.ArgumentParser, default: float = 10.0,
                      what: str = "the router") -> None:
    parser.add_argument("--wait", type=float, default=default, metavar="S",
                        help=f"seconds to wait for {what} (default {default:g})")


def open_session(args: argparse.Namespace, verb: str, *, period: float = 0.5,
                 settings: ZenohSettings | None = None):
    """``zenoh.open`` of the verb's session, retried until ``args.wait`` seconds pass.

    ``settings`` (default: the command line's, :func:`zenoh_settings`) when the verb
    reads its session from a file too (the bridges' ``[zenoh]``).

    A client started before its router (``agent & record & replay``) waits for it with
    one progress line on stderr instead of failing; past the bound the last
    ``zenoh.ZError`` propagates (exit 3, one line, from :func:`pwmp.cli.main`).
    """
    import sys
    import time

    import zenoh

    from pwmp.agent.runtime import build_zenoh_config

    settings = zenoh_settings(args) if settings is None else settings
    deadline = time.monotonic() + max(0.0, float(getattr(args, "wait", 0.0)))
    said = False
    while True:
        try:
            return zenoh.open(build_zenoh_config(settings))
        except zenoh.ZError:
            if time.monotonic() + period > deadline:
                raise
            if not said:
                where = ", ".join(settings.connect) or "a peer"
                print(f"pwmp {verb}: waiting up to {args.wait:g} s for {where}",
                      file=sys.stderr, flush=True)
                said = True
            time.sleep(period)  # a retry period, not a synchronisation: nothing to wait on
