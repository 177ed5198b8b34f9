"""Agent TOML configuration: defaults, validation naming the key, CLI overrides."""

import argparse
import json
from pathlib import Path

import pytest

from pwmp.agent.config import ConfigError, apply_overrides, load_config, parse_config
from pwmp.cli._agent_args import add_arguments, config_from_args
from pwmp.models.core.errors import PwmpError

FULL = """
[agent]
prefix = "plant/cell1"
format = "json"
queue_size = 100

[zenoh]
mode = "peer"
connect = ["tcp/127.0.0.1:7447"]
listen = ["tcp/127.0.0.1:7448"]

[zenoh.tls]
root_ca_certificate = "ca.pem"
connect_certificate = "client.pem"
connect_private_key = "client.key"
enable_mtls = true

[detector]
publish_period = 0.5

[join]
tolerance = 0.001
max_wait = 0.2
max_pending = 16
max_gap = 0.05
use_seq = false

[limits]
max_payload_bytes = 4096
max_batch = 100

[[robots]]
name = "r1"
model = "r1.pwmp"

[[robots]]
name = "r2"
model = "models/r2.pwmp"
prefix = "other"
"""


@pytest.fixture
def cfg_dir(tmp_path: Path) -> Path:
    for name in ("ca.pem", "client.pem", "client.key", "r1.pwmp", "models/r2.pwmp"):
        (tmp_path / name).parent.mkdir(parents=True, exist_ok=True)
        (tmp_path / name).write_bytes(b"x")
    (tmp_path / "agent.toml").write_text(FULL)
    return tmp_path


def test_full_file(cfg_dir):
    cfg = load_config(cfg_dir / "agent.toml")
    assert cfg.format == "json" and cfg.queue_size == 100
    assert [r.name for r in cfg.robots] == ["r1", "r2"]
    assert cfg.robots[0].prefix == "plant/cell1" and cfg.robots[1].prefix == "other"
    assert cfg.robots[0].model == cfg_dir / "r1.pwmp"           # relative to the file
    assert cfg.robots[0].key("joint_states") == "plant/cell1/r1/joint_states"
    assert cfg.zenoh.mode == "peer" and cfg.zenoh.listen == ("tcp/127.0.0.1:7448",)
    assert cfg.zenoh.tls.root_ca_certificate == cfg_dir / "ca.pem"
    assert cfg.detector.publish_period == 0.5
    assert cfg.join.tolerance == 0.001 and cfg.join.use_seq is False
    assert cfg.limits.max_payload_bytes == 4096


def test_zenoh_json5_items(cfg_dir):
    items = dict(load_config(cfg_dir / "agent.toml").zenoh.json5_items())
    assert json.loads(items["mode"]) == "peer"
    assert json.loads(items["scouting/multicast/enabled"]) is False
    assert json.loads(items["connect/endpoints"]) == ["tcp/127.0.0.1:7447"]
    assert json.loads(items["transport/link/tls/root_ca_certificate"]) == str(
        cfg_dir / "ca.pem")
    assert items["transport/link/tls/enable_mtls"] == "true"
    assert "transport/link/tls/listen_certificate" not in items


def test_minimal_config_uses_defaults():
    cfg = parse_config({"robots": [{"name": "r1", "model": "m.pwmp"}]},
                       check_files=False)
    assert cfg.prefix == "robots" and cfg.format == "msgpack"
    assert cfg.zenoh.mode == "client" and cfg.zenoh.connect == ()
    assert cfg.zenoh.tls is None
    assert cfg.detector.publish_period == 0.1 and cfg.join.max_wait == 0.1


def base(**over):
    data = {"robots": [{"name": "r1", "model": "m.pwmp"}]}
    data.update(over)
    return data


