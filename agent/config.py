"""Agent configuration: a TOML file, validated once, with command-line overrides.

Example (``deploy/agent.toml`` carries a commented one)::

    [agent]
    prefix = "robots"          # key prefix; a robot may override it
    format = "msgpack"         # or "json" for SCADA clients
    queue_size = 8192          # input FIFO; overflow is counted (see subscribe)
    coalesce = 8192            # most queued messages worked off in one step
    subscribe = "auto"         # input subscribers: robot | prefix | auto (prefix from 8 robots)
    state_file = "/var/lib/pwmp/agent-state.json"   # persisted alarm states (optional)
    output_queue_size = 4096   # outputs waiting for the publisher thread

    [zenoh]
    mode = "client"            # client | peer | router
    connect = ["tcp/127.0.0.1:7447"]
    listen = []
    # config_file = "zenoh.json5"   # base zenoh config; the keys above override it
    [zenoh.tls]                # optional; paths relative to this file
    root_ca_certificate = "ca.pem"
    [zenoh.auth]               # optional zenoh user/password authentication
    user = "pwmp-agent"
    password_file = "/etc/pwmp/zenoh-password"   # or the env var named by password_env

    [detector]                 # the metric window and η are the model's (pwmp fit)
    publish_period = 0.1       # seconds between residual telemetry messages
    latching = false           # a cleared alarm stays latched until reset
    # on_delay, off_delay, clear_ratio, domain_delay: the alarm timing (seconds, ratio;
    # omitted: AlarmParams' defaults, docs/alarm_timing.md)

    [join]
    tolerance = 0.0005
    max_wait = 0.1
    max_pending = 4096
    max_gap = 0.1

    [limits]
    max_payload_bytes = 1048576
    max_batch = 10000

    [[robots]]
    name = "r1"
    model = "r1.pwmp"          # relative to this file
"""

from __future__ import annotations

import dataclasses
import os
import re
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from collections.abc import Sequence
from typing import TYPE_CHECKING, Any

from pwmp.agent.join import JoinParams
from pwmp.agent.ros2 import Ros2ConfigError, Ros2Settings, parse_input
from pwmp.agent.wire import FORMATS, Limits
from pwmp.models.core.alarms import AlarmParams
from pwmp.models.core.errors import PwmpError

if TYPE_CHECKING:       # the bridges' config module imports this one
    from pwmp.agent.bridges.config import AgentBridges

MODES = ("client", "peer", "router")
TLS_FILES = ("root_ca_certificate", "listen_certificate", "listen_private_key",
             "connect_certificate", "connect_private_key")
_CHUNK = re.compile(r"^[^/*$?#;\s]+$")


def is_key_chunk(name: str) -> bool:
    """One zenoh key chunk: no ``/``, wildcard (``*``, ``$``), ``?``, ``#``, ``;`` or
    space — what a robot name must be."""
    return bool(_CHUNK.match(name))
_ENDPOINT = re.compile(r"^[a-z0-9+\-]+/\S+$")


class ConfigError(PwmpError):
    """An agent configuration that cannot be used, naming the key at fault."""

    def __init__(self, source, key: str, reason: str):
        self.source, self.key, self.reason = str(source), key, reason
        super().__init__(f"{source}: [{key}] {reason}")


@dataclass(frozen=True)
class RobotConfig:
    name: str
    model: Path
    prefix: str
    ros2: Ros2Settings | None = None
    """ROS 2 JointState input (``[robots.input]``, :mod:`pwmp.agent.ros2`); None: the
    native schema. Its ``joints`` are empty when the TOML gives none: the model's
    ``joint_names`` are used when the pipeline is built (:func:`with_model_joints`)."""

    def key(self, suffix: str) -> str:
        """``<prefix>/<name>/<suffix>``."""
        return f"{self.prefix}/{self.name}/{suffix}"


@dataclass(frozen=True)
class TlsSettings:
    root_ca_certificate: Path | None = None
    listen_certificate: Path | None = None
    listen_private_key: Path | None = None
    connect_certificate: Path | None = None
    connect_private_key: Path | None = None
    enable_mtls: bool = False


