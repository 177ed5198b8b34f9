"""Vendor logs: CSV or parquet with named columns, mapped onto ``t, q, qd, tau``.

A :class:`ColumnMap` says which columns hold what, written as flags::

    t=timestamp:scale=1e-3,q=actual_q_*,qd=actual_qd_*,
    tau=actual_current_*:gains=10.0,10.7,…        (one argument, no spaces)

or as a TOML file with the same keys (``t``, ``t_scale``, ``q``, ``qd``, ``tau``,
``gains``, ``trajectory``). ``*`` in a pattern stands for the joint: with ``joints``
it is replaced by each joint name in axis order; without, every match must end in an
integer and the axes follow those integers. ``tau`` may hold motor currents: each
column is multiplied by its axis' ``gains`` entry (τ = kᵢ·iᵢ, gains in axis order, or
one for all). ``t`` is multiplied by ``scale`` (e.g. 1e-3 for milliseconds, 1e-9 for
nanoseconds) and made relative to the first row.

The rest is :func:`pwmp.models.io.timeline.build_recording`: gaps split trajectories,
irregular stamps are refused, or with ``resample`` linearly interpolated onto the grid
``t0 + k·median_dt`` (``np.interp`` per column, no extrapolation).
"""

from __future__ import annotations

import csv
import gzip
import io
import re
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

import numpy as np

from pwmp.models.core.errors import PwmpError, RecordingError
from pwmp.models.core.recording import Recording
from pwmp.models.io.timeline import DT_TOLERANCE, GAP_STEPS, build_recording


class ColumnMapError(PwmpError):
    """A column mapping that cannot be used."""

    def __init__(self, spec: str, reason: str):
        super().__init__(f"column map {spec!r}: {reason}")


_KEYS = ("t", "q", "qd", "tau", "trajectory")