@pytest.mark.parametrize(("data", "key", "words"), [
    ({}, "robots", "required"),
    ({"robots": []}, "robots", "at least one"),
    ({"robots": [{"model": "m"}]}, "robots[0].name", "required"),
    ({"robots": [{"name": "r1"}]}, "robots[0].model", "required"),
    ({"robots": [{"name": "a/b", "model": "m"}]}, "robots[0].name", "one key chunk"),
    ({"robots": [{"name": "r*", "model": "m"}]}, "robots[0].name", "one key chunk"),
    ({"robots": [{"name": "r1", "model": "m"}, {"name": "r1", "model": "m"}]},
     "robots[1].name", "twice"),
    ({"robots": [{"name": "r1", "model": "m", "colour": "red"}]}, "robots[0].colour",
     "unknown key"),
    (base(robot=[]), "robot", "unknown key"),
    (base(agent={"format": "xml"}), "agent.format", "not one of"),
    (base(agent={"prefix": "a//b"}), "agent.prefix", "not a key prefix"),
    (base(agent={"prefix": "a/**"}), "agent.prefix", "not a key prefix"),
    (base(agent={"queue_size": 0}), "agent.queue_size", ">= 1"),
    (base(agent={"queue_size": "big"}), "agent.queue_size", "an integer"),
    (base(zenoh={"mode": "broker"}), "zenoh.mode", "not one of"),
    (base(zenoh={"connect": ["127.0.0.1:7447"]}), "zenoh.connect", "not an endpoint"),
    (base(zenoh={"listen": [7447]}), "zenoh.listen", "list of strings"),
    (base(zenoh={"tls": {"enable_mtls": True}}), "zenoh.tls.enable_mtls", "needs"),
    (base(zenoh={"tls": {"cert": "x"}}), "zenoh.tls.cert", "unknown key"),
    # earlier versions parsed these and nothing read them: η and its window are the
    # model's calibration
    (base(detector={"window": 200}), "detector.window", "the model's calibration"),
    (base(detector={"fa": 1e-4}), "detector.fa", "the model's calibration"),
    (base(detector={"r": 3}), "detector.r", "the model's calibration"),
    (base(detector={"publish_period": 0}), "detector.publish_period", "> 0"),
    (base(join={"tolerance": -1}), "join.tolerance", ">= 0"),
    (base(join={"max_wait": 0}), "join.max_wait", "> 0"),
    (base(join={"use_seq": 1}), "join.use_seq", "a boolean"),
    (base(limits={"max_payload_bytes": 10}), "limits.max_payload_bytes", ">= 64"),
    (base(detector=3), "detector", "must be a table"),
])
def test_invalid_values_name_the_key(data, key, words):
    with pytest.raises(ConfigError) as info:
        parse_config(data, "agent.toml", check_files=False)
    err = info.value
    assert isinstance(err, PwmpError)
    assert err.key == key, str(err)
    assert words in str(err)
    assert str(err).startswith(f"agent.toml: [{key}]")


def test_missing_files_are_reported(tmp_path):
    (tmp_path / "a.toml").write_text('[[robots]]\nname = "r1"\nmodel = "nope.pwmp"\n')
    with pytest.raises(ConfigError, match=r"robots\[0\].model\] file not found"):
        load_config(tmp_path / "a.toml")
    assert load_config(tmp_path / "a.toml", check_files=False).robots[0].name == "r1"
    with pytest.raises(ConfigError, match="not found"):
        load_config(tmp_path / "absent.toml")


def test_bad_toml_syntax(tmp_path):
    (tmp_path / "a.toml").write_text("[agent\n")
    with pytest.raises(ConfigError, match="not valid TOML"):
        load_config(tmp_path / "a.toml")


def test_overrides_replace_file_values(cfg_dir):
    cfg = load_config(cfg_dir / "agent.toml")
    out = apply_overrides(cfg, mode="client", connect=["tcp/127.0.0.1:9000"],
                          prefix="p2", publish_period=1.0)
    assert out.zenoh.mode == "client" and out.zenoh.connect == ("tcp/127.0.0.1:9000",)
    assert out.zenoh.listen == cfg.zenoh.listen                  # untouched
    assert out.detector.publish_period == 1.0
    # robots on the default prefix follow it; one with its own prefix keeps it
    assert [r.prefix for r in out.robots] == ["p2", "other"]
    assert apply_overrides(parse_config(base(), check_files=False),
                           json=True).format == "json"
    with pytest.raises(ConfigError, match="not an endpoint"):
        apply_overrides(cfg, connect=["localhost"])


def test_cli_arguments(cfg_dir):
    parser = argparse.ArgumentParser()
    add_arguments(parser)
    args = parser.parse_args(["-c", str(cfg_dir / "agent.toml"), "-m", "router",
                              "-l", "tcp/127.0.0.1:1", "-l", "tcp/127.0.0.1:2",
                              "--json", "--publish-period", "0.25"])
    cfg = config_from_args(args)
    assert cfg.zenoh.mode == "router"
    assert cfg.zenoh.listen == ("tcp/127.0.0.1:1", "tcp/127.0.0.1:2")
    assert cfg.format == "json" and cfg.detector.publish_period == 0.25
    with pytest.raises(SystemExit):
        parser.parse_args(["-c", "x", "--publish-period", "0"])
    with pytest.raises(SystemExit):     # gone: nothing read it
        parser.parse_args(["-c", "x", "--window", "7"])


def test_cli_zenoh_config_replaces_the_files(cfg_dir, tmp_path):
    parser = argparse.ArgumentParser()
    add_arguments(parser)
    z = tmp_path / "zenoh.json5"
    z.write_text("{}")
    cfg = config_from_args(parser.parse_args(["-c", str(cfg_dir / "agent.toml"),
                                              "--zenoh-config", str(z)]))
    assert cfg.zenoh.config_file == z
    with pytest.raises(ConfigError, match="no such file"):
        config_from_args(parser.parse_args(["-c", str(cfg_dir / "agent.toml"),
                                            "--zenoh-config", str(tmp_path / "no")]))