@dataclass(frozen=True)
class AuthSettings:
    """zenoh user/password authentication. The password is never in the TOML file:
    it is read, when the session is configured, from ``password_file`` or else from
    the environment variable ``password_env``."""

    user: str
    password_file: Path | None = None
    password_env: str = "PWMP_ZENOH_PASSWORD"

    def password(self) -> str:
        if self.password_file is not None:
            try:
                return self.password_file.read_text().strip()
            except OSError as exc:
                raise ConfigError(self.password_file, "zenoh.auth.password_file",
                                  f"cannot read: {exc.strerror or exc}") from None
        value = os.environ.get(self.password_env)
        if not value:
            raise ConfigError("<environment>", "zenoh.auth.password_env",
                              f"${self.password_env} is not set (and no password_file)")
        return value


@dataclass(frozen=True)
class ZenohSettings:
    mode: str = "client"
    connect: tuple[str, ...] = ()
    listen: tuple[str, ...] = ()
    config_file: Path | None = None
    tls: TlsSettings | None = None
    multicast_scouting: bool = False
    auth: AuthSettings | None = None

    def json5_items(self) -> list[tuple[str, str]]:
        """``(key, json5 value)`` pairs for ``zenoh.Config.insert_json5``, in order."""
        import json

        items = [("mode", json.dumps(self.mode)),
                 ("scouting/multicast/enabled", json.dumps(self.multicast_scouting))]
        if self.connect:
            items.append(("connect/endpoints", json.dumps(list(self.connect))))
        if self.listen:
            items.append(("listen/endpoints", json.dumps(list(self.listen))))
        if self.tls is not None:
            for name in TLS_FILES:
                value = getattr(self.tls, name)
                if value is not None:
                    items.append((f"transport/link/tls/{name}", json.dumps(str(value))))
            if self.tls.enable_mtls:
                items.append(("transport/link/tls/enable_mtls", "true"))
        if self.auth is not None:
            items.append(("transport/auth/usrpwd/user", json.dumps(self.auth.user)))
            items.append(("transport/auth/usrpwd/password",
                          json.dumps(self.auth.password())))
        return items


@dataclass(frozen=True)
class DetectorSettings:
    """How the agent runs and publishes each robot's detector.

    What the detector computes — the metric M of eq. (1), its window and η of eq. (2)
    with its FA and r — is the model's calibration, fixed at ``pwmp fit``: a window
    other than the one η was calibrated for would void eq. (2)'s false-alarm bound.
    """

    publish_period: float = 0.1
    full_rate_residuals: bool = False
    """Publish every row's M on ``residuals`` (batch form, BLOCK): tests, diagnosis."""
    alarms: AlarmParams = field(default_factory=AlarmParams)
    """Alarm timing and latching: ``on_delay``, ``off_delay``, ``clear_ratio``,
    ``domain_delay``, ``latching`` (defaults :class:`~pwmp.models.core.alarms.AlarmParams`)."""

    @property
    def latching(self) -> bool:
        """Alarms latch on return to normal (``AlarmParams.latching``)."""
        return self.alarms.latching


#: ``[detector]`` alarm timing keys (``AlarmParams`` fields; its defaults)
_ALARM_TIMING = ("on_delay", "off_delay", "clear_ratio", "domain_delay")
_ALARMS = AlarmParams()

#: ``[detector]`` keys of earlier versions that nothing read: refused with the reason
_CALIBRATED = ("window", "window_s", "fa", "r")

SUBSCRIBE = ("auto", "robot", "prefix")
SHARED_FROM = 8
"""``agent.subscribe = "auto"`` shares one subscriber among this many robots or more."""


@dataclass(frozen=True)
class MetricsSettings:
    port: int | None = None
    """Prometheus endpoint port; None: no endpoint."""
    address: str = "127.0.0.1"


