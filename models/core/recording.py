"""Recordings in the project's CSV layout (optionally gzipped).

One row a sample: ``trajectory`` (optional id), ``t`` (s), ``q1..qN``, ``tau1..tauN``,
optional ``qd1..qdN`` and ``qdd1..qddN``; an optional ``fault`` column (0 = healthy,
else the 1-based axis carrying an injected fault) is kept for scoring.
"""

from __future__ import annotations

import csv
import gzip
import io
import math
import os
import re
import warnings
import zlib
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from pwmp.models.core.errors import RecordingError


def trajectory_slices(trajectory: np.ndarray) -> list[slice]:
    """Row slices of the runs of equal trajectory id, in row order: the rows are cut
    wherever the id changes (where metric and derivative buffers start afresh).

    Parameters
    ----------
    trajectory : ndarray, shape (n,)
        Trajectory id of each row.

    Returns
    -------
    list of slice
        ``[slice(0, c1), slice(c1, c2), …, slice(c_m, n)]``; empty for ``n = 0``.
    """
    trajectory = np.asarray(trajectory).reshape(-1)
    n = trajectory.shape[0]
    if n == 0:
        return []
    cut = np.flatnonzero(trajectory[1:] != trajectory[:-1]) + 1
    edges = [0, *cut.tolist(), n]
    return [slice(a, b) for a, b in zip(edges[:-1], edges[1:])]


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
        return trajectory_slices(self.trajectory)

    def trajectory_ids(self) -> np.ndarray:
        """Trajectory ids in file order (one per segment)."""
        return np.array([self.trajectory[s.start] for s in self.segments()], dtype=np.int64)

    def select(self, rows) -> Recording:
        """A new recording holding ``rows`` (a boolean mask, slice or index array)."""
        def pick(a):
            return None if a is None else a[rows]
        return Recording(t=self.t[rows], q=self.q[rows], tau=self.tau[rows],
                         trajectory=self.trajectory[rows], qd=pick(self.qd),
                         qdd=pick(self.qdd), fault=pick(self.fault), source=self.source)

    def select_trajectories(self, ids) -> Recording:
        """A new recording holding the trajectories whose id is in ``ids``."""
        return self.select(np.isin(self.trajectory, np.asarray(list(ids))))


# --------------------------------------------------------------------------- I/O

_AXIS_COLUMN = re.compile(r"^(q|qd|qdd|tau)(\d+)$")


def _open_text(path: Path, mode: str):
    if path.name.endswith(".gz"):
        return gzip.open(path, mode + "t", encoding="utf-8", newline=None)
    return open(path, mode, encoding="utf-8", newline=None)


class _Lines:
    """Maps 0-based data-row indices to 1-based file line numbers (header = line 1)."""

    def __init__(self, text: str):
        self._text = text
        self._map = None

    def __call__(self, row: int) -> int:
        if self._map is None:
            lines = self._text.split("\n")
            nonblank = [i + 1 for i, ln in enumerate(lines[1:], start=1) if ln.strip()]
            self._map = np.asarray(nonblank, dtype=np.int64)
        return int(self._map[row])


def _parse_header(path, header: str):
    names = [h.strip() for h in header.split(",")]
    index = {}
    for j, name in enumerate(names):
        if name in index:
            raise RecordingError(path, f"duplicate column {name!r}", row=1, column=name)
        index[name] = j
    if "t" not in index:
        raise RecordingError(path, "missing column 't'", row=1, column="t")
    found: dict[str, set[int]] = {"q": set(), "qd": set(), "qdd": set(), "tau": set()}
    for name in names:
        m = _AXIS_COLUMN.match(name)
        if m:
            found[m.group(1)].add(int(m.group(2)))
    if not found["q"]:
        raise RecordingError(path, "missing column 'q1' (no joint positions)", row=1,
                             column="q1")
    n = max(found["q"])
    for k in range(1, n + 1):
        if k not in found["q"]:
            raise RecordingError(path, f"missing column 'q{k}': q1..q{n} must be "
                                 "contiguous", row=1, column=f"q{k}")
    if 0 in found["q"]:
        raise RecordingError(path, "axes are numbered from 1", row=1, column="q0")
    for kind, required in (("tau", True), ("qd", False), ("qdd", False)):
        have = found[kind]
        if not have and not required:
            continue
        extra = sorted(k for k in have if not 1 <= k <= n)
        if extra:
            col = f"{kind}{extra[0]}"
            raise RecordingError(path, f"column {col!r} has no matching 'q{extra[0]}' "
                                 f"(recording has {n} axes)", row=1, column=col)
        for k in range(1, n + 1):
            if k not in have:
                what = ("needs one torque column per axis" if required else
                        f"{kind}1..{kind}{n} must be all present or all absent")
                raise RecordingError(path, f"missing column '{kind}{k}': {what}",
                                     row=1, column=f"{kind}{k}")
    columns = []
    if "trajectory" in index:
        columns.append("trajectory")
    columns.append("t")
    for kind in ("q", "qd", "qdd", "tau"):
        if found[kind]:
            columns += [f"{kind}{k}" for k in range(1, n + 1)]
    if "fault" in index:
        columns.append("fault")
    return names, index, columns, n


