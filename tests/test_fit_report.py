"""What the fit summary, ``pwmp info`` and the model file say about coverage (issue 12)."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

from pwmp.cli.fit import format_summary
from pwmp.cli.info import describe, format_info
from pwmp.models.core.modelfile import load_model, loads, dumps

DATA = Path(__file__).parent / "data"


def _under_covered(model_file):
    """The session model with axis 2 leaving 59 % of its rows unexplained after the
    coverage rule tried three th (as the real cobot's axes 2-5 did at th 0.3)."""
    model = load_model(model_file)
    a = model.axes[1]
    a.fit = replace(a.fit, remaining=round(0.59 * a.fit.n_train), coverage_target=0.95,
                    th_steps=((0.3, 0.41), (0.45, 0.38), (0.675, 0.36)))
    return model


def test_summary_warns_loudly_and_says_where_the_trajectories_went(model_file):
    model = load_model(model_file)
    plain = format_summary(model)
    assert "WARNING" not in plain and "expl %" in plain
    tr, cal = model.metadata["training"], model.metadata["calibration_data"]
    assert (f"trajectories: {tr['n_trajectories']} to the polynomial fit" in plain
            and f"{cal['n_trajectories']} to η" in plain)
    text = format_summary(_under_covered(model_file))
    warn = [ln for ln in text.splitlines() if ln.startswith("WARNING")]
    assert len(warn) == 1 and "axis 2 explains only 41.0 %" in warn[0]
    assert "th 0.3 explains 41.0 %, th 0.45 explains 38.0 %" in text


def test_info_reports_the_share_and_the_steps_text_and_json(model_file):
    model = _under_covered(model_file)
    info = describe(model)
    ax2 = info["axes"][1]
    assert abs(ax2["explained_share"] - 0.41) < 1e-3
    assert ax2["th_steps"][0] == [0.3, 0.41] and ax2["coverage_warning"]
    assert info["axes"][0]["coverage_warning"] is None
    json.dumps(info)  # plain data
    text = format_info(info)
    assert "WARNING: axis 2 explains only 41.0 %" in text
    assert "coverage rule raised th: 0.3 explains 41.0 %" in text


def test_the_record_survives_the_model_file(model_file):
    model = _under_covered(model_file)
    back = loads(dumps(model)[0])
    assert back.axes[1].fit == model.axes[1].fit
    assert back.model_id == model.model_id  # fit records stay out of the id


def test_a_schema_1_file_still_loads_and_describes():
    old = load_model(DATA / "model_schema1.pwmp")
    info = describe(old)
    assert all(a["th_steps"] == [] and a["coverage_target"] is None
               for a in info["axes"])
    assert "expl %" in format_info(info) and format_summary(old)
