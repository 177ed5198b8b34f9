"""The rigid-body library through the fit, the model file, the CLI and the detector:
an arm whose kinematics (URDF) are known, its masses, tool, payload and friction not."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

from pwmp.models.core.errors import PwmpError
from pwmp.models.core.modelfile import load_model, save_model
from pwmp.models.core.recording import save_recording
from pwmp.models.fit.evaluate import evaluate
from pwmp.models.fit.fitting import FitConfig, fit_model

pytest.importorskip("pinocchio")   # the zoo's simulated arm; the library itself is numpy

from pwmp.models.sim.arms import urdf_path  # noqa: E402
from pwmp.models.sim.zoo import robot  # noqa: E402

FIT = dict(jobs=1, seed=0)


@pytest.fixture(scope="module")
def ur5():
    bot = robot("ur5-1")
    fit, _ = bot.simulate(6, 8.0, seed=11)
    test, _ = bot.simulate(2, 8.0, seed=12)
    return bot, fit, test


@pytest.fixture(scope="module")
def fitted(ur5):
    _, fit, _ = ur5
    cfg = FitConfig(library="rigid_body", urdf=str(urdf_path("ur5")), **FIT)
    return fit_model(fit, cfg)


def _m95(model, rec):
    ev = evaluate(model, rec, baselines=False)["axes"]
    return np.array([ev[k]["percentiles"]["95"] for k in sorted(ev, key=int)])


def test_known_kinematics_explain_the_arm_better_than_the_manipulator_library(ur5, fitted):
    _, fit, test = ur5
    plain = fit_model(fit, FitConfig(**FIT))
    rb, mp = _m95(fitted, test), _m95(plain, test)
    assert fitted.library.kind == "rigid_body"
    assert np.isfinite(rb).all()
    # the regressor holds the arm's exact rigid-body structure: a lower median M95
    assert np.median(rb) < np.median(mp), (rb, mp)


def test_each_axis_uses_only_its_own_regressor_row(fitted):
    for a in fitted.axes:
        own = set(fitted.library.axis_terms(a.axis).tolist())
        used = {int(t) for ts in a.polyset.terms for t in ts}
        assert used and used <= own, a.axis


def test_the_model_file_is_self_contained(fitted, ur5, tmp_path):
    _, _, test = ur5
    path = tmp_path / "ur5.pwmp"
    save_model(fitted, path)
    loaded = load_model(path)
    assert loaded.library.kind == "rigid_body"
    np.testing.assert_allclose(_m95(loaded, test), _m95(fitted, test), rtol=1e-12)


def test_a_missing_urdf_is_a_one_line_error(ur5):
    _, fit, _ = ur5
    with pytest.raises(PwmpError, match="URDF"):
        fit_model(fit, FitConfig(library="rigid_body", **FIT))
    with pytest.raises(PwmpError, match="rigid_body"):
        fit_model(fit, FitConfig(urdf=str(urdf_path("ur5")), **FIT))


def _pwmp(*argv):
    return subprocess.run([sys.executable, "-m", "pwmp.cli", *argv], capture_output=True,
                          text=True, timeout=600, stdin=subprocess.DEVNULL)


def test_pwmp_fit_with_urdf_fits_the_rigid_body_library(ur5, tmp_path):
    _, fit, _ = ur5
    data = tmp_path / "ur5.csv"
    save_recording(fit, data)
    out = tmp_path / "m.pwmp"
    p = _pwmp("fit", str(data), "-o", str(out), "--urdf", str(urdf_path("ur5")),
              "--jobs", "1", "--resample")
    assert p.returncode == 0, p.stderr
    assert load_model(out).library.kind == "rigid_body"
    info = _pwmp("info", str(out))
    assert info.returncode == 0 and "rigid_body" in info.stdout, info.stdout


@pytest.mark.parametrize("extra, word", [
    (["--urdf", "no/such.urdf"], "no such URDF file"),
    (["--urdf", "URDF", "--library", "manipulator"], "rigid_body library only"),
])
def test_pwmp_fit_refuses_a_bad_urdf_in_one_line(ur5, tmp_path, extra, word):
    _, fit, _ = ur5
    data = tmp_path / "ur5.csv"
    save_recording(fit.select_trajectories(fit.trajectory_ids()[:2]), data)
    extra = [str(urdf_path("ur5")) if e == "URDF" else e for e in extra]
    p = _pwmp("fit", str(data), "-o", str(tmp_path / "m.pwmp"), "--resample", *extra)
    assert p.returncode == 2, p.stderr
    assert "Traceback" not in p.stderr and word in p.stderr.strip().splitlines()[-1]
