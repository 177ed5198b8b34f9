"""``pwmp mqtt``: the agent's alarm states as retained QoS 1 JSON on an MQTT broker.

    pwmp mqtt --connect tcp/127.0.0.1:7447 --robots r1,r2 --broker mqtt://127.0.0.1:1883

Topics ``pwmp/<robot>/alarms/axis<S>``, ``pwmp/<robot>/localisation``,
``pwmp/<robot>/agent`` and the bridge's ``pwmp/bridge/<client-id>/status`` (last will
``offline``); docs/scada.md has the payloads.
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

from pwmp.cli._bridge_args import add_bridge_arguments, run_bridge


def add_arguments(parser) -> None:
    g = parser.add_argument_group("mqtt")
    g.add_argument("--broker", help="mqtt://HOST:PORT or mqtts://HOST:PORT (TLS); "
                   "default mqtt://127.0.0.1:1883")
    g.add_argument("--topic", help="axis topic with {robot} and {axis} "
                   "(default pwmp/{robot}/alarms/axis{axis})")
    g.add_argument("--client-id", help="MQTT client id (default pwmp-bridge)")
    g.add_argument("--username", help="broker user")
    g.add_argument("--password-file", type=Path,
                   help="broker password (else $PWMP_MQTT_PASSWORD)")
    g.add_argument("--ca-certificate", type=Path, help="CA of the broker (mqtts)")
    add_bridge_arguments(parser)


def run(args) -> int:
    from pwmp.agent.bridges.config import mqtt_password, parse_mqtt
    from pwmp.agent.bridges.mqtt import MqttBridge
    from pwmp.cli._bridge_args import bridge_config
    from pwmp.cli._signals import wait_stop

    cfg = bridge_config(args)
    overrides = {k: v for k, v in (
        ("broker", args.broker), ("topic", args.topic), ("client_id", args.client_id),
        ("username", args.username), ("password_file", args.password_file),
        ("ca_certificate", args.ca_certificate)) if v is not None}
    settings = replace(cfg.mqtt, **overrides)
    # the [mqtt] checks (broker URL, topic placeholders) on the final settings
    parse_mqtt({"broker": settings.broker, "topic": settings.topic}, "<command line>",
               Path.cwd())
    password = mqtt_password(settings)

    def body(cfg, source, session, stop):
        bridge = MqttBridge(source, settings, password)
        bridge.start()
        source.start(session)
        print(f"pwmp mqtt: bridging {', '.join(cfg.robots)} to {settings.broker}",
              flush=True)
        try:
            wait_stop(stop)
        finally:
            bridge.stop()
            source.stop()
        return 0

    return run_bridge(args, cfg, body)