@dataclass(frozen=True)
class AgentConfig:
    robots: tuple[RobotConfig, ...]
    zenoh: ZenohSettings = field(default_factory=ZenohSettings)
    detector: DetectorSettings = field(default_factory=DetectorSettings)
    join: JoinParams = field(default_factory=JoinParams)
    limits: Limits = field(default_factory=Limits)
    format: str = "msgpack"
    queue_size: int = 8192
    prefix: str = "robots"
    coalesce: int = 8192
    """Most queued messages the worker takes at once (one pipeline call per robot)."""
    subscribe: str = "auto"
    """Input subscribers: ``"robot"`` one per robot (``<prefix>/<robot>/joint_$*``),
    ``"prefix"`` one per prefix for all its robots (``<prefix>/*/joint_$*``; it also
    receives robots this agent does not watch, counted as ``in_unknown_robot``), or
    ``"auto"``: ``"prefix"`` where at least :data:`SHARED_FROM` robots share a prefix.
    Each zenoh callback subscriber runs its own Python thread, and a hundred of them
    contending for the GIL cost far more than the messages they carry."""
    state_file: Path | None = None
    """Persisted alarm states (``agent/state.py``); None: states start fresh."""
    output_queue_size: int = 4096
    """Outputs waiting for the publisher thread; residual telemetry is dropped (counted)
    beyond half of it, alarms only when it is full (counted, logged)."""
    metrics: MetricsSettings = field(default_factory=MetricsSettings)
    """``[metrics]``: the Prometheus endpoint (docs/scada.md), off unless a port is set."""
    bridges: AgentBridges | None = None
    """``[opcua]``, ``[mqtt]``, ``[bridge]``: SCADA bridges run in the agent's process
    (``pwmp.agent.bridges.config.parse_agent_bridges``, docs/scada.md); None: none."""


# --------------------------------------------------------------------------- parsing


class _Table:
    """A TOML table being validated: typed getters that name the key on failure."""

    def __init__(self, data: Any, source, name: str):
        if not isinstance(data, dict):
            raise ConfigError(source, name, f"must be a table, got {type(data).__name__}")
        self.data, self.source, self.name = data, source, name
        self.used: set[str] = set()

    def _err(self, key: str, reason: str) -> ConfigError:
        return ConfigError(self.source, f"{self.name}.{key}" if self.name else key,
                           reason)

    def get(self, key: str, types: tuple, default: Any, *, required: bool = False):
        self.used.add(key)
        if key not in self.data:
            if required:
                raise self._err(key, "is required")
            return default
        value = self.data[key]
        if isinstance(value, bool) and bool not in types:
            raise self._err(key, f"must be {_names(types)}, got a boolean")
        if not isinstance(value, types):
            raise self._err(key, f"must be {_names(types)}, got {type(value).__name__}")
        return value

    def number(self, key: str, default: float, *, lo: float | None = None,
               lo_open: bool = False, hi_open: float | None = None) -> float:
        value = float(self.get(key, (int, float), default))
        if lo is not None and (value < lo or (lo_open and value == lo)):
            raise self._err(key, f"must be {'>' if lo_open else '>='} {lo}, got {value}")
        if hi_open is not None and value >= hi_open:
            raise self._err(key, f"must be < {hi_open}, got {value}")
        return value

    def integer(self, key: str, default: int, *, lo: int) -> int:
        value = self.get(key, (int,), default)
        if value < lo:
            raise self._err(key, f"must be >= {lo}, got {value}")
        return value

    def strings(self, key: str) -> tuple[str, ...]:
        value = self.get(key, (list, str), [])
        value = [value] if isinstance(value, str) else value
        if not all(isinstance(v, str) for v in value):
            raise self._err(key, "must be a list of strings")
        return tuple(value)

    def path(self, key: str, base: Path, *, must_exist: bool, required: bool = False):
        value = self.get(key, (str,), None, required=required)
        if value is None:
            return None
        p = Path(value).expanduser()
        p = p if p.is_absolute() else base / p
        if must_exist and not p.is_file():
            raise self._err(key, f"file not found: {p}")
        return p

    def finish(self) -> None:
        unknown = sorted(set(self.data) - self.used)
        if unknown:
            raise self._err(unknown[0], f"unknown key (known: {', '.join(sorted(self.used))})")


def _names(types: tuple) -> str:
    return " or ".join({int: "an integer", float: "a number", str: "a string",
                        bool: "a boolean", list: "a list", dict: "a table"}[t]
                       for t in types)


def _check_prefix(source, key: str, prefix: str) -> str:
    chunks = prefix.split("/")
    if not prefix or not all(_CHUNK.match(c) for c in chunks):
        raise ConfigError(source, key, f"{prefix!r} is not a key prefix: non-empty "
                          "'/'-separated chunks without wildcards or spaces")
    return prefix


def _check_endpoints(source, key: str, endpoints: tuple[str, ...]) -> tuple[str, ...]:
    for ep in endpoints:
        if not _ENDPOINT.match(ep):
            raise ConfigError(source, key, f"{ep!r} is not an endpoint "
                              "'<protocol>/<address>', e.g. 'tcp/127.0.0.1:7447'")
    return endpoints


