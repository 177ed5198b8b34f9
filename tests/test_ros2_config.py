"""A ROS 2 robot in the agent's configuration: ``[robots.input]`` and ``joints`` in
the TOML, the CLI flags of the single-robot form, the model's joint names when the
TOML gives none (the worker builds the robot's input from them)."""

import argparse
import dataclasses
import logging

import pytest

pytest.importorskip("rosbags")

from pwmp.agent.config import ConfigError, parse_config  # noqa: E402
from pwmp.agent.ros2 import Ros2Input  # noqa: E402
from pwmp.agent.worker import AgentWorker  # noqa: E402
from pwmp.cli._agent_args import add_arguments, config_from_args  # noqa: E402
from pwmp.models.core.modelfile import load_model  # noqa: E402
from pwmp.models.core.pipeline import RobotPipeline  # noqa: E402


def cfg_of(**robot):
    return parse_config({"robots": [{"name": "r1", "model": "m.pwmp", **robot}]},
                        check_files=False)


def test_ros2_robot_in_the_toml():
    cfg = cfg_of(joints=["a", "b"], input={"format": "ros2-jointstate",
                                           "layout": "rmw_zenoh", "domain": 3})
    ros2 = cfg.robots[0].ros2
    assert ros2.joints == ("a", "b") and ros2.layout == "rmw_zenoh"
    assert ros2.input_key == "3/r1/joint_states/*/*"
    assert cfg_of().robots[0].ros2 is None
    assert cfg_of(input={"format": "native"}).robots[0].ros2 is None
    # no joints: left to the model (empty here)
    assert cfg_of(input={"format": "ros2-jointstate"}).robots[0].ros2.joints == ()


@pytest.mark.parametrize("robot, key", [
    ({"joints": ["a"]}, "robots[0].joints"),
    ({"input": {"format": "ros2-jointstate", "layout": "dds"}},
     "robots[0].input.layout"),
    ({"input": {"format": "ros2"}}, "robots[0].input.format"),
    ({"input": {"format": "ros2-jointstate", "topic": "a/*"}}, "robots[0].input.topic"),
    ({"joints": ["a", "a"], "input": {"format": "ros2-jointstate"}}, "robots[0].input"),
    ({"input": "ros2"}, "robots[0].input"),
])
def test_bad_ros2_tables_name_the_key(robot, key):
    with pytest.raises(ConfigError) as err:
        cfg_of(**robot)
    assert err.value.key == key, str(err.value)
    assert "\n" not in str(err.value)


def test_joint_names_from_the_model(model_file, caplog):
    model = load_model(model_file)
    cfg = parse_config({"robots": [{"name": "r1", "model": str(model_file),
                                    "input": {"format": "ros2-jointstate"}}]})
    assert model.joint_names is None
    with pytest.raises(ConfigError, match=r"joints = \[") as err:
        AgentWorker(cfg, [RobotPipeline(model)])
    assert err.value.key == "robots.r1.joints"
    names = tuple(f"j{i}" for i in range(model.n_axes))
    named = dataclasses.replace(model, metadata={**model.metadata,
                                                 "joint_names": list(names)})
    worker = AgentWorker(cfg, [RobotPipeline(named)])
    slot = worker.robots[0]
    assert isinstance(slot.input, Ros2Input)
    assert slot.cfg.ros2.joints == names and slot.diagnostics is not None
    # the TOML's joints win over the model's (a rename), and the agent says so
    cfg = parse_config({"robots": [{"name": "r1", "model": str(model_file),
                                    "joints": [n.upper() for n in names],
                                    "input": {"format": "ros2-jointstate"}}]})
    with caplog.at_level(logging.WARNING, logger="pwmp.agent"):
        assert AgentWorker(cfg, [RobotPipeline(named)]).robots[0].cfg.ros2.joints == \
            tuple(n.upper() for n in names)
    (line,) = [r.getMessage() for r in caplog.records if "in place of" in r.getMessage()]
    assert line.startswith("r1: the configuration's joints [J0, ") and "[j0, " in line
    caplog.clear()
    same = parse_config({"robots": [{"name": "r1", "model": str(model_file),
                                     "joints": list(names),
                                     "input": {"format": "ros2-jointstate"}}]})
    with caplog.at_level(logging.WARNING, logger="pwmp.agent"):
        AgentWorker(same, [RobotPipeline(named)])
    assert not [r for r in caplog.records if "in place of" in r.getMessage()]


def test_cli_flags_of_the_single_robot(tmp_path):
    parser = argparse.ArgumentParser()
    add_arguments(parser)
    model = tmp_path / "m.pwmp"
    model.write_bytes(b"")
    cfg = config_from_args(parser.parse_args([
        "--model", str(model), "--robot", "r2", "--prefix", "cell",
        "--input-format", "ros2-jointstate", "--ros2-layout", "bridge",
        "--joints", "a,b,c"]))
    ros2 = cfg.robots[0].ros2
    assert ros2.joints == ("a", "b", "c") and ros2.input_key == "cell/r2/joint_states"
    assert ros2.diagnostics_key == "cell/r2/diagnostics"
    assert config_from_args(parser.parse_args(
        ["--model", str(model), "--robot", "r2"])).robots[0].ros2 is None
    with pytest.raises(ConfigError, match="--input-format ros2-jointstate"):
        config_from_args(parser.parse_args(["--model", str(model), "--robot", "r2",
                                            "--joints", "a,b"]))
    with pytest.raises(ConfigError, match=r"\[robots.input\]"):
        config_from_args(parser.parse_args(["-c", str(model), "--input-format",
                                            "ros2-jointstate"]))
    with pytest.raises(SystemExit):
        parser.parse_args(["--model", "m", "--robot", "r", "--joints", "a,,b"])
    with pytest.raises(SystemExit):
        parser.parse_args(["--model", "m", "--robot", "r", "--ros2-layout", "dds"])


def test_ros2_robots_never_share_the_prefix_subscriber():
    from pwmp.agent.runtime import shared_prefixes

    ros2 = {"joints": ["a"], "input": {"format": "ros2-jointstate"}}
    many = parse_config({"robots": [{"name": f"r{i}", "model": "m", **ros2}
                                    for i in range(12)]}, check_files=False)
    assert shared_prefixes(many) == set()      # auto: 8 or more *native* robots
    mixed = parse_config({"agent": {"subscribe": "prefix"},
                          "robots": [{"name": "a", "model": "m", **ros2},
                                     {"name": "b", "model": "m"}]}, check_files=False)
    assert shared_prefixes(mixed) == {"robots"}


def test_prefix_override_moves_a_default_bridge_namespace():
    from pwmp.agent.config import apply_overrides

    cfg = parse_config({"robots": [
        {"name": "a", "model": "m", "joints": ["x"],
         "input": {"format": "ros2-jointstate"}},
        {"name": "b", "model": "m", "joints": ["x"],
         "input": {"format": "ros2-jointstate", "namespace": "ros/b"}}]},
        check_files=False)
    a, b = apply_overrides(cfg, prefix="cell2").robots
    assert a.ros2.input_key == "cell2/a/joint_states" and a.prefix == "cell2"
    assert b.ros2.input_key == "ros/b/joint_states"     # given: kept
