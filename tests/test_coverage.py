"""The coverage rule of issue 12 (pwmp.models.fit.coverage): report, raise th, store."""

from __future__ import annotations

import pytest

from pwmp.models.core.errors import PwmpError
from pwmp.models.core.records import FitInfo
from pwmp.models.fit.coverage import (COVERAGE_TARGET, CoverageRule, coverage_warning,
                                      next_th, under_covered)


def _info(left: int, n: int = 1000, **kw) -> FitInfo:
    return FitInfo(remaining=left, n_train=n, **kw)


def test_explained_share_is_one_minus_remaining_over_rows():
    assert _info(250).explained_share == pytest.approx(0.75)
    assert FitInfo().explained_share is None          # older files: unknown
    assert FitInfo(remaining=5, n_train=0).explained_share is None


def test_next_th_steps_until_the_target_or_the_cap():
    assert next_th(0.3, 0.41, 0.95) == pytest.approx(0.45)
    assert next_th(0.3, 0.96, 0.95) is None            # covered
    assert next_th(0.3, None, 0.95) is None            # the fit did not say
    assert next_th(1.2, 0.5, 0.95, step=1.5, max_th=1.5) is None   # 1.8 > cap
    assert next_th(1.0, 0.5, 0.95, step=1.5, max_th=1.5) == pytest.approx(1.5)


def test_rule_refits_stepwise_and_keeps_the_best_covering_fit():
    shares = {0.45: 0.80, 0.675: 0.97}
    asked = []

    def refit(th):
        asked.append(th)
        return ("ps", 1.0, _info(round(1000 * (1 - shares[round(th, 3)]))))

    (ps, _, info), th = CoverageRule().apply(0.3, ("ps0", 1.0, _info(590)), refit)
    assert asked == pytest.approx([0.45, 0.675])      # stops once covered
    assert th == pytest.approx(0.675) and ps == "ps"
    assert info.explained_share == pytest.approx(0.97)
    assert [t for t, _ in info.th_steps] == pytest.approx([0.3, 0.45, 0.675])
    assert info.th_steps[0][1] == pytest.approx(0.41)
    assert info.coverage_target == COVERAGE_TARGET and not under_covered(info)


def test_rule_stops_after_max_steps_and_keeps_the_better_of_worse_refits():
    calls = []

    def refit(th):  # every larger th explains less than the first fit
        calls.append(th)
        return ("worse", 1.0, _info(900))

    (ps, _, info), th = CoverageRule(max_steps=2).apply(0.3, ("first", 1.0, _info(500)),
                                                        refit)
    assert len(calls) == 2 and ps == "first" and th == 0.3
    assert len(info.th_steps) == 3 and under_covered(info)


def test_rule_off_and_covered_axes_are_not_refitted():
    def refit(th):
        raise AssertionError("refitted")

    (_, _, info), th = CoverageRule(target=0.0).apply(0.3, (None, 1.0, _info(600)),
                                                      refit)
    assert th == 0.3 and info.th_steps == () and info.coverage_target == 0.0
    assert under_covered(info)                         # still reported
    (_, _, info), _ = CoverageRule().apply(0.3, (None, 1.0, _info(10)), refit)
    assert info.th_steps == () and not under_covered(info)


def test_bad_rule_parameters_are_refused():
    for kw in ({"target": 1.5}, {"step": 1.0}, {"max_th": 0.0}):
        with pytest.raises(PwmpError):
            CoverageRule(**kw)


def test_warning_names_the_share_the_target_and_the_steps():
    info = _info(590, coverage_target=0.95, th_steps=((0.3, 0.41), (0.45, 0.5)))
    line = coverage_warning(2, info, 0.45)
    assert "axis 2 explains only 41.0 %" in line and "target 95 %" in line
    assert "0.3 -> 0.45" in line and "\n" not in line
    assert coverage_warning(2, _info(10), 0.3) is None


def test_new_fit_fields_round_trip_and_are_absent_when_unset():
    info = _info(590, coverage_target=0.95, th_steps=((0.3, 0.41), (0.45, 0.97)),
                 n_models_fitted=8)
    d = info.to_dict()
    assert d["th_steps"] == [[0.3, 0.41], [0.45, 0.97]]
    assert FitInfo.from_dict(d) == info
    plain = _info(3).to_dict()  # written as files before issue 12 were
    assert not {"coverage_target", "th_steps", "n_models_fitted"} & set(plain)
    assert FitInfo.from_dict(plain) == _info(3)


def test_fit_model_raises_th_of_an_under_covered_axis_and_stores_it():
    """A real (small) fit: axis 1 at th 0.02 leaves rows unexplained; the rule refits
    it with a larger th, the final th is the fit configuration's, the steps are kept."""
    from pwmp.models.core.records import fitted_th
    from pwmp.models.fit.fitting import FitConfig, fit_model
    from pwmp.models.sim.simulate import simulate

    rec = simulate(4, 6.0, seed=2)
    off = fit_model(rec, FitConfig(th=0.02, degree=2, axes=[1], jobs=1,
                                   coverage_target=0.0))
    seen = []
    on = fit_model(rec, FitConfig(th=0.02, degree=2, axes=[1], jobs=1,
                                  coverage_target=0.99),
                   progress=lambda axis, r: seen.append((axis, r is None)))
    before, after = off.axes[0].fit, on.axes[0].fit
    assert before.explained_share < 0.99 and before.th_steps == ()
    assert after.th_steps[0] == (0.02, before.explained_share)
    assert after.explained_share >= before.explained_share
    th = fitted_th(on, 1)
    assert th > 0.02 and th in [t for t, _ in after.th_steps]
    assert on.metadata["fit_config"]["th"][0] == th       # stored once, per axis
    assert on.metadata["fit_config"]["th"][1:] == [0.02, 0.02, 0.02]
    # the refits show progress too: one "done" per fit of the axis (the first + steps)
    assert [a for a, _ in seen] == [1] * len(seen)
    assert sum(done for _, done in seen) == len(after.th_steps)


def test_docs_quote_the_rule_defaults():
    import re
    from pathlib import Path

    from pwmp.models.fit.coverage import MAX_STEPS, MAX_TH, TH_STEP
    from pwmp.models.fit.fitting import FitConfig

    text = (Path(__file__).resolve().parents[1] / "docs" / "modelling.md").read_text()
    found = re.search(r"default (\d+) %\) is refitted with th × ([\d.]+), at most (\d+) "
                      r"times\s+and never beyond th ([\d.]+)", text)
    assert found, "docs/modelling.md no longer quotes the coverage rule's defaults"
    assert (int(found.group(1)) / 100, float(found.group(2)), int(found.group(3)),
            float(found.group(4))) == (FitConfig().coverage_target, TH_STEP,
                                       MAX_STEPS, MAX_TH)
