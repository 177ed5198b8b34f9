"""Torque faults of section 5.3, eqs. (30)-(32), injected into a recording.

Time base. ``start`` and ``end`` are seconds on the *concatenated timeline*: the
trajectories are laid end to end in file order and data row ``k`` (0-based) sits at
``k * median_dt(rec)``, whatever its own ``t``. A fault covers the half-open row
range ``[start_row, end_row)`` with ``start_row = ceil(start / dt)`` and
``end_row = ceil(end / dt)`` (clipped to the recording), so it may span several
trajectories.

Scales. λ_f and λ_b are in units of the normalised torque, as in the paper where
features and labels are divided by their 99th percentile: with ``s_tau`` the 99th
percentile of |τ_a| and ``s_qd`` that of |q̇_a| over the healthy rows (``fault == 0``,
or all rows when there is no ``fault`` column), where q̇ comes from the ``qd`` column
or else from a central difference of q inside each trajectory (``np.gradient``):

- relative (30): τ_a += λ_r · τ_a
- friction (31): τ_a += λ_f · (q̇_a / s_qd) · s_tau
- bias (32):     τ_a += λ_b · s_tau
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from pwmp.models.core.errors import PwmpError, finite_float
from pwmp.models.core.recording import Recording, median_dt

#: Fault kinds and the equation of the paper each implements.
FAULT_KINDS: dict[str, str] = {"relative": "(30)", "friction": "(31)", "bias": "(32)"}


class FaultSpecError(PwmpError):
    """A fault description that cannot be applied to the recording."""


def velocity(rec: Recording) -> np.ndarray:
    """q̇ of every row: the ``qd`` column, else ``np.gradient`` of q per trajectory."""
    if rec.qd is not None:
        return rec.qd
    qd = np.zeros_like(rec.q)
    for s in rec.segments():
        if s.stop - s.start >= 2:
            qd[s] = np.gradient(rec.q[s], rec.t[s], axis=0)
    return qd


def fault_scales(rec: Recording, axis: int) -> tuple[float, float]:
    """(s_tau, s_qd): 99th percentiles of |τ_a| and |q̇_a| over the healthy rows."""
    healthy = slice(None) if rec.fault is None else rec.fault == 0
    a = axis - 1
    tau = np.abs(rec.tau[healthy, a])
    qd = np.abs(velocity(rec)[healthy, a])
    if tau.size == 0:
        raise FaultSpecError("the recording has no healthy row to scale the fault on")
    return float(np.percentile(tau, 99)), float(np.percentile(qd, 99))


def fault_rows(rec: Recording, start: float, end: float) -> tuple[int, int]:
    """Half-open data-row range ``[start_row, end_row)`` of ``[start, end)`` seconds."""
    try:
        start, end = float(start), float(end)
    except (TypeError, ValueError):
        raise FaultSpecError(f"start/end must be numbers, got {start!r}, {end!r}") from None
    if not (math.isfinite(start) and math.isfinite(end)):
        raise FaultSpecError(f"start/end must be finite, got {start!r}, {end!r}")
    if start < 0:
        raise FaultSpecError(f"start {start:g} s is negative")
    if not end > start:
        raise FaultSpecError(f"end {end:g} s must be after start {start:g} s")
    try:
        dt = median_dt(rec)
    except PwmpError as exc:
        raise FaultSpecError(str(exc)) from None
    span = rec.n_samples * dt
    r0 = math.ceil(start / dt - 1e-9)
    r1 = min(math.ceil(end / dt - 1e-9), rec.n_samples)
    if r0 >= rec.n_samples or r1 <= r0:
        raise FaultSpecError(
            f"interval [{start:g}, {end:g}) s selects no row; the concatenated "
            f"timeline spans [0, {span:g}) s at {dt:g} s a row")
    return r0, r1


def _check(rec: Recording, kind, axis, size):
    if kind not in FAULT_KINDS:
        raise FaultSpecError(f"unknown fault kind {kind!r}; expected one of "
                             f"{', '.join(FAULT_KINDS)}")
    if isinstance(axis, bool) or not isinstance(axis, (int, np.integer)):
        raise FaultSpecError(f"axis must be an integer, got {axis!r}")
    if not 1 <= axis <= rec.n_axes:
        raise FaultSpecError(f"axis {axis} does not exist; the recording has axes "
                             f"1..{rec.n_axes}")
    return int(axis), finite_float("size", size, FaultSpecError)


def describe_fault(rec: Recording, kind, axis, size, start, end) -> dict:
    """Validate a fault and return its sidecar entry (see :func:`write_fault_sidecar`).

    Returns
    -------
    dict
        ``{kind, equation, axis, size, start_s, end_s, start_row, end_row, s_tau,
        s_qd}``; rows are 0-based data rows, ``end_row`` exclusive.
    """
    axis, size = _check(rec, kind, axis, size)
    r0, r1 = fault_rows(rec, start, end)
    s_tau, s_qd = fault_scales(rec, axis)
    if kind in ("friction", "bias") and not s_tau > 0:
        raise FaultSpecError(f"axis {axis} has no torque (99th percentile of |tau| is "
                             "0); a normalised fault is undefined")
    if kind == "friction" and not s_qd > 0:
        raise FaultSpecError(f"axis {axis} never moves (99th percentile of |qd| is 0); "
                             "a friction fault is undefined")
    return {"kind": kind, "equation": FAULT_KINDS[kind], "axis": axis, "size": size,
            "start_s": float(start), "end_s": float(end), "start_row": r0,
            "end_row": r1, "s_tau": s_tau, "s_qd": s_qd}


def inject_fault(rec: Recording, kind: str, axis: int, size: float, start: float,
                 end: float) -> Recording:
    """A copy of ``rec`` with a torque fault of eq. (30), (31) or (32) on one axis.

    Parameters
    ----------
    rec : Recording
    kind : {"relative", "friction", "bias"}
        relative (30): e = λ·τ_a; friction (31): e = λ·(q̇_a/s_qd)·s_tau; bias (32):
        e = λ·s_tau (see the module docstring for the scales).
    axis : int
        1-based axis.
    size : float
        λ_r, λ_f or λ_b.
    start, end : float
        Seconds on the concatenated timeline (row k at k·median_dt), ``[start, end)``.

    Returns
    -------
    Recording
        Same arrays except τ_a on the faulty rows; ``fault`` is the input's (zeros if
        absent) with the faulty rows set to ``axis``.

    Raises
    ------
    FaultSpecError
        Unknown kind, axis out of range, non-finite size, an interval selecting no
        row, or faulty rows already marked with a fault on another axis.
    """
    spec = describe_fault(rec, kind, axis, size, start, end)
    r0, r1, a = spec["start_row"], spec["end_row"], spec["axis"] - 1
    fault = (np.zeros(rec.n_samples, dtype=np.int64) if rec.fault is None
             else rec.fault.copy())
    clash = (fault[r0:r1] != 0) & (fault[r0:r1] != spec["axis"])
    if clash.any():
        i = r0 + int(np.argmax(clash))
        raise FaultSpecError(f"row {i} already carries a fault on axis {fault[i]}; "
                             "the fault column holds one axis a row")
    tau = rec.tau.copy()
    seg = tau[r0:r1, a]
    if kind == "relative":
        seg += spec["size"] * seg
    elif kind == "friction":
        seg += spec["size"] * velocity(rec)[r0:r1, a] / spec["s_qd"] * spec["s_tau"]
    else:
        seg += spec["size"] * spec["s_tau"]
    fault[r0:r1] = spec["axis"]
    return Recording(t=rec.t, q=rec.q, tau=tau, trajectory=rec.trajectory, qd=rec.qd,
                     qdd=rec.qdd, fault=fault, source=rec.source)


def sidecar_path(path) -> Path:
    """``OUT.faults.json`` next to the CSV ``OUT.csv`` / ``OUT.csv.gz``."""
    path = Path(path)
    name = path.name
    if name.endswith(".faults.json"):
        return path
    for suffix in (".gz", ".csv"):
        name = name.removesuffix(suffix)
    return path.with_name(name + ".faults.json")


def read_fault_sidecar(path) -> list[dict]:
    """The fault list of a recording's sidecar; ``[]`` when there is none."""
    side = sidecar_path(path)
    if not side.exists():
        return []
    try:
        data = json.loads(side.read_text(encoding="utf-8"))
    except (OSError, ValueError) as exc:
        raise FaultSpecError(f"{side}: unreadable fault sidecar ({exc})") from None
    faults = data.get("faults") if isinstance(data, dict) else None
    if not isinstance(faults, list):
        raise FaultSpecError(f"{side}: not a fault sidecar (no 'faults' list)")
    return faults


def write_fault_sidecar(path, faults) -> Path:
    """Write ``faults`` (a list of :func:`describe_fault` dicts) to the sidecar of ``path``.

    ``path`` is the CSV (its sidecar is :func:`sidecar_path`) or the sidecar itself.
    The file holds ``{"faults": [...]}``, one entry per injection in the order applied;
    to append, pass ``read_fault_sidecar(in_path) + [new]``.
    """
    side = sidecar_path(path)
    body = {"faults": [dict(f) for f in faults]}
    try:
        side.write_text(json.dumps(body, indent=2) + "\n", encoding="utf-8")
    except OSError as exc:
        raise FaultSpecError(f"{side}: cannot write ({exc.strerror or exc})") from None
    return side
