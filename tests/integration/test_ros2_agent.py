"""``AgentRuntime`` with a ROS 2 robot (``[robots.input] format = "ros2-jointstate"``)
over a real zenoh router on 127.0.0.1: CDR JointState in, joints shuffled, under both
key layouts; the same alarms as the native replay of the same recording; the
DiagnosticArray out decodes with the levels of the alarm states; bad JointState are
counted by reason. Every wait is bounded."""

from __future__ import annotations

import queue
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import zenoh

pytest.importorskip("rosbags")

sys.path.insert(0, str(Path(__file__).parent))     # --import-mode=importlib
from conftest import WAIT, client_config, wait_matching  # noqa: E402

from pwmp.agent import wire  # noqa: E402
from pwmp.agent.config import parse_config  # noqa: E402
from pwmp.agent.observe import BusWatcher, intervals_from_messages  # noqa: E402
from pwmp.agent.replay import Replayer, recording_dt, recording_messages  # noqa: E402
from pwmp.agent.ros2 import CDR  # noqa: E402
from pwmp.agent.runtime import AgentRuntime  # noqa: E402
from pwmp.agent.worker import state_body  # noqa: E402
from pwmp.models.io import ros2msg  # noqa: E402

pytestmark = pytest.mark.network


@pytest.fixture(scope="module")
def rec(faulty):
    """The first trajectory of the faulty recording (one segment: a JointState
    stream carries no segment number), axis 1 biased from 10 s on."""
    return faulty.select(faulty.trajectory == faulty.trajectory[0])


def agent_cfg(endpoint, model, **robot):
    return parse_config({
        "agent": {"queue_size": 100_000},
        "zenoh": {"mode": "client", "connect": [endpoint]},
        "detector": {"publish_period": 0.02},
        "robots": [{"name": "r1", "model": str(model), **robot}],
    })


def status(session) -> dict:
    (reply,) = list(session.get("robots/r1/agent/status", timeout=WAIT))
    return wire.decode_output(bytes(reply.ok.payload), str(reply.ok.encoding))


def wait_status(session, done) -> dict:
    """Status replies until ``done(samples)`` (bounded: WAIT seconds)."""
    deadline = time.monotonic() + WAIT
    s = status(session)["samples"]
    while not done(s) and time.monotonic() < deadline:
        s = status(session)["samples"]
    return s


def alarm_key(intervals):
    return [(a["axis"], a["start"], a["end"], a["localised_axis"]) for a in intervals]


@pytest.fixture(scope="module")
def native_alarms(router_endpoint, model_file, rec):
    """The native path: the same recording replayed on ``joint_samples``."""
    dt = recording_dt(rec)
    with zenoh.open(client_config(router_endpoint)) as agent_s, \
            zenoh.open(client_config(router_endpoint)) as client:
        runtime = AgentRuntime(agent_cfg(router_endpoint, model_file)).start(agent_s)
        try:
            with BusWatcher(client, "r1") as watch:
                for key, pub in runtime.publishers("r1").items():
                    assert wait_matching(pub), key
                Replayer(client, "r1", speed=0.0, wait_subscribers=WAIT).run(
                    [recording_messages(rec, batch=1, combined=True)])
                s = wait_status(client, lambda s: s["processed"] >= rec.n_samples)
                assert s["processed"] == rec.n_samples
                # the alarms raised up to the last sample have gone out before the
                # status reply (one worker, one publisher queue); drain them
                assert watch.wait_for(lambda w: w.of("alarm"), WAIT)
                watch.drain(0.2)
                return alarm_key(intervals_from_messages(watch.messages,
                                                         rec.n_samples, dt))
        finally:
            runtime.stop()


