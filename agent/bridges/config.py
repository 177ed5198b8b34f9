"""The bridges' TOML sections: ``[opcua]``, ``[mqtt]``, ``[bridge]``, ``[metrics]``.

Two kinds of file hold them:

- a **bridge file** (``deploy/bridges.toml``, ``pwmp opcua|mqtt --config``): ``[zenoh]``
  (the bridge's own identity on the router) is validated by the agent's parser,
  ``[agent] prefix`` and ``[[robots]] name`` say which keys to follow;
- an **agent's file** (``deploy/agent.toml``: its ``[[robots]]`` have a ``model``):
  ``[opcua]`` and ``[mqtt]`` there make ``pwmp agent --config`` run those bridges in
  its own process, on its own session (:mod:`.embedded`, :func:`parse_agent_bridges`);
  ``pwmp opcua|mqtt --config`` accept such a file too, ignoring the agent's tables
  (``[detector]``, ``[join]``, ``[limits]``).

``[metrics]``, the rule: it is the endpoint of the process the file is written for.
In an agent's file it is the **agent's** (a bridge verb given that file leaves it
alone, its port being the agent's); in a bridge file it is the bridge's. The bridges'
own endpoint, in either kind of file, is ``[bridge.metrics]``, which wins over
``[metrics]``. Command-line options override the file.
"""

from __future__ import annotations

import os
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from urllib.parse import urlparse

from pwmp.agent.config import (
    AgentConfig,
    ConfigError,
    MetricsSettings,
    ZenohSettings,
    _Table,
    is_key_chunk,
    parse_config,
    parse_metrics,
)

POLICY_DEFAULT = ("Basic256Sha256_SignAndEncrypt",)


@dataclass(frozen=True)
class OpcUaSettings:
    endpoint: str = "opc.tcp://0.0.0.0:4840/pwmp"
    policies: tuple[str, ...] = POLICY_DEFAULT
    certificate: Path | None = None
    private_key: Path | None = None
    trust: Path | None = None
    """Folder of trusted client application (or CA) certificates."""
    users_file: Path | None = None
    """``name:password[:role]`` lines, role operator (default) or viewer."""
    allow_anonymous: bool = False
    max_time_shelved: float = 3600.0
    """MaxTimeShelved, seconds: the longest TimedShelve, and a one-shot's limit."""
    name: str = "pwmp SCADA bridge"
    application_uri: str = "urn:pwmp:scada:bridge"


@dataclass(frozen=True)
class MqttSettings:
    broker: str = "mqtt://127.0.0.1:1883"
    """``mqtt://HOST:PORT`` or ``mqtts://HOST:PORT`` (TLS)."""
    topic: str = "pwmp/{robot}/alarms/axis{axis}"
    localisation_topic: str = "pwmp/{robot}/localisation"
    status_topic: str = "pwmp/{robot}/agent"
    bridge_topic: str = "pwmp/bridge/{client_id}/status"
    """Retained ``online``; the last will sets it ``offline``."""
    client_id: str = "pwmp-bridge"
    qos: int = 1
    username: str | None = None
    password_file: Path | None = None
    ca_certificate: Path | None = None
    certificate: Path | None = None
    private_key: Path | None = None
    keepalive: int = 30
    reconnect_max: float = 30.0

    @property
    def host_port(self) -> tuple[str, int, bool]:
        u = urlparse(self.broker)
        tls = u.scheme == "mqtts"
        return u.hostname or "127.0.0.1", u.port or (8883 if tls else 1883), tls


@dataclass(frozen=True)
class BridgeConfig:
    robots: tuple[str, ...]
    prefix: str = "robots"
    zenoh: ZenohSettings = field(default_factory=ZenohSettings)
    timeout: float = 5.0
    opcua: OpcUaSettings = field(default_factory=OpcUaSettings)
    mqtt: MqttSettings = field(default_factory=MqttSettings)
    metrics: MetricsSettings = field(default_factory=MetricsSettings)


def _path(t: _Table, key: str, base: Path, *, folder: bool = False) -> Path | None:
    p = t.path(key, base, must_exist=False)
    return p


