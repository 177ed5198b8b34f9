"""Is there enough healthy data for the polynomials *and* for η? Said at fit time.

Eq. (2) sets η from the windowed metric M over healthy trajectories the polynomials
were not fitted on. With too few trajectories there is no holdout (η then comes from
the rows the polynomials absorbed, and its false-alarm rate is optimistic); with too
little calibration time M has too few independent windows for μ_M and μ_r to mean
anything. Each shortfall is one line naming what is missing, recorded in the model's
metadata (``data_warnings``), emitted as :class:`InsufficientDataWarning`, and printed
by ``pwmp fit`` and ``pwmp info``. Where η could not be set at all, the axis already
carries its calibration error.
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Mapping

#: trajectories from which a share is held out of the fit to calibrate η
MIN_TRAJECTORIES_HOLDOUT = 4
#: independent metric windows of calibration data per axis below which η is unreliable
MIN_CALIBRATION_WINDOWS = 20
#: seconds of healthy motion below which the fit itself is a sketch
MIN_FIT_SECONDS = 60.0


class InsufficientDataWarning(UserWarning):
    """The data supports the fit or η only weakly; the message says what to add."""


def data_warnings(training: Mapping, calibration: Mapping | None, *, dt: float,
                  window: int) -> list[str]:
    """Shortfalls of a fit's data, one sentence each (empty when there is enough).

    Parameters
    ----------
    training : ``{"n_trajectories", "n_samples"}`` of the rows the polynomials saw.
    calibration : the same for the held-out calibration rows, or None when η was
        calibrated on the training rows.
    dt : sample period (s); window : metric window in samples (eq. 1).
    """
    out = []
    n_traj = int(training["n_trajectories"])
    fit_s = int(training["n_samples"]) * dt
    if calibration is None:
        out.append(f"η was calibrated on the {n_traj} trajectory(ies) the polynomials "
                   f"were fitted on (fewer than {MIN_TRAJECTORIES_HOLDOUT} trajectories: "
                   "no holdout), so its false-alarm rate is optimistic: record at least "
                   f"{MIN_TRAJECTORIES_HOLDOUT} healthy trajectories")
        cal_rows = int(training["n_samples"])
    else:
        cal_rows = int(calibration["n_samples"])
    windows = cal_rows // max(window, 1)   # complete, non-overlapping windows
    if windows < MIN_CALIBRATION_WINDOWS:
        # rows with complete features (the stencil's edges of each trajectory excluded):
        # say how much more is missing, rounded up, never a target already "reached"
        more_s = math.ceil((MIN_CALIBRATION_WINDOWS * window - cal_rows) * dt * 10) / 10
        out.append(f"η rests on {cal_rows} rows ({cal_rows * dt:.2f} s) of calibration "
                   f"data with complete features, {windows} complete metric windows of "
                   f"{window} samples (fewer than {MIN_CALIBRATION_WINDOWS}): record at "
                   f"least {more_s:g} s more healthy motion for calibration")
    if fit_s < MIN_FIT_SECONDS:
        out.append(f"the polynomials were fitted on {fit_s:.1f} s of motion (less than "
                   f"{MIN_FIT_SECONDS:g} s): they may not cover the motions the robot "
                   "runs; record more healthy trajectories")
    return out


def warn_data(lines: list[str]) -> None:
    """Emit each line as an :class:`InsufficientDataWarning`."""
    for line in lines:
        warnings.warn(line, InsufficientDataWarning, stacklevel=3)
