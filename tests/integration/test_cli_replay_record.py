"""``pwmp agent --model``, ``pwmp record`` and ``pwmp replay`` as processes, then the
recorded MCAP replayed again: every hop keeps the offline alarm rows.

Processes are stopped with SIGINT (as zenoh-python's ``tests/examples_check.py`` does)
and every wait is bounded.
"""

import os
import queue
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
import zenoh
from mcap.reader import make_reader

from pwmp.agent.config import parse_config
from pwmp.agent.observe import BusWatcher, intervals_from_messages
from pwmp.models.core.pipeline import detect_recording
from pwmp.agent.replay import Replayer, recording_dt, source_passes
from pwmp.agent.runtime import AgentRuntime

sys.path.insert(0, str(Path(__file__).parent))
from conftest import STARTUP, WAIT, Proc, client_config

pytestmark = pytest.mark.network

def status(session, robot="r1"):
    from pwmp.agent import wire

    (reply,) = list(session.get(f"robots/{robot}/agent/status", timeout=WAIT))
    return wire.decode_output(bytes(reply.ok.payload), str(reply.ok.encoding))


def processed_at_least(session, n):
    deadline = time.monotonic() + WAIT
    s = status(session)
    while s["samples"]["processed"] < n and time.monotonic() < deadline:
        s = status(session)
    return s


def wait_alive(session, robot="r1"):
    kinds: queue.Queue = queue.Queue()
    sub = session.liveliness().declare_subscriber(
        f"robots/{robot}/agent/alive", lambda s: kinds.put(s.kind), history=True)
    try:
        return kinds.get(timeout=WAIT) == zenoh.SampleKind.PUT
    finally:
        sub.undeclare()


def test_agent_record_replay_processes_then_mcap_replay(router_endpoint, client,
                                                        model_file, faulty, tmp_path):
    from pwmp.models.core.modelfile import load_model
    from pwmp.models.core.recording import save_recording

    csv = tmp_path / "faulty.csv.gz"
    save_recording(faulty, csv)
    report, *_ = detect_recording(load_model(model_file), faulty)
    dt = recording_dt(faulty)
    want = [(a["axis"], a["start"], a["end"]) for a in report["alarms"]]
    assert want

    mcap = tmp_path / "run.mcap"
    agent = Proc("agent", "--model", str(model_file), "--robot", "r1",
                 "--connect", router_endpoint)
    recorder = None
    try:
        agent.expect("pwmp-agent: ready", STARTUP)
        assert wait_alive(client)
        recorder = Proc("record", str(mcap), "--robot", "r1", "--connect",
                        router_endpoint)
        recorder.expect("pwmp-record: ready", STARTUP)
        replay = subprocess.run(
            [sys.executable, "-m", "pwmp.cli", "replay", str(csv), "--robot", "r1",
             "--speed", "0", "--batch", "50", "--connect", router_endpoint],
            capture_output=True, text=True, timeout=60, check=False)
        assert replay.returncode == 0, replay.stderr
        assert f"replayed {faulty.n_samples} samples" in replay.stdout
        s = processed_at_least(client, faulty.n_samples)
        assert s["samples"]["processed"] == faulty.n_samples, s["samples"]
        # the recorder saw every output the agent published once the agent is done
        rc, err = recorder.interrupt()
        assert rc == 0, err
        rc, err = agent.interrupt()
        assert rc == 0, err
    finally:
        agent.kill()
        if recorder is not None:
            recorder.kill()

    with open(mcap, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        topics = {c.topic: c for c in summary.channels.values()}
        assert {"robots/r1/joint_states", "robots/r1/joint_torques",
                "robots/r1/alarms/axis1", "robots/r1/localisation"} <= set(topics)
        for c in topics.values():
            schema = summary.schemas[c.schema_id]
            assert schema.encoding == "jsonschema" and c.message_encoding == "msgpack"
        n_states = sum(1 for _ in reader.iter_messages(topics=["robots/r1/joint_states"]))
        assert n_states == -(-faulty.n_samples // 50)

    # the MCAP replayed into a fresh in-process agent gives the offline alarm rows
    cfg = parse_config({"agent": {"queue_size": 100_000},
                        "zenoh": {"mode": "client", "connect": [router_endpoint]},
                        "robots": [{"name": "r1", "model": str(model_file)}]})
    with zenoh.open(client_config(router_endpoint)) as agent_s:
        runtime = AgentRuntime(cfg).start(agent_s)
        try:
            with BusWatcher(client, "r1") as watch:
                passes, kind = source_passes(mcap)
                assert kind == "mcap"
                stats = Replayer(client, None, speed=0.0, wait_subscribers=WAIT).run(passes)
                assert stats.samples == faulty.n_samples
                assert processed_at_least(client, faulty.n_samples)[
                    "samples"]["processed"] == faulty.n_samples

                def got(w):
                    return [(a["axis"], a["start"], a["end"]) for a in
                            intervals_from_messages(w.messages, faulty.n_samples, dt)]
                watch.wait_for(lambda w: got(w) == want, WAIT)
                assert got(watch) == want
        finally:
            runtime.stop()


def test_agent_cli_needs_config_or_model_and_robot():
    p = subprocess.run([sys.executable, "-m", "pwmp.cli", "agent", "--robot", "r1"],
                       capture_output=True, text=True, timeout=STARTUP, check=False)
    assert p.returncode == 2 and "--model MODEL and --robot NAME" in p.stderr


def test_single_robot_arguments_build_the_config(tmp_path):
    import argparse

    from pwmp.agent.config import ConfigError
    from pwmp.cli._agent_args import add_arguments, config_from_args

    parser = argparse.ArgumentParser()
    add_arguments(parser)
    (tmp_path / "m.pwmp").write_bytes(b"x")
    cfg = config_from_args(parser.parse_args(
        ["--model", str(tmp_path / "m.pwmp"), "--robot", "cell7", "--connect",
         "tcp/127.0.0.1:7447", "--mode", "peer", "--listen", "tcp/127.0.0.1:7448"]))
    (robot,) = cfg.robots
    assert robot.name == "cell7" and robot.prefix == "robots"
    assert cfg.zenoh.mode == "peer" and cfg.zenoh.connect == ("tcp/127.0.0.1:7447",)
    assert cfg.zenoh.listen == ("tcp/127.0.0.1:7448",)
    with pytest.raises(ConfigError, match="exclusive"):
        config_from_args(parser.parse_args(["--config", "a.toml", "--robot", "r1"]))
    with pytest.raises(ConfigError, match="file not found"):
        config_from_args(parser.parse_args(["--model", str(tmp_path / "no.pwmp"),
                                            "--robot", "r1"]))
