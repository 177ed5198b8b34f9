"""One root exception for the project; each subclass formats its own message."""

from __future__ import annotations

import math
from typing import Any


class PwmpError(Exception):
    """Root of every error pwmp raises on bad input."""


class RecordingError(PwmpError):
    """A recording file that cannot be used, naming the row and column at fault.

    ``row`` is the 1-based line number in the file (the header is line 1), ``column``
    the header name; either may be ``None`` when the problem is not local.
    """

    def __init__(self, path, reason: str, *, row: int | None = None,
                 column: str | None = None):
        self.path, self.reason, self.row, self.column = str(path), reason, row, column
        where = []
        if row is not None:
            where.append(f"line {row}")
        if column is not None:
            where.append(f"column {column!r}")
        loc = f" ({', '.join(where)})" if where else ""
        super().__init__(f"{path}{loc}: {reason}")


class ModelFileError(PwmpError):
    """A model file that is corrupted, truncated, foreign or of another schema version."""

    def __init__(self, path, reason: str):
        self.path, self.reason = str(path), reason
        super().__init__(f"{path}: not a usable pwmp model ({reason})")


class NotFittedError(PwmpError, ValueError):
    """A post-fit method was called on an estimator that has not been fitted."""


def check_is_fitted(estimator, attribute: str) -> None:
    """Raise :class:`NotFittedError` unless ``estimator`` has the learned ``attribute``."""
    if not hasattr(estimator, attribute):
        raise NotFittedError(
            f"{type(estimator).__name__} is not fitted yet: call fit() first"
        )


def finite_float(name: str, value: Any, error: type[PwmpError] = PwmpError) -> float:
    """``float(value)``; ``error`` naming ``name`` unless ``value`` is a finite number."""
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise error(f"{name} must be a number, got {value!r}") from None
    if not math.isfinite(v):
        raise error(f"{name} must be finite, got {value!r}")
    return v
