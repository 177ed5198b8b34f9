"""Session fixtures shared by ``tests/`` and ``tests/integration/``.

A real model fitted once per session (``model_file``, the fit of issue 4: 6 × 20 s
simulated trajectories, th 0.3, degree 2) and a faulty recording (``faulty``).
"""

from __future__ import annotations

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