def _locate_parse_error(path, text: str, names, index, columns) -> RecordingError:
    """Find the first bad cell with the csv module (slow path, only on failure)."""
    wanted = [(index[c], c) for c in columns]
    reader = csv.reader(io.StringIO(text))
    next(reader)
    for row in reader:
        if not row or not "".join(row).strip():
            continue
        line = reader.line_num
        if len(row) != len(names):
            return RecordingError(path, f"row has {len(row)} fields, header has "
                                  f"{len(names)}", row=line)
        for j, col in wanted:
            cell = row[j].strip()
            try:
                float(cell)
            except ValueError:
                what = "empty cell" if not cell else f"non-numeric value {cell!r}"
                return RecordingError(path, what, row=line, column=col)
    return RecordingError(path, "cannot parse the file as numeric CSV")


def _read_table(path: Path):
    try:
        with _open_text(path, "r") as fh:
            text = fh.read()
    except (OSError, EOFError, UnicodeDecodeError, zlib.error) as exc:
        reason = getattr(exc, "strerror", None) or str(exc) or type(exc).__name__
        raise RecordingError(path, f"cannot read: {reason}") from None
    header, _, body = text.partition("\n")
    if not header.strip():
        raise RecordingError(path, "empty file (no header)", row=1)
    names, index, columns, n = _parse_header(path, header)
    usecols = [index[c] for c in columns]
    if body.strip():
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                data = np.loadtxt(io.StringIO(body), delimiter=",", comments=None,
                                  usecols=usecols, dtype=np.float64, ndmin=2)
        except ValueError:
            raise _locate_parse_error(path, text, names, index, columns) from None
    else:
        data = np.empty((0, len(columns)), dtype=np.float64)
    return text, columns, data, n


def _check_integer(path, values, column, lines, low=None, high=None):
    bad = values != np.round(values)
    if low is not None:
        bad |= values < low
    if high is not None:
        bad |= values > high
    if bad.any():
        i = int(np.argmax(bad))
        rng = "" if low is None else f" in {low}..{high}"
        raise RecordingError(path, f"{column} must be an integer{rng}, got "
                             f"{values[i].item()!r}", row=lines(i), column=column)


def load_recording(path, *, n_axes=None, dt_tolerance=0.05, resample=False) -> Recording:
    """Read and validate a recording in the project's CSV layout.

    Parameters
    ----------
    path : str or Path
        CSV file, gzip-compressed when the name ends in ``.gz``. Line 1 is the header.
        Columns: ``trajectory`` (optional, default one trajectory with id 0), ``t``
        (s), ``q1..qN``, ``tau1..tauN``, optional ``qd1..qdN`` and ``qdd1..qddN``
        (all or none), optional ``fault`` (0 healthy, else the 1-based axis).
        Other columns are ignored.
    n_axes : int, optional
        Number of axes the caller expects; a different N is an error.
    dt_tolerance : float
        Inside a trajectory every step must satisfy
        ``|dt - median_dt| <= dt_tolerance * median_dt``, where ``median_dt`` is the
        median step over all trajectories of the file.
    resample : bool or float
        When True an irregular sampling is not an error: every trajectory is
        linearly interpolated (``np.interp``, per column) onto the uniform grid
        ``t0 + k * median_dt`` that fits inside its own time span; ``fault`` takes the
        value of the nearest original sample. A positive number is the grid's step
        instead of ``median_dt`` (a model's sample period).

    Returns
    -------
    Recording

    Raises
    ------
    RecordingError
        Naming the 1-based line and the column: missing or inconsistent columns,
        non-numeric or empty cells, NaN/inf, a trajectory id that reappears after
        another trajectory (rows not contiguous), non-increasing ``t`` inside a
        trajectory, irregular sampling, or an axis count different from ``n_axes``.
    """
    path = Path(path)
    text, columns, data, n = _read_table(path)
    lines = _Lines(text)
    if n_axes is not None and int(n_axes) != n:
        raise RecordingError(path, f"recording has {n} axes, model expects {n_axes}")
    if data.shape[0] == 0:
        raise RecordingError(path, "no data rows", row=2)
    finite = np.isfinite(data)
    if not finite.all():
        i, j = (int(v) for v in np.argwhere(~finite)[0])
        raise RecordingError(path, f"non-finite value {float(data[i, j])!r}", row=lines(i),
                             column=columns[j])
    col = {c: j for j, c in enumerate(columns)}

    def block(kind):
        if f"{kind}1" not in col:
            return None
        j = col[f"{kind}1"]
        return np.ascontiguousarray(data[:, j:j + n])

    if "trajectory" in col:
        traj_f = data[:, col["trajectory"]]
        _check_integer(path, traj_f, "trajectory", lines)
        trajectory = traj_f.astype(np.int64)
    else:
        trajectory = np.zeros(data.shape[0], dtype=np.int64)
    fault = None
    if "fault" in col:
        fault_f = data[:, col["fault"]]
        _check_integer(path, fault_f, "fault", lines, low=0, high=n)
        fault = fault_f.astype(np.int64)
    rec = Recording(t=np.ascontiguousarray(data[:, col["t"]]), q=block("q"),
                    tau=block("tau"), trajectory=trajectory, qd=block("qd"),
                    qdd=block("qdd"), fault=fault, source=str(path))
    return check_timeline(rec, dt_tolerance=dt_tolerance, resample=resample, row=lines)


