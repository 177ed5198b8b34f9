"""One loader for every recording a verb accepts: the project's CSV layout, a rosbag2
folder / MCAP / db3 with JointState messages, or a vendor table through a column map.
"""

from __future__ import annotations

from pathlib import Path
from typing import Sequence

from pwmp.models.core.errors import RecordingError
from pwmp.models.core.recording import Recording, load_recording
from pwmp.models.io.timeline import DT_TOLERANCE, GAP_STEPS


def load_any(path: str | Path, *, topic: str | None = None,
             joints: Sequence[str] | None = None, column_map: str | None = None,
             n_axes: int | None = None, dt_tolerance: float = DT_TOLERANCE,
             resample: bool = False, gap: float | None = GAP_STEPS) -> Recording:
    """Read ``path`` by what it is.

    - a rosbag2 folder, ``.mcap`` or ``.db3``: :func:`pwmp.models.io.bag.load_bag`
      on ``topic`` (default ``/joint_states``);
    - with ``column_map`` (flag form or TOML path): a vendor CSV/parquet,
      :func:`pwmp.models.io.columns.load_table`;
    - otherwise the project's CSV layout,
      :func:`pwmp.models.core.recording.load_recording` (``gap`` does not apply:
      trajectories are the file's own).

    Raises
    ------
    RecordingError
        One line naming the source; also for an option that does not fit the kind of
        file (``--topic`` on a CSV, ``--map`` on a bag).
    """
    from pwmp.models.io.bag import DEFAULT_TOPIC, is_bag, load_bag

    path = Path(path)
    if is_bag(path):
        if column_map is not None:
            raise RecordingError(path, "a column map applies to CSV/parquet logs, "
                                 "not to a ROS 2 recording")
        return load_bag(path, topic or DEFAULT_TOPIC, joints, n_axes=n_axes,
                        dt_tolerance=dt_tolerance, resample=resample, gap=gap)
    if topic is not None:
        raise RecordingError(path, "--topic applies to a rosbag2 folder or an MCAP "
                             "file; this is not one")
    if column_map is not None or path.name.endswith(".parquet"):
        from pwmp.models.io.columns import ColumnMap, load_table

        if column_map is None:
            raise RecordingError(path, "a parquet log needs a column map (--map)")
        return load_table(path, ColumnMap.parse(column_map), joints, n_axes=n_axes,
                          dt_tolerance=dt_tolerance, resample=resample, gap=gap)
    if joints is not None:
        raise RecordingError(path, "joint names apply to a ROS 2 recording or a "
                             "column map; the project's CSV numbers its axes")
    if path.is_dir():
        raise RecordingError(path, "a folder without metadata.yaml is not a rosbag2 "
                             "recording")
    return load_recording(path, n_axes=n_axes, dt_tolerance=dt_tolerance,
                          resample=resample)


def joint_names(path: str | Path, *, topic: str | None = None,
                joints: Sequence[str] | None = None) -> tuple[str, ...] | None:
    """The joint names in axis order that :func:`load_any` uses for ``path``: ``joints``
    when given, else a ROS 2 recording's first message's names; None for the
    project's CSV (numbered axes). What ``pwmp fit`` stores in the model."""
    from pwmp.models.io.bag import DEFAULT_TOPIC, is_bag, read_joint_states

    if joints is not None:
        return tuple(joints)
    if not is_bag(path):
        return None
    from contextlib import closing

    with closing(read_joint_states(path, topic or DEFAULT_TOPIC)) as messages:
        for _, _, msg in messages:      # the first one; closing() ends the read
            return msg.names
    return None
