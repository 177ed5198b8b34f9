"""Session fixtures shared by ``tests/`` and ``tests/integration/``.

A real model fitted once per session (``model_file``, the fit of issue 4: 6 × 20 s
simulated trajectories, th 0.3, degree 2), a faulty recording (``faulty``) and a zoo
arm's pick-and-place recording with its URDF (``ur5_pick_place_data``), a two-tool zoo
arm's recording with its default fit (``two_tool_arm``) and a zoo arm fitted with its
drives' warm-up tracked (``warm_arm``).
"""

from __future__ import annotations

import warnings

import numpy as np
import pytest


@pytest.fixture(scope="session")
def model_file(tmp_path_factory):
    from pwmp.models.core.calibration import calibrate_model
    from pwmp.models.fit.fitting import FitConfig, fit_model
    from pwmp.models.core.modelfile import save_model
    from pwmp.models.sim.simulate import simulate

    model = fit_model(simulate(6, 20.0, seed=1),
                      FitConfig(th=0.3, degree=2, jobs=1, max_iter=300),
                      calibrate=calibrate_model)
    path = tmp_path_factory.mktemp("model") / "r1.pwmp"
    save_model(model, path)
    return path


@pytest.fixture(scope="session")
def faulty():
    from pwmp.models.sim.faults import inject_fault
    from pwmp.models.sim.simulate import simulate

    # axis 1 biased from 10 s to 22 s: the alarm spans the trajectory change at 20 s
    return inject_fault(simulate(2, 20.0, seed=5), "bias", 1, 2.0, 10.0, 22.0)




@pytest.fixture(scope="session")
def two_tool_arm():
    """ur5-5 (two tools, four payloads, 100 Hz), 8 × 12 s alternating the tools and
    taking each payload: the robot, the recording, its truth, the FitConfig with the
    arm's URDF and the default fit (one direction, one tool)."""
    from types import SimpleNamespace

    pytest.importorskip("pinocchio")
    from pwmp.models.fit.fitting import FitConfig, fit_model
    from pwmp.models.sim.arms import urdf_path
    from pwmp.models.sim.zoo import Context, robot

    bot = robot("ur5-5")
    assert bot.n_tools == 2
    pays = sorted(bot.payloads)
    ctx = [Context(pays[k % len(pays)], k % 2, None) for k in range(8)]
    rec, truth = bot.simulate(8, 12.0, seed=11, motion="pick-place", contexts=ctx)
    cfg = FitConfig(library="rigid_body", urdf=str(urdf_path(bot.kind)), jobs=1)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        one = fit_model(rec, cfg)
    return SimpleNamespace(bot=bot, rec=rec, truth=truth, cfg=cfg, one=one)


@pytest.fixture(scope="session")
def two_tool_fit(two_tool_arm):
    """``fit(**overrides)``: ``two_tool_arm`` with ``two``, its fit with those FitConfig
    overrides (fitted once per session)."""
    import dataclasses
    from types import SimpleNamespace

    from pwmp.models.fit.fitting import fit_model

    cache = {}

    def fit(**overrides):
        key = tuple(sorted(overrides.items()))
        if key not in cache:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                two = fit_model(two_tool_arm.rec,
                                dataclasses.replace(two_tool_arm.cfg, **overrides))
            cache[key] = SimpleNamespace(**vars(two_tool_arm), two=two)
        return cache[key]
    return fit


@pytest.fixture(scope="session")
def ur5_pick_place_data():
    """ur5-1 pick-and-place, 6 × 10 s whose trajectories take each payload in turn:
    the robot, the recording, its truth and the FitConfig with the arm's URDF."""
    from types import SimpleNamespace

    pytest.importorskip("pinocchio")
    from pwmp.models.fit.fitting import FitConfig
    from pwmp.models.sim.arms import urdf_path
    from pwmp.models.sim.zoo import Context, robot

    bot = robot("ur5-1")
    pays = sorted(bot.payloads)
    ctx = [Context(pays[k % len(pays)], 0, None) for k in range(6)]
    fit, truth = bot.simulate(6, 10.0, seed=11, motion="pick-place", contexts=ctx)
    cfg = FitConfig(library="rigid_body", urdf=str(urdf_path("ur5")), jobs=1)
    return SimpleNamespace(bot=bot, fit=fit, truth=truth, cfg=cfg)


@pytest.fixture(scope="session")
def warm_arm():
    """ur5-1 (one tool, three payloads, 250 Hz; its simulator lowers each joint's
    friction as the drives warm over a shift): 12 × 12 s of pick-and-place at warmth
    spread over the shift (9 for the polynomials, 3 for η), fitted with the warm-up
    tracked, and 6 healthy trajectories of another seed laid end to end over a shift."""
    pytest.importorskip("pinocchio")
    from types import SimpleNamespace

    from pwmp.models.core.calibration import calibrate_model
    from pwmp.models.fit.fitting import FitConfig, fit_model
    from pwmp.models.sim.arms import urdf_path
    from pwmp.models.sim.zoo import Context, robot

    bot = robot("ur5-1")
    pays = sorted(bot.payloads)
    T = bot.effects.thermal_s
    h = [(k * 7 % 12) / 12.0 * 0.95 for k in range(12)]   # warmth 0 .. 0.87, mixed
    ctx = [Context(pays[k % len(pays)], 0, float(-T * np.log1p(-h[k])))
           for k in range(12)]
    rec, truth = bot.simulate(12, 12.0, seed=21, motion="pick-place", contexts=ctx)
    test, _ = bot.simulate(6, 12.0, seed=22, motion="pick-place")
    cfg = FitConfig(library="rigid_body", urdf=str(urdf_path(bot.kind)), jobs=1,
                    warmup_tracking=True)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        model = fit_model(rec, cfg, calibrate=calibrate_model)
    return SimpleNamespace(bot=bot, rec=rec, truth=truth, test=test, cfg=cfg,
                           model=model)
