"""``pwmp opcua``: the OPC UA Alarms & Conditions server of the agent's alarms.

    pwmp opcua --connect tcp/127.0.0.1:7447 --robots r1,r2 \\
        --endpoint opc.tcp://0.0.0.0:4840/pwmp --certificate server.pem \\
        --private-key server-key.pem --trust trusted/ --users-file opcua-users.txt

Anonymous sessions are refused unless ``--allow-anonymous``; the security policy is
Basic256Sha256 sign-and-encrypt unless ``--policy`` says otherwise (docs/scada.md).
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

from pwmp.cli._bridge_args import add_bridge_arguments, run_bridge
from pwmp.cli._args import positive_float


def add_arguments(parser) -> None:
    g = parser.add_argument_group("opcua")
    g.add_argument("--endpoint", help="opc.tcp://HOST:PORT/PATH "
                   "(default opc.tcp://0.0.0.0:4840/pwmp)")
    g.add_argument("--policy", action="append", metavar="NAME",
                   help="security policy (repeatable; default "
                        "Basic256Sha256_SignAndEncrypt; NoSecurity only if named)")
    g.add_argument("--certificate", type=Path, help="server certificate (PEM or DER)")
    g.add_argument("--private-key", type=Path, help="server private key (PEM)")
    g.add_argument("--trust", type=Path, metavar="DIR",
                   help="folder of trusted client (or CA) certificates")
    g.add_argument("--users-file", type=Path, metavar="FILE",
                   help="name:password[:operator|viewer] lines")
    g.add_argument("--allow-anonymous", action="store_true",
                   help="accept anonymous sessions (read-only)")
    g.add_argument("--max-time-shelved", type=positive_float, metavar="S",
                   help="MaxTimeShelved in seconds (default 3600)")
    g.add_argument("--dump", type=Path, metavar="FILE",
                   help="write the address space (text) to FILE once every robot's "
                        "agent was seen or missed, and keep serving")
    add_bridge_arguments(parser)


def _settings(args, cfg):
    s = cfg.opcua
    changes = {k: v for k, v in (
        ("endpoint", args.endpoint), ("certificate", args.certificate),
        ("private_key", args.private_key), ("trust", args.trust),
        ("users_file", args.users_file), ("max_time_shelved", args.max_time_shelved),
        ("policies", tuple(args.policy) if args.policy else None)) if v is not None}
    if args.allow_anonymous:
        changes["allow_anonymous"] = True
    return replace(s, **changes)


def run(args) -> int:
    import asyncio

    from pwmp.agent.bridges import opcua_space
    from pwmp.agent.bridges.opcua import OpcUaBridge, serve
    from pwmp.agent.bridges.opcua_security import user_manager
    from pwmp.cli._bridge_args import bridge_config

    cfg = bridge_config(args)
    settings = _settings(args, cfg)
    users = user_manager(settings)

    def body(cfg, source, session, stop):
        bridge = OpcUaBridge(source, settings, users)

        async def main():
            done = asyncio.Event()
            loop = asyncio.get_running_loop()

            def ready():
                print(f"pwmp opcua: serving {', '.join(cfg.robots)} on "
                      f"{settings.endpoint}", flush=True)
                loop.create_task(_until(stop, done))
                if args.dump is not None:
                    loop.create_task(_dump(bridge, source, args.dump))
            await serve(bridge, session, done, ready)

        asyncio.run(main())
        return 0

    async def _until(stop, done):
        import asyncio

        from pwmp.cli._signals import SLICE_S

        while not stop.is_set():        # the loop wakes: a signal's handler runs (_signals)
            await asyncio.sleep(SLICE_S)
        done.set()

    async def _dump(bridge, source, path):
        import asyncio

        def known(view):
            return view.alive is False or (view.alive and view.n_axes is not None)
        while not all(known(source.view(r)) for r in source.robots):
            await asyncio.sleep(0.05)           # the liveliness answers, the status
        await bridge.settled()
        path.write_text("\n".join(await opcua_space.dump(bridge.root)) + "\n")
        print(f"pwmp opcua: address space written to {path}", flush=True)

    return run_bridge(args, cfg, body)
