"""``pwmp plot MODEL DATA -o FILE.png``: the paper's Figs. 6-11 for a recording.

Left column, per axis: the raw torque τ_a on the concatenated timeline (row · dt, as
``pwmp detect``) with the rows of the recording's ``fault`` column that carry a fault
on this axis shaded (Figs. 6-9). Right column, per axis: the windowed metric M of
eq. (1) with the threshold η of eq. (2) and the alarm intervals of
:func:`pwmp.models.core.pipeline.detect_recording` as bands (Figs. 10-11), and the
intervals an axis was not monitored (out of its training domain) hatched grey. matplotlib (Agg) is
imported inside :func:`run` only.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

from pwmp.cli._args import (add_alarm_arguments, add_recording_arguments, alarm_params,
                            load_data, positive_int)


def add_arguments(parser) -> None:
    parser.add_argument("model", metavar="MODEL", help="model file (from `pwmp fit`)")
    parser.add_argument("data", metavar="DATA", help="recording (CSV[.gz]), same axes")
    add_recording_arguments(parser)
    parser.add_argument("-o", "--output", required=True, metavar="FILE.png",
                        help="image to write (PNG)")
    add_alarm_arguments(parser)
    parser.add_argument("--max-points", type=positive_int, default=20000, metavar="N",
                        help="decimate each curve to about N points (default 20000)")
    parser.add_argument("--title", help="figure title (default: the data and model)")


def _spans(mask: np.ndarray) -> list[tuple[int, int]]:
    """[start, stop) runs of True in a boolean row mask."""
    m = np.concatenate([[False], np.asarray(mask, dtype=bool), [False]])
    d = np.flatnonzero(np.diff(m.astype(np.int8)))
    return list(zip(d[::2].tolist(), d[1::2].tolist()))


def render(model, rec, report, M, rows, path, *, max_points=20000, title=None):
    """Draw and save the figure (matplotlib's Agg backend)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from pwmp.models.core.calibration import axis_eta

    dt = model.features.dt
    t_rows = np.arange(rec.n_samples) * dt
    step = max(1, rec.n_samples // max_points)
    n = len(model.axes)   # the axes the model holds (a fit of --axes: those only)
    fig, ax = plt.subplots(n, 2, figsize=(14, 2.2 * n + 1), sharex=True, squeeze=False)
    for k, a in enumerate(model.axes):
        i = a.axis - 1
        left, right = ax[k, 0], ax[k, 1]
        left.plot(t_rows[::step], rec.tau[::step, i], lw=0.5, color="tab:blue")
        left.set_ylabel(f"τ{a.axis}")
        if rec.fault is not None:
            for s, e in _spans(rec.fault == a.axis):
                left.axvspan(s * dt, e * dt, color="tab:red", alpha=0.2, lw=0)
                right.axvspan(s * dt, e * dt, color="tab:red", alpha=0.08, lw=0)
        mstep = max(1, rows.size // max_points)
        right.plot(rows[::mstep] * dt, M[::mstep, i], lw=0.7, color="tab:green",
                   label="M")
        eta = axis_eta(a)
        if np.isfinite(eta):
            right.axhline(eta, color="k", ls="--", lw=0.8, label=f"η = {eta:.3g}")
        else:
            right.text(0.5, 0.5, "not monitored (no polynomial, no η)",
                       transform=right.transAxes, ha="center", va="center", fontsize=8)
        for iv in report.get("not_monitored_intervals", ()):
            if iv["axis"] == a.axis:   # out of the training domain: not watched
                right.axvspan(iv["start"] * dt, (iv["end"] + 1) * dt, color="0.5",
                              alpha=0.3, lw=0, hatch="//")
        for iv in report["alarms"]:
            if iv["axis"] == a.axis:
                right.axvspan(iv["start"] * dt, (iv["end"] + 1) * dt, color="tab:orange",
                              alpha=0.35, lw=0)
        metric = a.calibration.metric
        right.set_ylabel(f"M{a.axis} ({'?' if metric is None else metric.name})")
        right.legend(loc="upper right", fontsize=7)
    ax[0, 0].set_title("torque (fault rows shaded red)")
    ax[0, 1].set_title("windowed metric M, η (eq. 2), alarms shaded orange, "
                       "not monitored (out of domain) grey")
    ax[-1, 0].set_xlabel("t (s, concatenated timeline)")
    ax[-1, 1].set_xlabel("t (s, concatenated timeline)")
    fig.suptitle(title or "", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def run(args) -> int:
    from pwmp.models.core.pipeline import detect_recording
    from pwmp.models.core.errors import PwmpError
    from pwmp.models.core.modelfile import load_model

    out = Path(args.output)
    if out.suffix.lower() != ".png":
        raise PwmpError(f"{out}: the output must be a .png file")
    if not out.parent.is_dir():
        raise PwmpError(f"cannot write {out}: directory {out.parent} does not exist")
    model = load_model(args.model)
    rec = load_data(args, n_axes=model.n_axes, dt=model.features.dt)
    params = alarm_params(args)
    report, M, _ratio, rows = detect_recording(model, rec, params)
    title = args.title or f"{Path(args.data).name} — model {model.model_id}"
    try:
        render(model, rec, report, M, rows, out, max_points=args.max_points, title=title)
    except OSError as exc:
        raise PwmpError(f"cannot write {out}: {exc.strerror or exc}") from None
    print(f"{len(report['alarms'])} alarm interval(s); figure written to {out}",
          file=sys.stderr)
    print(out)
    return 0