_PENDING_JOINTS = ("?",)
"""Stands in for the joint names of a ros2 robot without ``joints`` (the model's)."""


def _robot_input(r: _Table, name: str, prefix: str, source, i: int
                 ) -> Ros2Settings | None:
    """Robot ``i``'s ``input`` table and ``joints`` list -> ROS 2 settings (None:
    native). Without ``joints`` the settings' joints stay empty (the model's)."""
    joints = r.strings("joints") or None
    raw_input = r.get("input", (dict,), None)
    if joints is not None and (raw_input or {}).get("format") != "ros2-jointstate":
        raise ConfigError(source, f"robots[{i}].joints",
                          'applies to input.format = "ros2-jointstate" only')
    try:
        ros2 = parse_input(raw_input, joints or _PENDING_JOINTS, name, prefix,
                           where=f"robots[{i}].input")
    except Ros2ConfigError as exc:
        key, _, reason = str(exc).partition(": ")
        raise ConfigError(source, key, reason) from None
    if ros2 is not None and joints is None:
        ros2 = dataclasses.replace(ros2, joints=())
    return ros2


def with_model_joints(robot: RobotConfig, model_joints: Sequence[str] | None
                      ) -> RobotConfig:
    """``robot`` with its ROS 2 joint names taken from the model (``joint_names``,
    stored by ``pwmp fit``) when its TOML gives none.

    Raises
    ------
    ConfigError
        A ros2 robot with neither ``joints`` nor model joint names.
    """
    if robot.ros2 is None or robot.ros2.joints:
        return robot
    if not model_joints:
        raise ConfigError(robot.model, f"robots.{robot.name}.joints",
                          "the model stores no joint names: add joints = [\"…\", …] "
                          "to the robot (axis order), or fit with --joints")
    return dataclasses.replace(robot, ros2=dataclasses.replace(
        robot.ros2, joints=tuple(model_joints)))