def parse_opcua(data: dict, source, base: Path) -> OpcUaSettings:
    t = _Table(data, source, "opcua")
    d = OpcUaSettings()
    endpoint = t.get("endpoint", (str,), d.endpoint)
    if not endpoint.startswith("opc.tcp://"):
        raise ConfigError(source, "opcua.endpoint", f"{endpoint!r} is not opc.tcp://HOST:PORT/PATH")
    out = OpcUaSettings(
        endpoint=endpoint, policies=t.strings("policies") or d.policies,
        certificate=_path(t, "certificate", base), private_key=_path(t, "private_key", base),
        trust=_path(t, "trust", base), users_file=_path(t, "users_file", base),
        allow_anonymous=t.get("allow_anonymous", (bool,), d.allow_anonymous),
        max_time_shelved=t.number("max_time_shelved", d.max_time_shelved, lo=0,
                                  lo_open=True),
        name=t.get("name", (str,), d.name),
        application_uri=t.get("application_uri", (str,), d.application_uri))
    t.finish()
    return out


def parse_mqtt(data: dict, source, base: Path) -> MqttSettings:
    t = _Table(data, source, "mqtt")
    d = MqttSettings()
    broker = t.get("broker", (str,), d.broker)
    if urlparse(broker).scheme not in ("mqtt", "mqtts") or not urlparse(broker).hostname:
        raise ConfigError(source, "mqtt.broker", f"{broker!r} is not mqtt(s)://HOST:PORT")
    topic = t.get("topic", (str,), d.topic)
    if "{robot}" not in topic or "{axis}" not in topic:
        raise ConfigError(source, "mqtt.topic", f"{topic!r} needs {{robot}} and {{axis}}")
    qos = t.integer("qos", d.qos, lo=0)
    if qos > 2:
        raise ConfigError(source, "mqtt.qos", f"must be 0, 1 or 2, got {qos}")
    out = MqttSettings(
        broker=broker, topic=topic,
        localisation_topic=t.get("localisation_topic", (str,), d.localisation_topic),
        status_topic=t.get("status_topic", (str,), d.status_topic),
        bridge_topic=t.get("bridge_topic", (str,), d.bridge_topic),
        client_id=t.get("client_id", (str,), d.client_id), qos=qos,
        username=t.get("username", (str,), None),
        password_file=_path(t, "password_file", base),
        ca_certificate=_path(t, "ca_certificate", base),
        certificate=_path(t, "certificate", base), private_key=_path(t, "private_key", base),
        keepalive=t.integer("keepalive", d.keepalive, lo=1),
        reconnect_max=t.number("reconnect_max", d.reconnect_max, lo=0, lo_open=True))
    t.finish()
    return out


BRIDGE_TABLES = ("opcua", "mqtt", "bridge")
"""The tables of an agent's file that start bridges in the agent (``[bridge]``: their
common settings)."""


def _bridge_table(data: dict, source) -> tuple[float, MetricsSettings | None]:
    """``[bridge] timeout`` and ``[bridge.metrics]`` (None when absent)."""
    b = _Table(data, source, "bridge")
    timeout = b.number("timeout", 5.0, lo=0, lo_open=True)
    metrics = b.get("metrics", (dict,), None)
    b.finish()
    return timeout, None if metrics is None else parse_metrics(metrics, source,
                                                               "bridge.metrics")


def _is_agent_file(robots: list) -> bool:
    return any(isinstance(r, dict) and "model" in r for r in robots)


