"""``pwmp alarm ack|reset --robot R [--axis S]``: an operator's alarm command.

Queries the agent's ``<prefix>/<robot>/agent/ack`` (or ``agent/reset``) queryable and
prints what changed and every axis' state. On a deployed router this needs the
``operator`` identity (``--zenoh-config`` with its certificate or user/password):
SCADA is read-only there.
"""

from __future__ import annotations

import json

from pwmp.cli._zenoh import add_wait_argument, add_zenoh_arguments, open_session
from pwmp.cli._args import positive_float
from pwmp.models.core.errors import PwmpError


def add_arguments(parser) -> None:
    parser.add_argument("command", choices=("ack", "reset"),
                        help="ack: acknowledge; reset: clear a latched, acknowledged "
                             "alarm whose condition has returned")
    g = parser.add_argument_group("alarm")
    g.add_argument("--robot", "-r", required=True, help="robot name")
    g.add_argument("--axis", "-a", default="all",
                   help="axis S (from 1), a list S,T,…, or all (default)")
    g.add_argument("--by", default=None, help="operator name, logged by the agent")
    g.add_argument("--prefix", default="robots", help="key prefix (default robots)")
    g.add_argument("--timeout", type=positive_float, default=5.0, metavar="S",
                   help="seconds to wait for the agent's reply (default 5)")
    g.add_argument("--json", action="store_true", help="print the reply as JSON")
    add_wait_argument(g, default=5.0)
    add_zenoh_arguments(parser)


def selector(args) -> str:
    params = [f"axis={args.axis}"] + ([f"by={args.by}"] if args.by else [])
    return f"{args.prefix}/{args.robot}/agent/{args.command}?{';'.join(params)}"


def describe(body: dict) -> str:
    changed = ", ".join(map(str, body["changed"])) or "none"
    lines = [f"{body['command']} by {body['by']}: changed axes {changed}"]
    for ax in body["axes"]:
        flags = [name for name, on in (("latched", ax.get("latched")),
                                       ("unacknowledged", not ax.get("acked", True)))
                 if on]
        lines.append(f"  axis {ax['axis']}: {ax.get('state')}"
                     + (f" ({', '.join(flags)})" if flags else ""))
    return "\n".join(lines)


def run(args) -> int:
    from pwmp.agent import wire
    from pwmp.agent.config import is_key_chunk

    if not is_key_chunk(args.robot):
        raise PwmpError(f"--robot {args.robot!r} must name one robot (no '/', "
                        "wildcards, '?', ';' or spaces): commands go to one robot")
    sel = selector(args)
    with open_session(args, "alarm") as session:
        replies = list(session.get(sel, timeout=args.timeout))
    if not replies:
        raise PwmpError(f"no agent answered {sel} within {args.timeout:g} s (is it "
                        "running, and may this identity send alarm commands?)")
    errors = []
    for reply in replies:            # one agent per robot: one reply, normally
        if reply.ok is not None:
            body = wire.decode_output(bytes(reply.ok.payload), str(reply.ok.encoding))
            print(json.dumps(body) if args.json else describe(body))
            continue
        payload, enc = bytes(reply.err.payload), str(reply.err.encoding)
        try:
            errors.append(wire.decode_output(payload, enc).get("error"))
        except Exception:                      # not the agent's error: say what came
            errors.append(payload.decode("utf-8", "replace"))
    if errors:
        raise PwmpError(f"{sel}: {'; '.join(map(str, errors))}")
    return 0