def parse_config(data: dict, source: str | Path = "<config>",
                 base_dir: Path | None = None, *,
                 check_files: bool = True) -> AgentConfig:
    """Validate a parsed TOML document into an :class:`AgentConfig`.

    Relative paths are resolved against ``base_dir`` (the config file's folder).
    ``check_files=False`` skips the existence check of model and TLS files.

    Raises
    ------
    ConfigError
        Naming the first offending key.
    """
    base = Path(base_dir) if base_dir is not None else Path.cwd()
    top = _Table(data, source, "")

    agent = _Table(top.get("agent", (dict,), {}), source, "agent")
    prefix = _check_prefix(source, "agent.prefix", agent.get("prefix", (str,), "robots"))
    fmt = agent.get("format", (str,), "msgpack")
    if fmt not in FORMATS:
        raise ConfigError(source, "agent.format",
                          f"{fmt!r} is not one of {sorted(FORMATS)}")
    queue_size = agent.integer("queue_size", 8192, lo=1)
    coalesce = agent.integer("coalesce", 8192, lo=1)
    subscribe = agent.get("subscribe", (str,), "auto")
    if subscribe not in SUBSCRIBE:
        raise ConfigError(source, "agent.subscribe",
                          f"{subscribe!r} is not one of {list(SUBSCRIBE)}")
    state_file = agent.path("state_file", base, must_exist=False)
    output_queue_size = agent.integer("output_queue_size", 4096, lo=2)
    agent.finish()

    z = _Table(top.get("zenoh", (dict,), {}), source, "zenoh")
    mode = z.get("mode", (str,), "client")
    if mode not in MODES:
        raise ConfigError(source, "zenoh.mode", f"{mode!r} is not one of {list(MODES)}")
    connect = _check_endpoints(source, "zenoh.connect", z.strings("connect"))
    listen = _check_endpoints(source, "zenoh.listen", z.strings("listen"))
    zfile = z.path("config_file", base, must_exist=check_files)
    multicast = z.get("multicast_scouting", (bool,), False)
    tls = None
    if "tls" in z.data:
        t = _Table(z.get("tls", (dict,), {}), source, "zenoh.tls")
        files = {n: t.path(n, base, must_exist=check_files) for n in TLS_FILES}
        tls = TlsSettings(**files, enable_mtls=t.get("enable_mtls", (bool,), False))
        t.finish()
        if tls.enable_mtls and not (tls.connect_certificate or tls.listen_certificate):
            raise ConfigError(source, "zenoh.tls.enable_mtls",
                              "needs connect_certificate/listen_certificate and keys")
    auth = None
    if "auth" in z.data:
        a = _Table(z.get("auth", (dict,), {}), source, "zenoh.auth")
        if "password" in a.data:
            raise ConfigError(source, "zenoh.auth.password", "no secret in the "
                              "configuration file: use password_file or password_env")
        auth = AuthSettings(user=a.get("user", (str,), None, required=True),
                            password_file=a.path("password_file", base,
                                                 must_exist=check_files),
                            password_env=a.get("password_env", (str,),
                                               "PWMP_ZENOH_PASSWORD"))
        a.finish()
    z.finish()
    zenoh = ZenohSettings(mode=mode, connect=connect, listen=listen, config_file=zfile,
                          tls=tls, multicast_scouting=multicast, auth=auth)

    d = _Table(top.get("detector", (dict,), {}), source, "detector")
    for key in _CALIBRATED:
        if key in d.data:
            raise d._err(key, "is not an agent setting: the metric window and η "
                         "(FA, r of eq. 2) are the model's calibration, chosen when "
                         "fitting (pwmp fit)")
    latching = d.get("latching", (bool,), False)
    timing = {k: d.number(k, getattr(_ALARMS, k), lo=0.0) for k in _ALARM_TIMING}
    try:
        alarms = AlarmParams(latching=latching, **timing)
    except PwmpError as exc:
        raise ConfigError(source, "detector", str(exc)) from None
    detector = DetectorSettings(
        publish_period=d.number("publish_period", 0.1, lo=0.0, lo_open=True),
        full_rate_residuals=d.get("full_rate_residuals", (bool,), False),
        alarms=alarms,
    )
    d.finish()

    j = _Table(top.get("join", (dict,), {}), source, "join")
    join = JoinParams(
        tolerance=j.number("tolerance", 0.5e-3, lo=0.0),
        max_wait=j.number("max_wait", 0.1, lo=0.0, lo_open=True),
        max_pending=j.integer("max_pending", 4096, lo=1),
        max_gap=j.number("max_gap", 0.1, lo=0.0, lo_open=True),
        use_seq=j.get("use_seq", (bool,), True),
        epoch_back=j.number("epoch_back", 1.0, lo=0.0, lo_open=True),
    )
    j.finish()

    lim = _Table(top.get("limits", (dict,), {}), source, "limits")
    limits = Limits(max_payload_bytes=lim.integer("max_payload_bytes", 1 << 20, lo=64),
                    max_batch=lim.integer("max_batch", 10_000, lo=1),
                    max_axes=lim.integer("max_axes", 64, lo=1))
    lim.finish()
    metrics = parse_metrics(top.get("metrics", (dict,), {}), source)
    bridges = _bridges(top, source, base)

    raw_robots = top.get("robots", (list,), None, required=True)
    if not raw_robots:
        raise ConfigError(source, "robots", "needs at least one [[robots]] entry")
    robots, seen = [], set()
    for i, item in enumerate(raw_robots):
        r = _Table(item, source, f"robots[{i}]")
        name = r.get("name", (str,), None, required=True)
        if not _CHUNK.match(name):
            raise ConfigError(source, f"robots[{i}].name",
                              f"{name!r} must be one key chunk: no '/', wildcards or "
                              "spaces")
        rprefix = _check_prefix(source, f"robots[{i}].prefix",
                                r.get("prefix", (str,), prefix))
        model = r.path("model", base, must_exist=check_files, required=True)
        ros2 = _robot_input(r, name, rprefix, source, i)
        r.finish()
        if (rprefix, name) in seen:
            raise ConfigError(source, f"robots[{i}].name",
                              f"robot {name!r} appears twice under prefix {rprefix!r}")
        seen.add((rprefix, name))
        robots.append(RobotConfig(name=name, model=model, prefix=rprefix, ros2=ros2))
    if bridges is not None and len({r.prefix for r in robots}) > 1:
        raise ConfigError(source, "opcua" if bridges.opcua else "mqtt",
                          "the agent's bridges follow one key prefix: give its robots "
                          "one, or run pwmp opcua/mqtt per prefix")
    top.finish()
    return AgentConfig(robots=tuple(robots), zenoh=zenoh, detector=detector, join=join,
                       limits=limits, format=fmt, queue_size=queue_size, prefix=prefix,
                       coalesce=coalesce, subscribe=subscribe,
                       state_file=state_file,
                       output_queue_size=output_queue_size, metrics=metrics,
                       bridges=bridges)


