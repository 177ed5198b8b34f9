"""``sensor_msgs/msg/JointState`` recordings: rosbag2 folders (sqlite3 or MCAP
storage), bare ``.mcap`` files (Foxglove, ``ros2 bag record -s mcap``, ``pwmp record
--ros2``) and bare ``.db3`` files, read by ``rosbags``.

Rows are the messages of one topic in log order; ``t`` is the **header stamp**,
relative to the first message's (integer nanoseconds subtracted before the float
conversion, so no precision is lost to the epoch); ``effort`` is τ, ``velocity`` q̇
when every message carries it; joints are put in axis order by name
(:class:`~pwmp.models.io.ros2msg.JointMap`: ``joints`` given, else the first
message's order). Rows named in errors are the 1-based message numbers on the topic.
"""

from __future__ import annotations

from pathlib import Path
from typing import Sequence

import numpy as np

from pwmp.models.core.errors import RecordingError
from pwmp.models.core.recording import Recording
from pwmp.models.io.ros2msg import (JOINT_STATE, JointMap, Ros2MessageError,
                                    decode_joint_state, typestore)
from pwmp.models.io.timeline import DT_TOLERANCE, GAP_STEPS, build_recording

DEFAULT_TOPIC = "/joint_states"


def is_bag(path: str | Path) -> bool:
    """A rosbag2 folder (``metadata.yaml`` inside) or a bare ``.mcap`` / ``.db3``."""
    path = Path(path)
    if path.is_dir():
        return (path / "metadata.yaml").exists()
    return path.suffix in (".mcap", ".db3")


def read_joint_states(path: str | Path, topic: str = DEFAULT_TOPIC):
    """Yield ``(ordinal, log_time_ns, JointStateMsg)`` of ``topic``, in log order.

    Raises
    ------
    RecordingError
        Unreadable bag, ``topic`` absent (the topics present are listed) or not of
        type JointState, or a message that does not decode.
    """
    from rosbags.highlevel import AnyReader, AnyReaderError
    from rosbags.rosbag2 import ReaderError

    source = f"{path} topic {topic}"
    if not Path(path).exists():
        raise RecordingError(path, "file not found")
    try:
        reader = AnyReader([Path(path)], default_typestore=typestore())
        reader.open()
    except (AnyReaderError, ReaderError, OSError, ValueError, KeyError) as exc:
        hint = ""
        if "Profile is not ros2" in str(exc):
            hint = ("; an MCAP of `pwmp record` without --ros2 holds the native "
                    "schema: `pwmp replay` it as it is")
        why = str(exc).rstrip(".") if hint else exc
        raise RecordingError(path, f"cannot read as rosbag2/MCAP: {why}{hint}") \
            from None
    try:
        conns = [c for c in reader.connections if c.topic == topic]
        if not conns:
            have = sorted({f"{c.topic} ({c.msgtype})" for c in reader.connections})
            raise RecordingError(path, f"no topic {topic!r}; the recording has "
                                 f"{', '.join(have) or 'no topics'} (choose with "
                                 "--topic)")
        wrong = [c.msgtype for c in conns if c.msgtype != JOINT_STATE]
        if wrong:
            raise RecordingError(source, f"carries {wrong[0]}, not {JOINT_STATE}")
        try:
            for i, (_, log_ns, raw) in enumerate(reader.messages(connections=conns)):
                try:
                    yield i + 1, log_ns, decode_joint_state(raw)
                except Ros2MessageError as err:
                    raise RecordingError(source, f"message {i + 1}: {err.detail}",
                                         row=i + 1) from None
        except (AnyReaderError, ReaderError) as exc:
            raise RecordingError(source, f"cannot read: {exc}") from None
    finally:
        reader.close()


def load_bag(path: str | Path, topic: str = DEFAULT_TOPIC,
             joints: Sequence[str] | None = None, *, n_axes: int | None = None,
             dt_tolerance: float = DT_TOLERANCE, resample: bool = False,
             gap: float | None = GAP_STEPS) -> Recording:
    """The JointState messages of ``topic`` as a :class:`Recording`.

    Parameters
    ----------
    path : rosbag2 folder, ``.mcap`` or ``.db3`` file.
    topic : the JointState topic (default ``/joint_states``).
    joints : joint names in axis order; default the first message's order.
    n_axes, dt_tolerance, resample, gap : as
        :func:`pwmp.models.io.timeline.build_recording`.

    Raises
    ------
    RecordingError
        One line: what :func:`read_joint_states` refuses, a message without effort,
        with an unknown or missing joint, non-finite values, or a timeline rule.
    """
    source = f"{path} topic {topic}"
    jmap = None if joints is None else JointMap(joints)
    stamps, qs, taus, qds = [], [], [], []
    for row, _, msg in read_joint_states(path, topic):
        if jmap is None:
            jmap = JointMap(msg.names)
        try:
            q, qd, tau = jmap.arrange(msg)
        except Ros2MessageError as err:
            raise RecordingError(source, f"message {row}: {err.detail} "
                                 f"({err.reason})", row=row) from None
        stamps.append(msg.stamp_ns)
        qs.append(q)
        taus.append(tau)
        qds.append(qd)
    if not stamps:
        raise RecordingError(source, "no messages")
    ns = np.asarray(stamps, dtype=np.int64)
    t = (ns - ns[0]).astype(np.float64) * 1e-9
    qd = np.vstack(qds) if all(v is not None for v in qds) else None
    return build_recording(t, np.vstack(qs), np.vstack(taus), qd, source=source,
                           n_axes=n_axes, dt_tolerance=dt_tolerance,
                           resample=resample, gap=gap)
