"""Speed-ups of the merged fit (issue 12, "scale to real arms") against the slow paths
they replace: consolidation and the coverage rule's refits in the axis processes, and
(``reuse_design``) the refits on the first fit's design."""

from __future__ import annotations

import pytest

from pwmp.models.fit import merging
from pwmp.models.fit.fitting import FitConfig, fit_model
from pwmp.models.sim.simulate import simulate


def _polys(model):
    return [[(t.tolist(), c.tobytes()) for t, c in zip(a.polyset.terms, a.polyset.coefs)]
            for a in model.axes]


@pytest.fixture(scope="module")
def rec():
    return simulate(4, 6.0, seed=2)


def _count_builds(monkeypatch):
    calls = []
    build = merging.SegmentDesign.build.__func__

    def spy(cls, *a, **k):
        calls.append(k.get("random_state"))
        return build(cls, *a, **k)
    monkeypatch.setattr(merging.SegmentDesign, "build", classmethod(spy))
    return calls


def test_coverage_refits_reuse_the_first_design(rec, monkeypatch):
    """th 0.02 leaves rows of axis 1 unexplained: the rule refits it; with
    reuse_design the refits run on the one design of the first fit, without it each
    builds its own (split by the axis' seed), as before."""
    cfg = FitConfig(th=0.02, degree=2, axes=[1], jobs=1, coverage_target=0.99,
                    reuse_design=True)
    calls = _count_builds(monkeypatch)
    reused = fit_model(rec, cfg)
    steps = reused.axes[0].fit.th_steps
    assert len(steps) >= 2 and calls == [cfg.seed]        # one design for every fit
    calls.clear()
    own = fit_model(rec, FitConfig(**(vars(cfg) | {"reuse_design": False})))
    assert len(calls) == len(own.axes[0].fit.th_steps)    # first fit + one per refit
    assert calls[0] == cfg.seed and set(calls[1:]) == {cfg.seed * 1009 + 1}
    # the rule itself is the same: same th tried, and the first fit is the same fit
    assert [t for t, _ in own.axes[0].fit.th_steps] == [t for t, _ in steps][
        :len(own.axes[0].fit.th_steps)]
    assert own.axes[0].fit.th_steps[0] == steps[0]


def test_refit_on_the_first_design_is_a_fit_of_that_design_at_the_final_th(rec):
    """The refit kept is exactly what a fit at the final th on the first design gives
    (consolidated): without the coverage rule, at that th, the same polynomials."""
    from pwmp.models.core.records import fitted_th

    ruled = fit_model(rec, FitConfig(th=0.02, degree=2, axes=[1], jobs=1,
                                     coverage_target=0.99, reuse_design=True))
    th = fitted_th(ruled, 1)
    assert th > 0.02
    direct = fit_model(rec, FitConfig(th=th, degree=2, axes=[1], jobs=1,
                                      coverage_target=0.0))
    assert _polys(ruled) == _polys(direct)


def test_settling_in_the_axis_processes_does_not_depend_on_jobs(rec):
    """Consolidation and the coverage rule run in the forked axis processes (refits
    on designs of their own, the default, or on the first one): the models are those
    of the serial path."""
    for reuse in (False, True):
        cfg = dict(th=0.05, degree=2, coverage_target=0.99, reuse_design=reuse)
        one = fit_model(rec, FitConfig(jobs=1, **cfg))
        two = fit_model(rec, FitConfig(jobs=2, **cfg))
        assert any(a.fit.th_steps for a in one.axes)   # the rule refitted
        assert _polys(one) == _polys(two)
        assert [a.fit.th_steps for a in one.axes] == [a.fit.th_steps for a in two.axes]
        assert one.metadata["fit_config"]["th"] == two.metadata["fit_config"]["th"]