def check_timeline(rec: Recording, *, dt_tolerance: float = 0.05,
                   resample: bool | float = False, row=None) -> Recording:
    """The timeline rules of :func:`load_recording` for a recording from any source.

    Contiguous trajectories, strictly increasing ``t`` inside each, and regular
    sampling (``|dt - median_dt| <= dt_tolerance * median_dt``) unless ``resample``,
    which linearly interpolates every trajectory onto ``t0 + k * median_dt`` (a
    positive number: onto ``t0 + k * resample``, a model's sample period). ``row``
    maps a 0-based row to the number named in errors (default: row + 1).

    Raises
    ------
    RecordingError
        As :func:`load_recording` does, naming ``rec.source``.
    """
    _check_timeline(rec.source, rec, row or (lambda i: i + 1), dt_tolerance, resample)
    if not resample:
        return rec
    return _resample(rec, None if resample is True else float(resample))


def _check_timeline(path, rec: Recording, lines, dt_tolerance, resample) -> None:
    segs = rec.segments()
    seen: dict[int, int] = {}
    for s in segs:
        tid = int(rec.trajectory[s.start])
        if tid in seen:
            raise RecordingError(
                path, f"trajectory {tid} reappears (first seen on line {seen[tid]}); "
                "the rows of a trajectory must be contiguous",
                row=lines(s.start), column="trajectory")
        seen[tid] = lines(s.start)
    dt = np.diff(rec.t)
    inside = np.diff(rec.trajectory) == 0
    bad = inside & ~(dt > 0)
    if bad.any():
        i = int(np.argmax(bad)) + 1
        raise RecordingError(path, f"t is not increasing inside trajectory "
                             f"{int(rec.trajectory[i])} ({float(rec.t[i - 1])!r} then "
                             f"{float(rec.t[i])!r})", row=lines(i), column="t")
    if not inside.any():
        return
    med = float(np.median(dt[inside]))
    off = inside & (np.abs(dt - med) > dt_tolerance * med)
    if off.any() and not resample:
        i = int(np.argmax(off)) + 1
        raise RecordingError(
            path, f"irregular sampling: step {dt[i - 1]:.6g} s differs from the median "
            f"step {med:.6g} s by more than {dt_tolerance:.0%} (give --resample, or "
            "resample=True in Python, to interpolate onto a uniform grid)",
            row=lines(i), column="t")


def median_dt(rec: Recording) -> float:
    """Median sampling step (s) over consecutive rows of the same trajectory."""
    inside = np.diff(rec.trajectory) == 0
    if not inside.any():
        raise RecordingError(rec.source, "no trajectory has two samples; the sampling "
                             "step is undefined")
    return float(np.median(np.diff(rec.t)[inside]))


