"""Arrays read from a foreign source -> a validated :class:`Recording`.

Every importer (rosbag2/MCAP, vendor tables) ends here, so all of them apply the
rules of the project's CSV loader (:func:`pwmp.models.core.recording.check_timeline`:
contiguous trajectories, increasing ``t``, regular sampling within ``dt_tolerance`` of
the median step, or linear interpolation onto the uniform grid with ``resample``)
after one rule of their own: a step longer than ``gap`` median steps is a pause of
the robot, not jitter, and starts a new trajectory instead of being interpolated
across (:func:`split_at_gaps`).
"""

from __future__ import annotations

import numpy as np

from pwmp.models.core.errors import RecordingError
from pwmp.models.core.recording import Recording, check_timeline

GAP_STEPS = 5.0
"""Default ``gap``: a step above this many median steps starts a new trajectory."""

DT_TOLERANCE = 0.05
"""Default ``dt_tolerance``, as :func:`pwmp.models.core.recording.load_recording`'s."""


def split_at_gaps(t: np.ndarray, trajectory: np.ndarray, gap: float | None
                  ) -> np.ndarray:
    """Trajectory ids with a new id after every step ``> gap * median step``.

    The median is over the steps inside trajectories; ids are renumbered 0, 1, … in
    order. ``gap=None`` keeps ``trajectory`` as it is."""
    if gap is None or t.shape[0] < 3:
        return trajectory
    dt = np.diff(t)
    inside = np.diff(trajectory) == 0
    if not inside.any():
        return trajectory
    med = float(np.median(dt[inside]))
    cut = ~inside | (dt > gap * med)
    return np.concatenate([[0], np.cumsum(cut)]).astype(np.int64)


def build_recording(t: np.ndarray, q: np.ndarray, tau: np.ndarray,
                    qd: np.ndarray | None = None, *, source: str,
                    trajectory: np.ndarray | None = None, n_axes: int | None = None,
                    dt_tolerance: float = DT_TOLERANCE, resample: bool = False,
                    gap: float | None = GAP_STEPS) -> Recording:
    """Validate and assemble; ``t`` (n,) s, ``q``, ``tau``, ``qd`` (n, N).

    Raises
    ------
    RecordingError
        No rows, an axis count other than ``n_axes``, a non-finite value (naming the
        1-based sample and the column), or a timeline rule of
        :func:`~pwmp.models.core.recording.check_timeline`.
    """
    t = np.ascontiguousarray(t, dtype=np.float64)
    if t.shape[0] == 0:
        raise RecordingError(source, "no samples")
    n = q.shape[1]
    if n_axes is not None and int(n_axes) != n:
        raise RecordingError(source, f"recording has {n} axes, model expects {n_axes}")
    for name, a in (("t", t[:, None]), ("q", q), ("qd", qd), ("tau", tau)):
        if a is None:
            continue
        bad = ~np.isfinite(a)
        if bad.any():
            i, j = (int(v) for v in np.argwhere(bad)[0])
            col = name if name == "t" else f"{name}{j + 1}"
            raise RecordingError(source, f"non-finite value {float(a[i, j])!r} in "
                                 f"sample {i + 1}", column=col)
    if trajectory is None:
        trajectory = np.zeros(t.shape[0], dtype=np.int64)
    order_ok = np.diff(trajectory) != 0
    if not (order_ok | (np.diff(t) > 0)).all():
        gap = None               # let check_timeline name the non-increasing step
    rec = Recording(t=t, q=np.ascontiguousarray(q, np.float64),
                    tau=np.ascontiguousarray(tau, np.float64),
                    trajectory=split_at_gaps(t, np.asarray(trajectory, np.int64), gap),
                    qd=None if qd is None else np.ascontiguousarray(qd, np.float64),
                    source=source)
    return check_timeline(rec, dt_tolerance=dt_tolerance, resample=resample)