def parse_bridge_config(data: dict, source="<config>", base_dir: Path | None = None
                        ) -> BridgeConfig:
    """A :class:`BridgeConfig` from a parsed TOML document (see the module docstring)."""
    base = Path(base_dir) if base_dir is not None else Path.cwd()
    top = _Table(data, source, "")
    robots = top.get("robots", (list,), [])
    names = []
    for i, r in enumerate(robots):
        name = r.get("name") if isinstance(r, dict) else None
        if not isinstance(name, str) or not is_key_chunk(name):
            raise ConfigError(source, f"robots[{i}].name", "a robot name (one key chunk) "
                              "is required")
        names.append(name)
    agent = top.get("agent", (dict,), {})
    # the agent's parser validates [zenoh] and the prefix (models are not needed here)
    zcfg = parse_config({"zenoh": top.get("zenoh", (dict,), {}),
                         "agent": {"prefix": agent.get("prefix", "robots")},
                         "robots": [{"name": "bridge", "model": "-"}]},
                        source, base, check_files=False)
    timeout, metrics = _bridge_table(top.get("bridge", (dict,), {}), source)
    if metrics is None:            # [metrics]: the agent's in an agent's file
        metrics = MetricsSettings() if _is_agent_file(robots) else \
            parse_metrics(top.get("metrics", (dict,), {}), source)
    return BridgeConfig(
        robots=tuple(names), prefix=zcfg.prefix, zenoh=zcfg.zenoh, timeout=timeout,
        opcua=parse_opcua(top.get("opcua", (dict,), {}), source, base),
        mqtt=parse_mqtt(top.get("mqtt", (dict,), {}), source, base),
        metrics=metrics)


@dataclass(frozen=True)
class AgentBridges:
    """The bridges an agent's file asks the agent to run (``[opcua]``, ``[mqtt]``,
    ``[bridge]``); a bridge whose table is absent is None."""

    opcua: OpcUaSettings | None = None
    mqtt: MqttSettings | None = None
    timeout: float = 5.0
    metrics: MetricsSettings = field(default_factory=MetricsSettings)
    """``[bridge.metrics]``: the bridges' own endpoint (``[metrics]`` is the agent's)."""


def parse_agent_bridges(tables: dict, source, base: Path) -> AgentBridges:
    """The :data:`BRIDGE_TABLES` of an agent's file (``pwmp.agent.config.parse_config``).

    Raises
    ------
    ConfigError
        A ``[bridge]`` without ``[opcua]`` or ``[mqtt]``, or a bad key.
    """
    if "opcua" not in tables and "mqtt" not in tables:
        raise ConfigError(source, "bridge", "configures the bridges of [opcua] or "
                          "[mqtt], and the file has neither")
    timeout, metrics = _bridge_table(tables.get("bridge", {}), source)
    return AgentBridges(
        opcua=parse_opcua(tables["opcua"], source, base) if "opcua" in tables else None,
        mqtt=parse_mqtt(tables["mqtt"], source, base) if "mqtt" in tables else None,
        timeout=timeout, metrics=metrics or MetricsSettings())


def agent_bridge_config(cfg: AgentConfig) -> BridgeConfig:
    """The :class:`BridgeConfig` of the bridges ``cfg`` (an agent's) runs in-process:
    its robots, its prefix, its zenoh session."""
    b = cfg.bridges if cfg.bridges is not None else AgentBridges()
    prefixes = {r.prefix for r in cfg.robots}
    return BridgeConfig(robots=tuple(r.name for r in cfg.robots),
                        prefix=prefixes.pop() if len(prefixes) == 1 else cfg.prefix,
                        zenoh=cfg.zenoh, timeout=b.timeout,
                        opcua=b.opcua or OpcUaSettings(), mqtt=b.mqtt or MqttSettings(),
                        metrics=b.metrics)


def mqtt_password(settings: MqttSettings, env: str = "PWMP_MQTT_PASSWORD") -> str | None:
    """The broker password: ``settings.password_file``'s first line, else ``$env``."""
    path = settings.password_file
    if path is not None:
        try:
            return path.read_text().strip()
        except OSError as exc:
            raise ConfigError(path, "mqtt.password_file",
                              f"cannot read the password ({exc.strerror})") from None
    return os.environ.get(env)


def load_bridge_config(path: str | Path) -> BridgeConfig:
    path = Path(path)
    try:
        data = tomllib.loads(path.read_text())
    except OSError as exc:
        raise ConfigError(path, "", f"cannot read: {exc.strerror or exc}") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(path, "", f"not TOML: {exc}") from None
    return parse_bridge_config(data, path, path.parent)