@pytest.mark.parametrize("layout", ["bridge", "rmw_zenoh"])
def test_ros2_agent_joint_states(router_endpoint, model_file, rec, native_alarms,
                                 layout):
    assert native_alarms and native_alarms[0][0] == 1, native_alarms
    n_axes = rec.q.shape[1]
    joints = [f"joint_{i + 1}" for i in range(n_axes)]
    cfg = agent_cfg(router_endpoint, model_file, joints=joints,
                    input={"format": "ros2-jointstate", "layout": layout})
    dt = recording_dt(rec)
    rng = np.random.default_rng(3)
    diags: queue.Queue = queue.Queue()
    with zenoh.open(client_config(router_endpoint)) as agent_s, \
            zenoh.open(client_config(router_endpoint)) as client:
        runtime = AgentRuntime(cfg).start(agent_s)
        try:
            settings = runtime.worker.robots[0].cfg.ros2
            sub = client.declare_subscriber(
                settings.diagnostics_key, lambda s: diags.put(
                    (str(s.encoding), bytes(s.payload))))
            with BusWatcher(client, "r1") as watch:
                for key, pub in runtime.publishers("r1").items():
                    assert wait_matching(pub), key
                pub = client.declare_publisher(
                    settings.joint_state_key(), encoding=zenoh.Encoding(CDR),
                    congestion_control=zenoh.CongestionControl.BLOCK,
                    reliability=zenoh.Reliability.RELIABLE)
                assert wait_matching(pub)
                qd = rec.qd
                for i in range(rec.n_samples):
                    perm = rng.permutation(n_axes)
                    pub.put(ros2msg.encode_joint_state(
                        int(round(i * dt * 1e9)), [joints[j] for j in perm],
                        rec.q[i, perm], () if qd is None else qd[i, perm],
                        rec.tau[i, perm]))
                # bad ones, after the stream: an unknown joint, and (rmw_zenoh) a
                # publisher of another type hash or (bridge) bytes that are no CDR
                t_bad = int(round(rec.n_samples * dt * 1e9))
                pub.put(ros2msg.encode_joint_state(
                    t_bad, joints[:-1] + ["elbow_x"], rec.q[-1], (), rec.tau[-1]))
                if layout == "rmw_zenoh":
                    key = settings.joint_state_key().rsplit("/", 1)[0] + \
                        "/RIHS01_" + "ab" * 32
                    client.put(key, ros2msg.encode_joint_state(
                        t_bad, joints, rec.q[-1], (), rec.tau[-1]))
                    second = "wrong_type_hash"
                else:
                    pub.put(b"\x00\x01 not a JointState")
                    second = "malformed"
                s = wait_status(client, lambda s: s["processed"] >= rec.n_samples
                                and sum(s["rejected"].values()) >= 2)
                assert s["in"]["sample"] == rec.n_samples + 2
                assert s["processed"] == rec.n_samples
                assert s["rejected"] == {"unknown_joint": 1, second: 1}, s["rejected"]
                assert s["queue_overflow"] == 0 and s["gaps"] == 0

                assert watch.wait_for(lambda w: alarm_key(intervals_from_messages(
                    w.messages, rec.n_samples, dt)) == native_alarms, WAIT), \
                    alarm_key(intervals_from_messages(watch.messages, rec.n_samples,
                                                      dt))
                # the DiagnosticArray after the last alarm output: every axis'
                # level is that of its current state
                expected = [ros2msg.LEVELS[state_body(st)["state"]]
                            for st in runtime.worker.robots[0].pipeline.states]
                seen: list[list[int]] = []
                deadline = time.monotonic() + WAIT
                while (not seen or seen[-1] != expected) and \
                        time.monotonic() < deadline:
                    try:
                        encoding, payload = diags.get(timeout=0.1)
                    except queue.Empty:
                        continue
                    assert encoding.startswith(CDR)
                    status_list = ros2msg.decode_diagnostic_array(payload)
                    seen.append([st["level"] for st in status_list[:n_axes]])
                assert seen and seen[-1] == expected, (seen[-3:], expected)
                assert any(levels[0] == ros2msg.ERROR for levels in seen)
            sub.undeclare()
        finally:
            runtime.stop()


def test_cli_ros2_robot_without_joint_names_fails_in_one_line(model_file):
    """``pwmp agent --input-format ros2-jointstate`` on a model that stores no joint
    names, without ``--joints``: exit 2 at start, one line naming what to add."""
    import subprocess

    from conftest import free_port

    p = subprocess.run([sys.executable, "-m", "pwmp.cli", "agent", "--model",
                        str(model_file), "--robot", "r1", "--mode", "peer",
                        "--listen", f"tcp/127.0.0.1:{free_port()}",
                        "--input-format", "ros2-jointstate"],
                       capture_output=True, text=True, timeout=60,
                       stdin=subprocess.DEVNULL)
    assert p.returncode == 2, p.stderr
    assert "Traceback" not in p.stderr
    last = p.stderr.strip().splitlines()[-1]
    assert last.startswith("pwmp agent: ") and "joints" in last, p.stderr


def test_reload_of_a_model_fitted_on_other_joints_is_refused(router_endpoint, model_file,
                                                            tmp_path):
    """The robot maps JointState names with the joints it started with: a model fitted
    on other joint names is refused (``incompatible``), the running one kept."""
    import shutil

    from pwmp.models.core.modelfile import load_model, save_model

    n_axes = load_model(model_file).n_axes
    path = tmp_path / "r1.pwmp"
    shutil.copy(model_file, path)
    cfg = agent_cfg(router_endpoint, path, joints=[f"joint_{i + 1}" for i in
                                                   range(n_axes)],
                    input={"format": "ros2-jointstate"})
    other = load_model(model_file)
    other.metadata["joint_names"] = [f"link_{i + 1}" for i in range(n_axes)]
    with zenoh.open(client_config(router_endpoint)) as agent_s, \
            zenoh.open(client_config(router_endpoint)) as client:
        runtime = AgentRuntime(cfg).start(agent_s)
        try:
            save_model(other, path)
            runtime.request_reload("r1")
            deadline = time.monotonic() + WAIT
            model = status(client)["model"]
            while not model["reload_rejected"]["incompatible"] \
                    and time.monotonic() < deadline:
                model = status(client)["model"]
            assert model["reload_rejected"]["incompatible"] == 1, model
            assert "link_1" in model["last_reload_error"] and model["reloads"] == 0
        finally:
            runtime.stop()