@dataclass(frozen=True)
class ColumnMap:
    """Which columns hold ``t`` (scaled by ``t_scale``), ``q``, ``qd`` (optional),
    ``tau`` (scaled by ``gains``) and ``trajectory`` (optional)."""

    q: str
    tau: str
    t: str = "t"
    qd: str | None = None
    t_scale: float = 1.0
    gains: tuple[float, ...] | None = None
    trajectory: str | None = None

    @classmethod
    def parse(cls, spec: str) -> ColumnMap:
        """From the flag form (see the module) or the path of a TOML file."""
        if spec.endswith(".toml") and Path(spec).is_file():
            try:
                data = tomllib.loads(Path(spec).read_text(encoding="utf-8"))
            except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError) as exc:
                raise ColumnMapError(spec, f"cannot read: {exc}") from None
            return cls._from(spec, data)
        data: dict = {}
        last = None
        for item in (p.strip() for p in spec.split(",")):
            if "=" not in item.split(":", 1)[0]:
                if last == "gains" and item:   # the comma list of gains goes on
                    data["gains"].append(item)
                    continue
                raise ColumnMapError(spec, f"{item!r} is not KEY=COLUMN")
            key, _, rest = item.partition("=")
            key = key.strip()
            column, *options = rest.split(":")
            data[key] = column.strip()
            last = key
            for opt in options:
                name, _, value = opt.partition("=")
                if key == "tau" and name == "gains":
                    data["gains"] = [value]
                    last = "gains"
                elif key == "t" and name == "scale":
                    data["t_scale"] = value
                else:
                    raise ColumnMapError(spec, f"unknown option {opt!r} of {key!r} "
                                         "(t takes scale=, tau takes gains=)")
        return cls._from(spec, data)

    @classmethod
    def _from(cls, spec: str, data: dict) -> ColumnMap:
        unknown = sorted(set(data) - set(_KEYS) - {"t_scale", "gains"})
        if unknown:
            raise ColumnMapError(spec, f"unknown key {unknown[0]!r}; keys are "
                                 f"{', '.join(_KEYS)}, t_scale, gains")
        for key in ("q", "tau"):
            if not data.get(key):
                raise ColumnMapError(spec, f"{key}=PATTERN is required")
        try:
            scale = float(data.get("t_scale", 1.0))
            gains = None if data.get("gains") is None else tuple(
                float(g) for g in data["gains"])
        except (TypeError, ValueError) as exc:
            raise ColumnMapError(spec, f"not a number: {exc}") from None
        if not (np.isfinite(scale) and scale > 0):
            raise ColumnMapError(spec, f"t scale must be > 0, got {scale!r}")
        if gains is not None and not (gains and np.isfinite(gains).all()):
            raise ColumnMapError(spec, "gains must be finite numbers")
        for key in ("q", "qd", "tau"):
            if data.get(key) is not None and str(data[key]).count("*") != 1:
                raise ColumnMapError(spec, f"{key} pattern {data[key]!r} needs one '*' "
                                     "(the joint)")
        return cls(q=str(data["q"]), tau=str(data["tau"]), t=str(data.get("t", "t")),
                   qd=None if data.get("qd") is None else str(data["qd"]),
                   t_scale=scale, gains=gains,
                   trajectory=None if data.get("trajectory") is None
                   else str(data["trajectory"]))

    def columns(self, header: Sequence[str], joints: Sequence[str] | None,
                source: str) -> dict[str, list[str]]:
        """``{"q": [col…], "qd": […], "tau": […]}`` in axis order for ``header``."""
        out: dict[str, list[str]] = {}
        have = set(header)
        for key in ("q", "qd", "tau"):
            pattern = getattr(self, key)
            if pattern is None:
                continue
            if joints is not None:
                cols = [pattern.replace("*", j) for j in joints]
                missing = [c for c in cols if c not in have]
                if missing:
                    raise RecordingError(source, f"no column {missing[0]!r} for {key} "
                                         f"(pattern {pattern!r})", row=1,
                                         column=missing[0])
            else:
                head, tail = pattern.split("*")
                rx = re.compile(re.escape(head) + r"(.+)" + re.escape(tail) + "$")
                found = [(m.group(1), c) for c in header if (m := rx.match(c))]
                if not found:
                    raise RecordingError(source, f"no column matches {key} pattern "
                                         f"{pattern!r}", row=1)
                named = [j for j, _ in found if not j.isdigit()]
                if named:
                    raise RecordingError(source, f"{key} columns name joints ("
                                         f"{named[0]!r}…): give the joint names "
                                         "(--joints) to fix the axis order", row=1)
                cols = [c for _, c in sorted(found, key=lambda jc: int(jc[0]))]
            out[key] = cols
        n = len(out["q"])
        for key, cols in out.items():
            if len(cols) != n:
                raise RecordingError(source, f"{len(cols)} {key} columns for {n} q "
                                     "columns", row=1)
        if self.gains is not None and len(self.gains) not in (1, n):
            raise RecordingError(source, f"{len(self.gains)} gains for {n} joints "
                                 "(give one per joint, or one for all)")
        return out


# --------------------------------------------------------------------------- reading


def _read_csv(path: Path, wanted: list[str] | None) -> tuple[list[str], dict]:
    """Header and the ``wanted`` columns as float arrays (None: header only)."""
    opener = gzip.open if path.name.endswith(".gz") else open
    try:
        with opener(path, "rt", encoding="utf-8", newline="") as fh:
            text = fh.read()
    except (OSError, EOFError, UnicodeDecodeError) as exc:
        raise RecordingError(path, f"cannot read: {exc}") from None
    first = text.split("\n", 1)[0]
    delim = max(",;\t", key=first.count)
    reader = csv.reader(io.StringIO(text), delimiter=delim)
    header = [h.strip() for h in next(reader, [])]
    if not any(header):
        raise RecordingError(path, "empty file (no header)", row=1)
    if wanted is None:
        return header, {}
    index = {name: j for j, name in enumerate(header)}
    cols = {name: [] for name in wanted}
    lines = []
    for row in reader:
        if not row or not "".join(row).strip():
            continue
        lines.append(reader.line_num)
        if len(row) != len(header):
            raise RecordingError(path, f"row has {len(row)} fields, header has "
                                 f"{len(header)}", row=reader.line_num)
        for name in wanted:
            cell = row[index[name]].strip()
            try:
                cols[name].append(float(cell))
            except ValueError:
                what = "empty cell" if not cell else f"non-numeric value {cell!r}"
                raise RecordingError(path, what, row=reader.line_num,
                                     column=name) from None
    out = {k: np.asarray(v, dtype=np.float64) for k, v in cols.items()}
    return header, _finite(path, out, lambda i: lines[i])


