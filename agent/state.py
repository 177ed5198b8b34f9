"""Persisted alarm state: the per-axis alarm states of every robot in one file.

Latched and active alarms must survive an agent restart (a crash, a SIGKILL, a host
reboot): the operator has not seen them go away. The agent writes the current states
after every alarm transition and restores them on start (``agent.state_file``).

Writing is atomic: the document goes to a temporary file in the same folder, which is
flushed and ``fsync``-ed, then ``os.replace``-d over the old file, and the folder is
``fsync``-ed so the rename itself is durable. A reader therefore sees either the old
or the new document, never a torn one, whatever moment the process is killed.

A state file that cannot be used (missing, truncated, foreign, another version, other
axis count) raises :class:`StateFileError` with a reason; the agent logs it, counts
it and starts with fresh states — a bad state file never keeps the agent down.

File format (JSON, human-readable for the operator)::

    {"format": "pwmp-agent-state", "v": 1, "saved_at": <unix s>,
     "robots": {"<prefix>/<name>": {"model_id": "...", "n_axes": N,
                                     "axes": [{"condition": "active", "acked": false,
                                               "latched": false, "severity": 2,
                                               "since": null, "active_since": 12.3,
                                               "peak_ratio": 2.1}, ...],
                                     "warmup": {"tracker": "<digest>", "N": ...,
                                                "b": ..., "n_rows": ...}}}}

``warmup`` (a model that tracks the drives' warm-up only) is the estimate of
:meth:`pwmp.models.core.warmup.WarmupTracker.snapshot`: restored at start when the
model's tracker is the same, forgotten over the time the agent was down
(:meth:`~pwmp.models.core.warmup.WarmupTracker.resume`). Readers of version 1 without
it ignore the key.
"""

from __future__ import annotations

import json
import math
import os
import tempfile
import time
from pathlib import Path
from pwmp.models.core.errors import PwmpError
from pwmp.models.core.plaindata import state_dict

FORMAT = "pwmp-agent-state"
VERSION = 1
MAX_STATE_BYTES = 1 << 20
"""A state file is a few hundred bytes a robot; anything larger is not ours."""


class StateFileError(PwmpError):
    """A persisted alarm-state file that cannot be used, with the reason."""

    def __init__(self, path, reason: str):
        self.path, self.reason = str(path), reason
        super().__init__(f"{path}: alarm state not restored ({reason})")


# --------------------------------------------------------------------------- capture


def capture_states(pipeline) -> list[dict]:
    """The pipeline's per-axis states as plain dicts
    (:func:`pwmp.models.core.plaindata.state_dict`)."""
    return [state_dict(state) for state in pipeline.states]


def _axis_state(d: dict):
    """``pwmp.models.core.detector.AxisAlarmState`` from its plain dict; StateFileError-free
    callers wrap the ValueError/TypeError/KeyError this may raise."""
    from pwmp.models.core.detector import AxisAlarmState, Condition, Severity

    def opt_float(name):
        v = d.get(name)
        if v is None:
            return None
        if isinstance(v, bool) or not isinstance(v, int | float):
            raise TypeError(f"{name} must be a number or null")
        return float(v)

    for name in ("acked", "latched"):
        if not isinstance(d.get(name), bool):
            raise TypeError(f"{name} must be a boolean")
    sev = d.get("severity")
    if isinstance(sev, bool) or not isinstance(sev, int):
        raise TypeError("severity must be an integer")
    return AxisAlarmState(condition=Condition(d["condition"]), acked=d["acked"],
                          latched=d["latched"], severity=Severity(sev),
                          since=opt_float("since"),
                          active_since=opt_float("active_since"),
                          peak_ratio=opt_float("peak_ratio"))


