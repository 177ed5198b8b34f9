"""Recordings in the project's CSV layout (optionally gzipped).

One row a sample: ``trajectory`` (optional id), ``t`` (s), ``q1..qN``, ``tau1..tauN``,
optional ``qd1..qdN`` and ``qdd1..qddN``; an optional ``fault`` column (0 = healthy,
else the 1-based axis carrying an injected fault) is kept for scoring.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True, eq=False)
class Recording:
    """Arrays of one recording; rows of a trajectory are contiguous and in time order.

    Attributes
    ----------
    t : (n,) float64, seconds from the start of each trajectory (or absolute).
    q, tau : (n, N) float64 joint positions and torques.
    trajectory : (n,) int64 trajectory id of each row.
    qd, qdd : (n, N) float64 or None, measured velocities / accelerations.
    fault : (n,) int64 or None, 0 healthy else the faulty axis (1-based).
    source : where it came from (path or a description).
    """

    t: np.ndarray
    q: np.ndarray
    tau: np.ndarray
    trajectory: np.ndarray
    qd: np.ndarray | None = None
    qdd: np.ndarray | None = None
    fault: np.ndarray | None = None
    source: str = "<memory>"

    @property
    def n_samples(self) -> int:
        return int(self.t.shape[0])

    @property
    def n_axes(self) -> int:
        return int(self.q.shape[1])

    def segments(self) -> list[slice]:
        """Row slices of the contiguous trajectories, in file order."""
        if self.n_samples == 0:
            return []
        cut = np.flatnonzero(np.diff(self.trajectory) != 0) + 1
        edges = np.concatenate([[0], cut, [self.n_samples]])
        return [slice(int(a), int(b)) for a, b in zip(edges[:-1], edges[1:])]

    def trajectory_ids(self) -> np.ndarray:
        """Trajectory ids in file order (one per segment)."""
        return np.array([self.trajectory[s.start] for s in self.segments()], dtype=np.int64)

    def select(self, rows) -> "Recording":
        """A new recording holding ``rows`` (a boolean mask, slice or index array)."""
        def pick(a):
            return None if a is None else a[rows]
        return Recording(t=self.t[rows], q=self.q[rows], tau=self.tau[rows],
                         trajectory=self.trajectory[rows], qd=pick(self.qd),
                         qdd=pick(self.qdd), fault=pick(self.fault), source=self.source)

    def select_trajectories(self, ids) -> "Recording":
        """A new recording holding the trajectories whose id is in ``ids``."""
        return self.select(np.isin(self.trajectory, np.asarray(list(ids))))