def _finite(path, cols: dict, line) -> dict:
    """``cols``, unless a value is NaN/inf: then the error names its line (CSV) or
    row (parquet, ``line`` None) and the file's column."""
    for name, a in cols.items():
        bad = ~np.isfinite(a)
        if bad.any():
            i = int(np.argmax(bad))
            if line is None:
                raise RecordingError(path, f"non-finite value {float(a[i])!r} in row "
                                     f"{i + 1}", column=name)
            raise RecordingError(path, f"non-finite value {float(a[i])!r}",
                                 row=line(i), column=name)
    return cols


def _read_parquet(path: Path, wanted: list[str] | None) -> tuple[list[str], dict]:
    try:
        import pyarrow.parquet as pq
    except ImportError:
        raise RecordingError(path, "reading parquet needs pyarrow "
                             "(pip install 'pwmp[logs]')") from None
    try:
        pf = pq.ParquetFile(path)
        header = list(pf.schema_arrow.names)
        if wanted is None:
            return header, {}
        table = pf.read(columns=wanted)
    except (OSError, ValueError) as exc:    # pyarrow's errors derive from these
        raise RecordingError(path, f"cannot read as parquet: {exc}") from None
    out = {}
    for name in wanted:
        try:
            out[name] = table.column(name).to_numpy().astype(np.float64)
        except (TypeError, ValueError) as exc:
            raise RecordingError(path, f"column is not numeric: {exc}",
                                 column=name) from None
    return header, _finite(path, out, None)


def is_table(path: str | Path) -> bool:
    """A parquet file, or a CSV (the project's own layout is a CSV too)."""
    name = Path(path).name
    return name.endswith((".parquet", ".csv", ".csv.gz", ".tsv"))


def load_table(path: str | Path, cmap: ColumnMap, joints: Sequence[str] | None = None,
               *, n_axes: int | None = None, dt_tolerance: float = DT_TOLERANCE,
               resample: bool = False, gap: float | None = GAP_STEPS) -> Recording:
    """A vendor CSV or parquet log through ``cmap`` (see the module).

    Raises
    ------
    RecordingError
        One line naming the file, the line (CSV) and the column: a column the map
        names but the file lacks, a non-numeric or non-finite cell, a gain count other
        than the joints', or a timeline rule.
    """
    path = Path(path)
    read = _read_parquet if path.name.endswith(".parquet") else _read_csv
    header, _ = read(path, None)
    cols = cmap.columns(header, joints, str(path))
    for name in filter(None, (cmap.t, cmap.trajectory)):
        if name not in header:
            raise RecordingError(path, f"no column {name!r}", row=1, column=name)
    wanted = [cmap.t, *(c for cs in cols.values() for c in cs)]
    if cmap.trajectory:
        wanted.append(cmap.trajectory)
    _, data = read(path, list(dict.fromkeys(wanted)))

    def block(key):
        if key not in cols:
            return None
        return np.column_stack([data[c] for c in cols[key]])

    raw_t = data[cmap.t]     # relative before scaling: an epoch in ms/ns keeps its digits
    t = (raw_t - raw_t[0]) * cmap.t_scale if raw_t.shape[0] else raw_t
    tau = block("tau")
    if cmap.gains is not None:
        tau = tau * np.asarray(cmap.gains)
    trajectory = None
    if cmap.trajectory:
        traj = data[cmap.trajectory]
        if not (np.isfinite(traj).all() and (traj == np.round(traj)).all()):
            raise RecordingError(path, "trajectory ids must be integers",
                                 column=cmap.trajectory)
        trajectory = traj.astype(np.int64)
    return build_recording(t, block("q"), tau, block("qd"), source=str(path),
                           trajectory=trajectory, n_axes=n_axes,
                           dt_tolerance=dt_tolerance, resample=resample, gap=gap)