def restore_states(pipeline, axes: list[dict], where: str = "<state>") -> None:
    """Put persisted states back into ``pipeline`` (all axes or none).

    A pipeline with ``restore_states(list_of_dicts)`` does it itself; an
    ``pwmp.models.core.pipeline.RobotPipeline`` gets ``AxisAlarmState`` objects into its detector
    (whose model decides which axes are unmonitored: :meth:`Detector.set_states`).
    """
    if not isinstance(axes, list) or not all(isinstance(a, dict) for a in axes):
        raise StateFileError(where, "axis states must be a list of maps")
    if len(axes) != int(pipeline.n_axes):
        raise StateFileError(where, f"{len(axes)} axes saved, the model has "
                             f"{pipeline.n_axes}")
    if hasattr(pipeline, "restore_states"):
        pipeline.restore_states(axes)
        return
    detector = getattr(pipeline, "detector", None)
    if detector is None or not hasattr(detector, "_states"):
        raise StateFileError(where, f"{type(pipeline).__name__} cannot restore states")
    try:
        states = [_axis_state(d) for d in axes]
    except (KeyError, TypeError, ValueError) as exc:
        raise StateFileError(where, f"bad axis state ({type(exc).__name__}: {exc})") \
            from None
    setter = getattr(detector, "set_states", None)
    if setter is not None:      # pwmp.models.core.detector.Detector: keeps its unmonitored axes
        setter(states)
    else:
        detector._states = states


# --------------------------------------------------------------------------- file


def loads_state(data: bytes, where: str = "<state>") -> dict[str, dict]:
    """Parse a state document; returns ``{robot_key: {"model_id", "n_axes", "axes",
    "warmup", "saved_at"}}`` (``warmup`` None when not saved, checked by the pipeline
    that resumes it; ``saved_at`` the document's, None when missing or not a finite
    number).

    Raises
    ------
    StateFileError
        Naming what is wrong (never another exception type).
    """
    if len(data) > MAX_STATE_BYTES:
        raise StateFileError(where, f"{len(data)} bytes is larger than any state file")
    try:
        doc = json.loads(data)
    except (ValueError, UnicodeDecodeError, RecursionError) as exc:
        raise StateFileError(where, f"not JSON or truncated ({type(exc).__name__})") \
            from None
    if not isinstance(doc, dict) or doc.get("format") != FORMAT:
        raise StateFileError(where, "not a pwmp agent state file (format marker)")
    if doc.get("v") != VERSION:
        raise StateFileError(where, f"version {doc.get('v')!r}, this agent reads "
                             f"{VERSION}")
    robots = doc.get("robots")
    if not isinstance(robots, dict):
        raise StateFileError(where, "'robots' must be a map")
    saved_at = doc.get("saved_at")      # a number that is a time, or unknown (None)
    try:
        saved_at = (float(saved_at) if isinstance(saved_at, int | float)
                    and not isinstance(saved_at, bool) else None)
    except OverflowError:               # an integer beyond any float
        saved_at = None
    if saved_at is not None and not math.isfinite(saved_at):
        saved_at = None
    out = {}
    for key, entry in robots.items():
        if not isinstance(entry, dict) or not isinstance(entry.get("axes"), list) \
                or not all(isinstance(a, dict) for a in entry["axes"]):
            raise StateFileError(where, f"robot {key!r}: 'axes' must be a list of maps")
        out[str(key)] = {"model_id": str(entry.get("model_id", "")),
                         "n_axes": len(entry["axes"]), "axes": entry["axes"],
                         "warmup": entry.get("warmup"), "saved_at": saved_at}
    return out


def dumps_state(robots: dict[str, dict]) -> bytes:
    doc = {"format": FORMAT, "v": VERSION, "saved_at": time.time(), "robots": robots}
    return json.dumps(doc, indent=1, allow_nan=False).encode()


def load_state(path: str | Path) -> dict[str, dict]:
    """Read a state file; a missing file is an empty state (first start)."""
    path = Path(path)
    try:
        with path.open("rb") as f:
            data = f.read(MAX_STATE_BYTES + 1)
    except FileNotFoundError:
        return {}
    except OSError as exc:
        raise StateFileError(path, exc.strerror or str(exc)) from None
    return loads_state(data, str(path))


def save_state(path: str | Path, robots: dict[str, dict]) -> None:
    """Write atomically: temp file in the same folder, fsync, ``os.replace``, fsync
    of the folder."""
    path = Path(path)
    data = dumps_state(robots)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except OSError:
            pass
        raise
    try:
        dfd = os.open(path.parent, os.O_RDONLY)
    except OSError:
        return                      # some platforms cannot open folders: rename is done
    try:
        os.fsync(dfd)
    finally:
        os.close(dfd)
