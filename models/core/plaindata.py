"""Plain data: the one conversion of pwmp's values to what msgpack and JSON store.

The agent's wire payloads (:func:`pwmp.agent.wire.encode`), its alarm-state file
(:mod:`pwmp.agent.state`), the model file and the benchmarks' JSON all write values made
plain here. Only the standard library and numpy are imported.
"""

from __future__ import annotations

import dataclasses
import math
from enum import Enum
from typing import Any

import numpy as np

__all__ = ["plain", "state_dict"]


def plain(obj: Any, *, keep_nonfinite: bool = False) -> Any:
    """``obj`` as plain data: dicts (``str`` keys), lists, ``bool``, ``int``, ``float``,
    ``str``, ``None``.

    Tuples and numpy arrays become lists, numpy scalars Python scalars, enums their
    value, an object with a ``to_dict()`` what it returns, any other dataclass instance
    the dict of its fields (``to_dict`` first: an object's own description wins);
    everything is converted recursively. A NaN or infinite float becomes ``None``, so
    that JSON stays valid and both wire formats carry the same values, unless
    ``keep_nonfinite`` (the model file, whose msgpack stores them exactly). Anything
    else is returned as it is.
    """
    if isinstance(obj, dict):
        return {str(k): plain(v, keep_nonfinite=keep_nonfinite) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [plain(v, keep_nonfinite=keep_nonfinite) for v in obj]
    if isinstance(obj, np.ndarray):
        return plain(obj.tolist(), keep_nonfinite=keep_nonfinite)
    if isinstance(obj, Enum):
        return plain(obj.value, keep_nonfinite=keep_nonfinite)
    if isinstance(obj, (bool, np.bool_)):
        return bool(obj)
    if isinstance(obj, (int, np.integer)):
        return int(obj)
    if isinstance(obj, (float, np.floating)):
        f = float(obj)
        return f if keep_nonfinite or math.isfinite(f) else None
    if isinstance(obj, np.generic):
        return plain(obj.item(), keep_nonfinite=keep_nonfinite)
    if not isinstance(obj, type):
        to_dict = getattr(obj, "to_dict", None)
        if callable(to_dict):
            return plain(to_dict(), keep_nonfinite=keep_nonfinite)
        if dataclasses.is_dataclass(obj):
            return {f.name: plain(getattr(obj, f.name), keep_nonfinite=keep_nonfinite)
                    for f in dataclasses.fields(obj)}
    return obj


def state_dict(state: Any) -> dict:
    """One axis' alarm state (e.g. :class:`pwmp.models.core.alarms.AxisAlarmState`) as a
    plain dict: :func:`plain` of it, or ``{"state": str(state)}`` when that is not a
    dict (a pipeline whose states are plain values)."""
    d = plain(state)
    return d if isinstance(d, dict) else {"state": str(state)}