def _bridges(top: _Table, source, base: Path) -> AgentBridges | None:
    """The agent's ``[opcua]``/``[mqtt]``/``[bridge]`` tables, validated by the
    bridges' parser (imported here: it imports this module); None without them."""
    from pwmp.agent.bridges.config import BRIDGE_TABLES, parse_agent_bridges

    tables = {k: top.get(k, (dict,), {}) for k in BRIDGE_TABLES if k in top.data}
    return parse_agent_bridges(tables, source, base) if tables else None


def parse_metrics(data: dict, source, name: str = "metrics") -> MetricsSettings:
    """``[metrics] port, address`` (the agent's and the bridges' files alike; ``name``
    the table's, e.g. ``bridge.metrics``)."""
    t = _Table(data, source, name)
    port = t.get("port", (int,), None)
    if port is not None and not 0 <= port < 65536:
        raise ConfigError(source, f"{name}.port", f"must be 0..65535, got {port}")
    out = MetricsSettings(port=port, address=t.get("address", (str,), "127.0.0.1"))
    t.finish()
    return out


def load_config(path: str | Path, *, check_files: bool = True) -> AgentConfig:
    """Read and validate a TOML agent configuration file."""
    path = Path(path)
    try:
        with path.open("rb") as f:
            data = tomllib.load(f)
    except FileNotFoundError:
        raise ConfigError(path, "file", "not found") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(path, "file", f"not valid TOML: {exc}") from None
    return parse_config(data, path, path.resolve().parent, check_files=check_files)


def apply_overrides(cfg: AgentConfig, *, mode: str | None = None,
                    connect: list[str] | None = None, listen: list[str] | None = None,
                    json: bool = False, prefix: str | None = None,
                    publish_period: float | None = None) -> AgentConfig:
    """Return ``cfg`` with the given command-line values replacing the file's."""
    src = "<command line>"
    z = cfg.zenoh
    if mode is not None:
        if mode not in MODES:
            raise ConfigError(src, "zenoh.mode", f"{mode!r} is not one of {list(MODES)}")
        z = dataclasses.replace(z, mode=mode)
    if connect is not None:
        z = dataclasses.replace(z, connect=_check_endpoints(src, "zenoh.connect",
                                                            tuple(connect)))
    if listen is not None:
        z = dataclasses.replace(z, listen=_check_endpoints(src, "zenoh.listen",
                                                           tuple(listen)))
    d = cfg.detector
    if publish_period is not None:
        d = dataclasses.replace(d, publish_period=publish_period)
    robots = cfg.robots
    new_prefix = cfg.prefix
    if prefix is not None:
        new_prefix = _check_prefix(src, "agent.prefix", prefix)
        robots = tuple(_moved(r, new_prefix) if r.prefix == cfg.prefix else r
                       for r in robots)
    return dataclasses.replace(cfg, zenoh=z, detector=d, robots=robots,
                               prefix=new_prefix,
                               format="json" if json else cfg.format)


def _moved(robot: RobotConfig, prefix: str) -> RobotConfig:
    """``robot`` under ``prefix``; a bridge namespace left at its default
    (``<prefix>/<robot>``, :func:`pwmp.agent.ros2.parse_input`) moves with it."""
    ros2 = robot.ros2
    if ros2 is not None and ros2.layout == "bridge" and \
            ros2.namespace == f"{robot.prefix}/{robot.name}":
        ros2 = dataclasses.replace(ros2, namespace=f"{prefix}/{robot.name}")
    return dataclasses.replace(robot, prefix=prefix, ros2=ros2)


def single_robot_config(model: str | Path, robot: str, *,
                        prefix: str = "robots", input: dict | None = None,
                        joints: Sequence[str] | None = None) -> AgentConfig:
    """The configuration of ``pwmp agent --model M --robot R``: one robot, defaults
    everywhere else (zenoh client mode, no endpoint until overridden); ``input`` and
    ``joints`` as the robot's ``[robots.input]`` table and ``joints`` list."""
    entry: dict[str, Any] = {"name": robot, "model": str(model)}
    if input:
        entry["input"] = dict(input)
    if joints:
        entry["joints"] = list(joints)
    return parse_config({"agent": {"prefix": prefix}, "robots": [entry]},
                        "<command line>")
