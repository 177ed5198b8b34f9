"""CPU cost of the ROS 2 input (CDR JointState, :class:`pwmp.agent.ros2.Ros2Input`)
against the native ``joint_samples`` input (:class:`pwmp.agent.ingest.RobotInput`),
decode + join, one sample a message, no zenoh, one thread.

    python benchmarks/ros2_input_benchmark.py [--quick]

Both inputs get the same samples (6 axes, 1 kHz stamps; the ROS 2 messages name their
joints in a shuffled order each, the worst case for the name map, or in one order, as
drivers do), in drained ticks of
``--tick`` messages. Figures are thread CPU µs per message (best of ``--rounds`` passes
with fresh state) and their ratio to the native path measured in the same process; RSS
after the run beside them. Also times a rosbag2 (MCAP storage) read through
:func:`pwmp.models.io.bag.load_bag` against the CSV loader on the same samples.

Writes ``benchmarks/out/ros2_input_benchmark[_quick].json``.
"""

from __future__ import annotations

import argparse
import resource
import sys
import tempfile
import time
from pathlib import Path

import msgpack
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import log, machine, save_json, table  # noqa: E402

from pwmp.agent.ingest import RobotInput  # noqa: E402
from pwmp.agent.ros2 import Ros2Input, parse_input  # noqa: E402
from pwmp.models.io import ros2msg  # noqa: E402

JOINTS = [f"joint_{k}" for k in range(1, 7)]
T0 = 1_765_000_000_000_000_000


def streams(n: int, seed: int = 0, shuffle: bool = True):
    rng = np.random.default_rng(seed)
    q, qd, tau = (rng.normal(size=(n, 6)) for _ in range(3))
    settings = parse_input({"format": "ros2-jointstate"}, JOINTS, "r1")
    key = settings.joint_state_key()
    ros, native = [], []
    for i in range(n):
        perm = rng.permutation(6) if shuffle else np.arange(6)
        ros.append((key, ros2msg.encode_joint_state(
            T0 + i * 1_000_000, [JOINTS[j] for j in perm], q[i, perm], qd[i, perm],
            tau[i, perm]), "application/cdr"))
        native.append(("sample", msgpack.packb(
            {"t": (T0 + i * 1_000_000) * 1e-9, "q": q[i].tolist(),
             "qd": qd[i].tolist(), "tau": tau[i].tolist()}), "application/msgpack"))
    return settings, ros, native, (q, qd, tau)


def cpu_per_message(make, messages, tick: int, rounds: int) -> float:
    best = np.inf
    for _ in range(rounds):
        inp = make()
        start = time.thread_time()
        n = 0
        for i in range(0, len(messages), tick):
            for seg in inp.take(messages[i:i + tick]):
                n += seg.t.shape[0]
        elapsed = time.thread_time() - start
        if n != len(messages):
            raise SystemExit(f"{type(inp).__name__} joined {n} of {len(messages)}")
        best = min(best, elapsed)
    return best / len(messages) * 1e6


def bag_vs_csv(q, qd, tau) -> dict:
    from rosbags.rosbag2 import StoragePlugin, Writer

    from pwmp.models.core.recording import Recording, load_recording, save_recording
    from pwmp.models.io.bag import load_bag

    n = q.shape[0]
    with tempfile.TemporaryDirectory() as tmp:
        bag, csv = Path(tmp) / "bag", Path(tmp) / "rec.csv"
        with Writer(bag, version=9, storage_plugin=StoragePlugin.MCAP) as w:
            conn = w.add_connection("/joint_states", ros2msg.JOINT_STATE,
                                    typestore=ros2msg.typestore())
            for i in range(n):
                ns = T0 + i * 1_000_000
                w.write(conn, ns, ros2msg.encode_joint_state(ns, JOINTS, q[i], qd[i],
                                                             tau[i]))
        save_recording(Recording(t=np.arange(n) * 1e-3, q=q, tau=tau, qd=qd,
                                 trajectory=np.zeros(n, np.int64)), csv)
        out = {}
        for name, load in (("csv", lambda: load_recording(csv)),
                           ("rosbag2 (mcap)", lambda: load_bag(bag, joints=JOINTS))):
            start = time.perf_counter()
            rec = load()
            out[name] = (time.perf_counter() - start) / n * 1e6
            if not np.array_equal(rec.tau, tau):
                raise SystemExit(f"{name}: torques differ")
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--tick", type=int, default=50)
    args = ap.parse_args(argv)
    n = 5_000 if args.quick else 30_000
    settings, ros, native, (q, qd, tau) = streams(n)
    log(f"{n} messages of 6 joints, ticks of {args.tick}")
    us_native = cpu_per_message(lambda: RobotInput("r1", 6), native, args.tick,
                                args.rounds)
    us_ros = cpu_per_message(lambda: Ros2Input("r1", 6, settings), ros, args.tick,
                             args.rounds)
    _, stable, _, _ = streams(n, shuffle=False)
    us_stable = cpu_per_message(lambda: Ros2Input("r1", 6, settings), stable,
                                args.tick, args.rounds)
    loads = bag_vs_csv(q, qd, tau)
    rss_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    rows = [("native joint_samples (msgpack)", us_native, 1.0),
            ("ROS 2 JointState, joints shuffled", us_ros, us_ros / us_native),
            ("ROS 2 JointState, one joint order", us_stable, us_stable / us_native)]
    print(table(["input path: decode + join", "CPU us/msg", "x native"], rows))
    print()
    print(table(["file load", "wall us/sample", "x csv"],
                [(k, v, v / loads["csv"]) for k, v in loads.items()]))
    print(f"\nmax RSS {rss_mb:.0f} MB")
    save_json(f"ros2_input_benchmark{'_quick' if args.quick else ''}.json", {
        "machine": machine(), "messages": n, "tick": args.tick,
        "cpu_us_per_message": {"native": us_native, "ros2_shuffled": us_ros,
                               "ros2_one_order": us_stable},
        "load_us_per_sample": loads, "max_rss_mb": rss_mb})
    return 0


if __name__ == "__main__":
    sys.exit(main())
