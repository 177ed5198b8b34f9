"""Watched or not: the *not monitored* condition of an axis outside its training domain.

A sample outside an axis' training domain (:meth:`pwmp.models.core.model.PwmpModel.
in_axis_domain`) carries no residual: the metric of eq. (1) skips it
(:mod:`pwmp.models.core.metrics`), so ρ cannot rise and the axis cannot alarm. While
that lasts the axis is published as *not monitored*, a two-state flag beside its alarm
condition, in the manner of the OPC UA Alarms & Conditions ``SuppressedState``: the
alarm condition itself (NORMAL, ACTIVE, ...) is kept as it was, and the flag says that
it is not being updated. It is distinct from :attr:`~pwmp.models.core.alarms.Condition.
UNMONITORED`, the fixed condition of an axis without polynomial.

Rule (:func:`next_domain`, pure): a monitored axis becomes not monitored once its
samples have been out of domain for ``delay`` seconds without interruption (from the
first such sample; ``delay`` 0 on that first sample); it is monitored again once its
samples have been back in domain for ``delay`` seconds. The delay keeps a trajectory
that grazes the boundary from publishing a pair of events per sample.
:func:`domain_rows` is the faster twin for a batch of samples (same states, same
events, whatever the batching; ``tests/test_domain.py``).

Which features bound an axis' domain (:func:`axis_domain_features`, run by ``pwmp
fit``; :func:`term_features` for files written before): those its polynomials depend
on, not every feature. :func:`not_monitored_report` is the domain part of ``pwmp
detect``'s JSON.

Only the standard library and numpy are imported (the streaming agent imports this).
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from typing import Any

import numpy as np

from pwmp.models.core.alarms import TIME_TOLERANCE

__all__ = ["DOMAIN_IMPORTANCE", "MOSTLY_OUT", "DomainEvent", "DomainState",
           "axis_domain_features", "base_dependence", "domain_rows", "mostly_out",
           "next_domain", "not_monitored_report", "periodic_features",
           "term_features"]

#: share of an axis' rows out of its training domain from which ``pwmp detect`` and
#: ``pwmp evaluate`` warn (and ``pwmp detect`` exits 3): "most rows".
MOSTLY_OUT = 0.5

NOT_MONITORED = "not_monitored"   #: event kind: the axis left its training domain
MONITORED = "monitored"           #: event kind: the axis is back in its domain


@dataclass(frozen=True)
class DomainState:
    """Domain flag of one axis (immutable).

    Attributes
    ----------
    monitored : bool
        False while the axis is out of its training domain (not monitored).
    since : float or None
        Time of the first sample of the running opposite run (out of domain while
        monitored, in domain while not): the delay timer; None when there is none.
    """

    monitored: bool = True
    since: float | None = None


WATCHED = DomainState()


def next_domain(state: DomainState, in_domain: bool, t: float,
                delay: float) -> DomainState:
    """Domain transition of one axis for one sample at time ``t`` (pure).

    ==============  ======================  ============================================
    state           sample agrees           sample disagrees
    ==============  ======================  ============================================
    monitored       unchanged, timer off    flips if t − since ≥ delay (since = t when
                                            the timer was off), else timer runs
    not monitored   unchanged, timer off    the same, back to monitored
    ==============  ======================  ============================================

    A sample *agrees* when it is in domain and the axis monitored, or out of domain
    and the axis not monitored. Delays are compared as ``t − since ≥ delay −
    TIME_TOLERANCE`` (1 ns), as the alarm delays. Returns ``state`` itself when
    nothing changes.
    """
    if bool(in_domain) == state.monitored:
        return state if state.since is None else DomainState(state.monitored, None)
    since = t if state.since is None else state.since
    if t - since >= delay - TIME_TOLERANCE:
        return DomainState(not state.monitored, None)
    return state if state.since is not None else DomainState(state.monitored, since)


def domain_rows(state: DomainState, in_domain: np.ndarray, t: np.ndarray,
                delay: float) -> tuple[DomainState, list[tuple[int, bool]], int]:
    """:func:`next_domain` over k samples, run by run instead of sample by sample.

    Parameters
    ----------
    state : DomainState before the first sample
    in_domain : ndarray of bool, shape (k,)
    t : ndarray, shape (k,), non-decreasing
    delay : float, seconds

    Returns
    -------
    state : DomainState after the last sample
    flips : list of (row, monitored)
        The rows at which the flag changed and its new value, in row order.
    n_not_monitored : int
        Samples after which the axis was not monitored.
    """
    k = in_domain.shape[0]
    flips: list[tuple[int, bool]] = []
    n_not = 0
    if k == 0:
        return state, flips, 0
    change = np.flatnonzero(in_domain[1:] != in_domain[:-1]) + 1
    starts = [0, *change.tolist()]
    ends = [*change.tolist(), k]
    ind = in_domain.tolist()
    mon, since = state.monitored, state.since
    for s, e in zip(starts, ends):
        if ind[s] == mon:                       # the run agrees: timer off
            since = None
        else:
            if since is None:
                since = float(t[s])
            # the same comparison as next_domain's, sample by sample
            hit = np.flatnonzero(t[s:e] - since >= delay - TIME_TOLERANCE)
            if hit.size:
                j = s + int(hit[0])
                if mon:
                    n_not += e - j              # not monitored from row j on
                else:
                    n_not += j - s              # rows s..j-1 still not monitored
                mon, since = not mon, None
                flips.append((j, mon))
                continue
        if not mon:
            n_not += e - s
    return DomainState(mon, since), flips, n_not


def mostly_out(share: float | None) -> bool:
    """Most of an axis' rows out of its training domain (share > :data:`MOSTLY_OUT`)."""
    return share is not None and share > MOSTLY_OUT