def sample_period_mismatch(rec: Recording, dt: float,
                           dt_tolerance: float = 0.05) -> str | None:
    """Why ``rec`` cannot go through a model sampled every ``dt`` s: its median step
    differs from ``dt`` by more than ``dt_tolerance`` (the model's derivative stencil
    and metric windows count samples of ``dt``); None when it matches. Raises
    :class:`RecordingError` when no trajectory has two samples (no step at all)."""
    got = median_dt(rec)
    if abs(got - dt) <= dt_tolerance * dt:
        return None
    return (f"sampled every {1e3 * got:.4g} ms, the model at {1e3 * dt:.4g} ms: record "
            "at the model's rate, or give --resample to interpolate onto it")


def _resample(rec: Recording, dt: float | None = None) -> Recording:
    """Linear interpolation of every trajectory onto ``t0 + k * dt`` (None: the
    recording's median step)."""
    if dt is None:
        try:
            dt = median_dt(rec)
        except RecordingError:
            return rec
    elif not (math.isfinite(dt) and dt > 0):
        raise RecordingError(rec.source, f"resampling step must be positive, got {dt}")
    parts: dict[str, list] = {k: [] for k in ("t", "q", "tau", "qd", "qdd", "fault",
                                              "trajectory")}
    for s in rec.segments():
        t = rec.t[s]
        k = int(np.floor((t[-1] - t[0]) / dt * (1 + 1e-12) + 1e-9)) + 1
        grid = t[0] + dt * np.arange(k)
        parts["t"].append(grid)
        parts["trajectory"].append(np.full(k, rec.trajectory[s.start], np.int64))
        for name in ("q", "tau", "qd", "qdd"):
            a = getattr(rec, name)
            if a is not None:
                parts[name].append(np.column_stack(
                    [np.interp(grid, t, a[s, j]) for j in range(a.shape[1])]))
        if rec.fault is not None:
            nearest = np.clip(np.searchsorted(t, grid), 1, len(t) - 1)
            left = grid - t[nearest - 1] <= t[nearest] - grid
            idx = np.where(left, nearest - 1, nearest) if len(t) > 1 else np.zeros(k, int)
            parts["fault"].append(rec.fault[s][idx])

    def cat(name):
        return np.concatenate(parts[name]) if parts[name] else None

    return Recording(t=cat("t"), q=cat("q"), tau=cat("tau"), trajectory=cat("trajectory"),
                     qd=cat("qd"), qdd=cat("qdd"), fault=cat("fault"), source=rec.source)


def save_recording(rec: Recording, path) -> Path:
    """Write ``rec`` in the project's CSV layout (gzip when the name ends in ``.gz``).

    Columns are written as ``trajectory, t, q1..qN, [qd1..qdN], [qdd1..qddN],
    tau1..tauN, [fault]``; floats use Python's shortest round-trip ``repr`` so that
    :func:`load_recording` gives back bit-identical arrays. The gzip header carries
    no timestamp (same recording, same bytes). The file is written to a temporary
    name next to ``path`` and renamed into place.
    """
    path = Path(path)
    n = rec.n_axes
    header = ["trajectory", "t"] + [f"q{k}" for k in range(1, n + 1)]
    blocks = [rec.t[:, None], rec.q]
    fmts = ["%d", "%r"] + ["%r"] * n
    for name in ("qd", "qdd"):
        a = getattr(rec, name)
        if a is not None:
            header += [f"{name}{k}" for k in range(1, n + 1)]
            blocks.append(a)
            fmts += ["%r"] * n
    header += [f"tau{k}" for k in range(1, n + 1)]
    blocks.append(rec.tau)
    fmts += ["%r"] * n
    floats = np.hstack([np.asarray(b, dtype=np.float64) for b in blocks]).tolist()
    ints = [rec.trajectory.tolist()]
    if rec.fault is not None:
        header.append("fault")
        fmts.append("%d")
        ints.append(rec.fault.tolist())
    fmt = ",".join(fmts)
    if rec.fault is None:
        rows = [fmt % (tid, *vals) for tid, vals in zip(ints[0], floats)]
    else:
        rows = [fmt % (tid, *vals, f) for tid, vals, f in zip(ints[0], floats, ints[1])]
    payload = (",".join(header) + "\n" + "\n".join(rows) + ("\n" if rows else ""))
    data = payload.encode("utf-8")
    tmp = path.with_name(f".{path.name}.tmp{os.getpid()}")
    try:
        with open(tmp, "wb") as raw:
            if path.name.endswith(".gz"):
                with gzip.GzipFile(filename="", mode="wb", fileobj=raw, mtime=0,
                                   compresslevel=6) as gz:
                    gz.write(data)
            else:
                raw.write(data)
        os.replace(tmp, path)
    except OSError as exc:
        tmp.unlink(missing_ok=True)
        raise RecordingError(path, f"cannot write: {exc.strerror or exc}") from None
    return path
