"""errors.finite_float: the one "a finite number, or an error naming it" rule."""

from __future__ import annotations

import pytest

from pwmp.models.core.metrics import MetricError, make_metric


@pytest.mark.parametrize("bad, why", [("x", "must be a number"), (None, "must be a number"),
                                      (float("nan"), "must be finite"),
                                      (float("inf"), "must be finite")])
def test_one_finite_number_rule_names_the_parameter(bad, why):
    """Metric, alarm and fault parameters share errors.finite_float: the same message,
    each layer's own error class."""
    from pwmp.models.core.alarms import AlarmParams, DetectorError
    from pwmp.models.core.errors import finite_float
    from pwmp.models.sim.faults import FaultSpecError, inject_fault
    from pwmp.models.sim.simulate import simulate

    assert finite_float("v", "2.5") == 2.5 and type(finite_float("v", 2)) is float
    with pytest.raises(MetricError, match=f"e_thr {why}"):
        make_metric("count", 5, e_thr=bad)
    with pytest.raises(DetectorError, match=f"on_delay {why}"):
        AlarmParams(on_delay=bad)
    with pytest.raises(FaultSpecError, match=f"size {why}"):
        inject_fault(simulate(1, 1.0, seed=0), "bias", 1, bad, 0.1, 0.5)