@dataclass(frozen=True)
class DomainEvent:
    """An axis entered (``kind`` "not_monitored") or left ("monitored") the not
    monitored condition at time ``t``, sample ``sample`` of the detector's stream."""

    axis: int
    t: float
    kind: str
    model_id: str
    sample: int = -1

    @property
    def monitored(self) -> bool:
        return self.kind == MONITORED

    def to_dict(self) -> dict[str, Any]:
        return {"type": "domain", "axis": self.axis, "t": float(self.t),
                "kind": self.kind, "monitored": self.monitored,
                "reason": None if self.monitored else "out_of_domain",
                "model_id": self.model_id, "sample": self.sample}


# ----------------------------------------------------------- which features bound it

#: a rotary joint whose whole turn moves an axis' polynomials by less than this share
#: of the axis' healthy residual RMS does not bound that axis' domain.
DOMAIN_IMPORTANCE = 0.5

_VAR = re.compile(r"(qdd|qd|q|x)(\d+)")


def base_dependence(library: Any) -> np.ndarray:
    """(n_g, n_x) bool: the input features each base feature g_l of ``library`` is a
    function of, read from its base names (``q3``, ``sin(q3)``, ``tanh(qd3/0.01)``,
    ``x3``: :mod:`pwmp.models.core.library`). A name without such a variable depends on
    every feature (a library of another kind is never under-checked). A library with
    an explicit ``dependence_`` matrix (:class:`~pwmp.models.core.rigid_body.
    RigidBodyLibrary`) gives it instead."""
    explicit = getattr(library, "dependence_", None)
    if explicit is not None:
        return np.asarray(explicit, dtype=bool)
    n_x = int(library.n_features_in_)
    names = list(library.base_names_)
    n = n_x // 3
    offset = {"q": 0, "qd": n, "qdd": 2 * n, "x": 0}
    dep = np.zeros((len(names), n_x), dtype=bool)
    for row, name in zip(dep, names):
        found = _VAR.findall(name)
        if not found:
            row[:] = True
        for kind, i in found:
            col = offset[kind] + int(i) - 1
            if kind != "x" and n_x % 3:     # q/qd names only on (q, q̇, q̈) layouts
                row[:] = True
            elif 0 <= col < n_x:
                row[col] = True
            else:
                row[:] = True
    return dep


def term_features(library: Any, polyset: Any) -> np.ndarray:
    """(n_x,) bool: the features the terms (non-zero coefficients) of ``polyset`` use."""
    n_x = int(library.n_features_in_)
    union = np.asarray(getattr(polyset, "_union", np.empty(0, np.int64)))
    C = getattr(polyset, "_C", None)
    if union.size == 0 or C is None:
        return np.zeros(n_x, dtype=bool)
    live = union[np.any(C != 0, axis=1)]
    used = (np.asarray(library.exponents_)[live] > 0)    # (terms, n_g)
    return (used.astype(np.int64) @ base_dependence(library).astype(np.int64)).any(
        axis=0) if live.size else np.zeros(n_x, dtype=bool)


