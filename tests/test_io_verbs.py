"""The verbs on a rosbag2 recording with ``--topic``: ``pwmp fit``, ``evaluate``,
``detect`` read the same data as from the project's CSV and give the same results."""

from __future__ import annotations

import contextlib
import io
import json

import numpy as np
import pytest

pytest.importorskip("rosbags")

from rosbags.rosbag2 import StoragePlugin, Writer  # noqa: E402

from pwmp.cli import main  # noqa: E402
from pwmp.models.core.recording import save_recording  # noqa: E402
from pwmp.models.io import ros2msg  # noqa: E402
from pwmp.models.io.load import load_any  # noqa: E402
from pwmp.models.sim.simulate import simulate  # noqa: E402

FAST = ["--degree", "2", "--max-iter", "150", "--jobs", "1"]
NAMES = ("j1", "j2", "j3", "j4")
T0 = 1_765_000_000_000_000_000


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    """The same simulated recording as a CSV and as a rosbag2 (MCAP storage), its
    trajectories separated by 1 s pauses, joints in reverse order on the wire."""
    root = tmp_path_factory.mktemp("verbs")
    rec = simulate(3, 8.0, seed=5)
    save_recording(rec, root / "healthy.csv")
    with Writer(root / "bag", version=9, storage_plugin=StoragePlugin.MCAP) as w:
        conn = w.add_connection("/robot/joint_states", ros2msg.JOINT_STATE,
                                typestore=ros2msg.typestore())
        offset = 0
        for s in rec.segments():
            ns = T0 + offset + np.round(rec.t[s] * 1e9).astype(np.int64)
            for i, row in zip(ns, range(s.start, s.stop)):
                w.write(conn, int(i), ros2msg.encode_joint_state(
                    int(i), NAMES[::-1], rec.q[row, ::-1], (), rec.tau[row, ::-1]))
            offset = int(ns[-1] - T0) + 1_000_000_000
    return rec, root / "healthy.csv", root / "bag"


def run(argv):
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        rc = main(argv)
    assert rc == 0, err.getvalue()
    return out.getvalue()


def test_the_bag_reads_as_the_csv(data):
    rec, _, bag = data
    got = load_any(bag, topic="/robot/joint_states", joints=NAMES)
    np.testing.assert_array_equal(got.q, rec.q)
    np.testing.assert_array_equal(got.tau, rec.tau)
    assert got.trajectory.tolist() == rec.trajectory.tolist()   # pauses split them


def test_fit_evaluate_detect_on_a_bag(data, tmp_path):
    _, csv, bag = data
    topic = ["--topic", "/robot/joint_states", "--joints", ",".join(NAMES)]
    run(["fit", str(bag), *topic, "-o", str(tmp_path / "bag.pwmp"), *FAST])
    run(["fit", str(csv), "-o", str(tmp_path / "csv.pwmp"), *FAST])
    from pwmp.models.core.modelfile import load_model

    assert load_model(tmp_path / "bag.pwmp").joint_names == NAMES   # for the agent
    assert load_model(tmp_path / "csv.pwmp").joint_names is None    # numbered axes
    from_bag = json.loads(run(["evaluate", str(tmp_path / "bag.pwmp"), str(bag),
                               *topic, "--json"]))
    from_csv = json.loads(run(["evaluate", str(tmp_path / "csv.pwmp"), str(csv),
                               "--json"]))
    assert from_bag["axes"].keys() == from_csv["axes"].keys() == {"1", "2", "3", "4"}
    for axis, got in from_bag["axes"].items():
        want = from_csv["axes"][axis]
        got.pop("fit_seconds"), want.pop("fit_seconds")      # wall clock
        assert got.keys() == want.keys()
        np.testing.assert_allclose(_numbers(got), _numbers(want), rtol=1e-6,
                                   atol=1e-9, err_msg=f"axis {axis}")
    report = json.loads(run(["detect", str(tmp_path / "bag.pwmp"), str(bag), *topic,
                             "--json"]))
    assert report["rows"] == 6000


def _numbers(obj):
    if isinstance(obj, dict):
        return [x for k in sorted(obj) for x in _numbers(obj[k])]
    if isinstance(obj, (list, tuple)):
        return [x for v in obj for x in _numbers(v)]
    if isinstance(obj, bool) or obj is None:
        return [float(bool(obj))] if obj is not None else [np.nan]
    if isinstance(obj, (int, float)):
        return [obj]
    return []


def test_replay_of_a_bag_sends_what_the_csv_sends(data):
    from pwmp.agent.replay import source_passes

    _, csv, bag = data
    rec = load_any(bag, topic="/robot/joint_states", joints=NAMES)
    (from_bag,), kind = source_passes(bag, recording=rec)
    (from_csv,), _ = source_passes(csv)
    assert kind == "csv"
    a, b = list(from_bag), list(from_csv)
    assert len(a) == len(b) == 12000                  # states and torques
    assert [m.payload for m in a] == [m.payload for m in b]


@pytest.mark.parametrize("verb", ["fit", "evaluate", "detect", "plot", "replay",
                                  "import"])
def test_every_recording_verb_takes_the_input_options(verb, capsys):
    with pytest.raises(SystemExit) as done:
        main([verb, "--help"])
    assert done.value.code == 0
    out = capsys.readouterr().out
    for option in ("--topic", "--joints", "--map", "--resample"):
        assert option in out, (verb, option)


def test_record_takes_ros2_and_joints(capsys):
    with pytest.raises(SystemExit):
        main(["record", "--help"])
    out = capsys.readouterr().out
    assert "--ros2" in out and "--joints" in out