def periodic_features(library: Any) -> dict[int, float]:
    """Feature column → radians per normalised unit, for the rotary joints that enter
    ``library`` through sin and cos only: the library's own ``periodic_columns()``
    (:class:`~pwmp.models.core.library.ManipulatorLibrary`, :class:`~pwmp.models.core.
    rigid_body.RigidBodyLibrary`); empty for other libraries."""
    own = getattr(library, "periodic_columns", None)
    return {} if own is None else own()


def axis_domain_features(model: Any, Xn: np.ndarray, tau: np.ndarray,
                         max_rows: int = 4000) -> list[tuple[int, ...]]:
    """The features bounding each axis' training domain, from training rows.

    Every feature the axis' terms use bounds it, except a rotary joint angle θ_j
    (periodic: its base features are sin θ_j, cos θ_j) whose whole turn barely moves
    the axis' polynomials: with θ_j swept over [−π, π) on the training rows,
    ``max_k RMS(P_k(x_θ) − P_k(x)) < DOMAIN_IMPORTANCE · RMS(e)``, e the axis' healthy
    residual of eq. (5) on the same rows. Since P_k is periodic in θ_j, no value of θ_j
    can move it more than the sweep does, so leaving θ_j's training range is not
    leaving the domain (a flange rotation that leaves the dynamics unchanged).

    Parameters
    ----------
    model : PwmpModel (its ``axes`` hold the fitted polynomials)
    Xn : ndarray (n, n_x), normalised training features
    tau : ndarray (n, n_axes), their torques
    max_rows : rows used (an even stride over the training rows)
    """
    step = max(1, Xn.shape[0] // max_rows)
    Xs, T = Xn[::step], tau[::step]
    periodic = periodic_features(model.library)
    sweep = np.linspace(-np.pi, np.pi, Xs.shape[0], endpoint=False)
    out = []
    for a in model.axes:
        uses = model.axis_term_mask(a)
        keep = set(np.flatnonzero(uses).tolist())
        ps = a.polyset
        if ps.n_models and keep & set(periodic):
            y = T[:, a.axis - 1] / a.y_scale
            P = ps.predict_all(Xs)
            e = np.nanmin(np.abs(y[:, None] - P), axis=1)
            floor = DOMAIN_IMPORTANCE * float(np.sqrt(np.nanmean(e ** 2)))
            for j in sorted(keep & set(periodic)):
                Xp = Xs.copy()
                Xp[:, j] = sweep / periodic[j]
                moved = np.sqrt(np.mean((ps.predict_all(Xp) - P) ** 2, axis=0)).max()
                if moved < floor:
                    keep.discard(j)
        out.append(tuple(sorted(keep)))
    return out


# ----------------------------------------------------------------- offline report

def not_monitored_report(det: Any, events: list, rows: np.ndarray) -> dict[str, Any]:
    """The domain part of ``pwmp detect``'s JSON, from a detector that ran over
    ``rows`` (recording row of each sample fed, in order) and its events.

    ``out_of_domain_share`` and ``not_monitored_share``: per axis (``"1"``…), the share
    of those samples out of the axis' training domain and spent not monitored (None
    on an axis without polynomial); ``not_monitored_intervals``: ``{"axis", "start",
    "end"}`` in inclusive recording rows; ``mostly_out_of_domain``: the axes with more
    than :data:`MOSTLY_OUT` of their samples out of domain.
    """
    n = max(int(det.n_samples), 1)
    unmonitored = set(det.unmonitored_axes)
    ood, nm = det.n_out_of_domain, det.n_not_monitored
    axes = range(1, len(ood) + 1)
    ood_share = {str(a): None if a in unmonitored else float(ood[a - 1]) / n
                 for a in axes}
    nm_share = {str(a): None if a in unmonitored else float(nm[a - 1]) / n
                for a in axes}
    rows = np.asarray(rows)
    intervals, open_ = [], {}
    for ev in events:
        if not isinstance(ev, DomainEvent):
            continue
        if not ev.monitored:
            open_[ev.axis] = int(rows[ev.sample])
        elif ev.axis in open_:
            intervals.append({"axis": ev.axis, "start": open_.pop(ev.axis),
                              "end": int(rows[ev.sample - 1])})
    intervals += [{"axis": ax, "start": s, "end": int(rows[-1])}
                  for ax, s in open_.items()]
    intervals.sort(key=lambda iv: (iv["start"], iv["axis"]))
    return {"out_of_domain_share": ood_share, "not_monitored_share": nm_share,
            "not_monitored_intervals": intervals,
            "mostly_out_of_domain": [int(k) for k, v in ood_share.items()
                                     if mostly_out(v)]}
