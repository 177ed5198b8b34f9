"""``pwmp fit``, ``pwmp evaluate``, ``pwmp info`` through :func:`pwmp.cli.main`."""

from __future__ import annotations

import json

import msgpack
import numpy as np
import pytest

import pwmp.cli.fit as cli_fit
from pwmp.cli import build_parser, main
from pwmp.cli.evaluate import strict_json
from pwmp.models.fit.evaluate import evaluate
from pwmp.models.fit.fitting import FitConfig
from pwmp.models.core.modelfile import dumps, load_model
from pwmp.models.core.records import AxisCalibration, MetricSpec, fitted_th
from pwmp.models.core.threshold import EtaCalibration
from pwmp.models.core.recording import Recording, load_recording, save_recording
from pwmp.models.sim.simulate import simulate

FAST = ["--degree", "2", "--max-iter", "150", "--jobs", "1"]


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    path = tmp_path_factory.mktemp("data") / "healthy.csv"
    save_recording(simulate(3, 8.0, seed=5), path)
    return path


@pytest.fixture(scope="module")
def fitted(data, tmp_path_factory):
    """One CLI fit shared by the module: (model path, stdout of the fit)."""
    import contextlib
    import io

    path = tmp_path_factory.mktemp("model") / "m.pwmp"
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        rc = main(["fit", str(data), "-o", str(path), *FAST])
    assert rc == 0, err.getvalue()
    return path, out.getvalue(), err.getvalue()


def _fails(capsys, argv, *fragments, verb=None):
    """Run argv; it must exit 2 with a one-line reason naming the fragments."""
    rc = main(argv)
    out, err = capsys.readouterr()
    assert rc == 2, (out, err)
    assert "Traceback" not in err
    last = err.strip().splitlines()[-1]
    assert last.startswith(f"pwmp {verb or argv[0]}: "), err
    for f in fragments:
        assert f in last, last
    return last


# ----------------------------------------------------------------------- help

@pytest.mark.parametrize("verb, options", [
    ("fit", ["--th", "--degree", "--library", "--axis-kinds", "--solver", "--mode",
             "--axes", "--seed", "--jobs", "--max-iter", "--n-min",
             "--train-trajectories", "-o"]),
    ("evaluate", ["MODEL", "DATA", "--json"]),
    ("info", ["MODEL", "--json"]),
])
def test_help(capsys, verb, options):
    with pytest.raises(SystemExit) as info:
        main([verb, "--help"])
    assert info.value.code == 0
    text = capsys.readouterr().out
    assert f"pwmp {verb}" in text
    for opt in options:
        assert opt in text


# ------------------------------------------------------------------------ fit

def test_fit_summary_and_model_id(fitted):
    path, out, err = fitted
    model = load_model(path)
    lines = out.strip().splitlines()
    assert lines[0].split() == ["axis", "th", "n_m", "#coeffs", "expl", "%", "fit", "s"]
    rows = [ln.split() for ln in lines[2:6]]
    assert [int(r[0]) for r in rows] == [1, 2, 3, 4]
    for r, a in zip(rows, model.axes):
        assert float(r[1]) == fitted_th(model, a.axis) == FitConfig().th
        assert (int(r[2]), int(r[3])) == (a.n_models, a.n_coeffs)
    for a in model.axes:  # an axis without polynomial is named, with the th it needs
        assert (f"warning: axis {a.axis} has no polynomial" in out) == (a.n_models == 0)
    assert lines[-1].startswith(f"model {model.model_id} written to {path}")
    assert "pwmp fit: reading" in err and "axis 4: done" in err  # progress on stderr
    assert model.model_id not in err


def test_fit_passes_only_the_options_given():
    def config(*argv):
        return cli_fit._config(build_parser().parse_args(["fit", "D", "-o", "M",
                                                          *argv]))

    assert config() == FitConfig()
    assert config("--degree", "2") == FitConfig(degree=2)
    assert config("--th", "0.2,0.4") == FitConfig(th=(0.2, 0.4))
    assert FitConfig(th=(0.2, 0.4)).th_of(2) == 0.4
    got = config("--th", "0.25", "--degree", "4", "--library", "manipulator",
                 "--axis-kinds", "rrpr", "--solver", "lassolarsic", "--mode", "literal",
                 "--axes", "1,3", "--seed", "7", "--jobs", "2", "--max-iter", "9",
                 "--n-min", "50")
    assert got == FitConfig(th=0.25, degree=4, library="manipulator", axis_kinds="RRPR",
                            solver="lassolarsic", mode="literal", axes=[1, 3], seed=7,
                            jobs=2, max_iter=9, n_min=50)


def test_fit_options_reach_the_model(capsys, data, tmp_path):
    path = tmp_path / "m.pwmp"
    rc = main(["fit", str(data), "-o", str(path), "--degree", "2", "--max-iter", "40",
               "--jobs", "1", "--axes", "1,3", "--th", "0.4", "--mode", "literal",
               "--seed", "3", "--n-min", "120", "--train-trajectories", "2",
               "--coverage-target", "0"])
    assert rc == 0, capsys.readouterr().err
    model = load_model(path)
    assert [a.axis for a in model.axes] == [1, 3]
    cfg = model.metadata["fit_config"]
    assert cfg["coverage_target"] == 0.0  # th as given: the rule only warns
    assert (cfg["th"], cfg["mode"], cfg["seed"], cfg["n_min"], cfg["max_iter"]) == (
        0.4, "literal", 3, 120, 40)
    assert cfg["solver"] == FitConfig().solver  # not given: FitConfig's default
    assert model.library.degree == 2
    assert model.metadata["training"]["n_trajectories"] == 2
    assert all(a.polyset.domains is None for a in model.axes)  # literal mode


def test_a_model_of_some_axes_watches_those_and_says_the_others_are_left_out(
        capsys, data, tmp_path):
    """`pwmp fit --axes 1,3` then `pwmp detect` and the streaming pipeline: axes 2 and
    4 are unmonitored and reported as not fitted, axes 1 and 3 get M."""
    from pwmp.models.core.pipeline import RobotPipeline

    path = tmp_path / "m.pwmp"
    assert main(["fit", str(data), "-o", str(path), "--degree", "2", "--max-iter", "40",
                 "--jobs", "1", "--axes", "1,3"]) == 0, capsys.readouterr().err
    capsys.readouterr()
    assert main(["detect", str(path), str(data), "--json"]) == 0
    rep = json.loads(capsys.readouterr().out)
    assert rep["not_fitted"] == [2, 4] and set(rep["unmonitored"]) == {2, 4}
    assert rep["out_of_domain"]["2"] is None and rep["out_of_domain"]["1"] is not None
    assert main(["detect", str(path), str(data)]) == 0
    assert "not in the model, fitted with --axes): axis 2, axis 4" in capsys.readouterr().out
    rec = load_recording(data)
    pipe = RobotPipeline(load_model(path))
    assert pipe.unmonitored_axes == [2, 4]
    out = pipe.update(rec.t[:400], rec.q[:400], rec.tau[:400])
    assert np.isnan(out.M[:, [1, 3]]).all() and np.isfinite(out.M[-1, [0, 2]]).all()


def test_fit_refuses_an_axis_twice_and_shared_parameters_without_a_payload_range(
        capsys, data, tmp_path):
    with pytest.raises(SystemExit):
        main(["fit", str(data), "-o", str(tmp_path / "m.pwmp"), "--axes", "1,1"])
    assert "'1,1' names an axis twice" in capsys.readouterr().err
    assert main(["fit", str(data), "-o", str(tmp_path / "m.pwmp"),
                 "--no-shared-parameters"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "applies to the continuous payload range" in err[0]
    from pwmp.models.core.errors import PwmpError
    from pwmp.models.fit.fitting import fit_model
    with pytest.raises(PwmpError, match="name an axis twice"):
        fit_model(load_recording(data), FitConfig(axes=[1, 1], jobs=1))


def test_fit_manipulator_library(capsys, data, tmp_path):
    path = tmp_path / "m.pwmp"
    rc = main(["fit", str(data), "-o", str(path), *FAST, "--library", "manipulator",
               "--axis-kinds", "RRPR", "--axes", "3", "--solver", "lassolarsic"])
    assert rc == 0, capsys.readouterr().err
    model = load_model(path)
    assert model.library.kind == "manipulator"
    assert model.library.axis_kinds == ("R", "R", "P", "R")
    assert model.metadata["fit_config"]["solver"] == "lassolarsic"


def test_fit_same_seed_same_id(capsys, data, fitted, tmp_path):
    path = tmp_path / "again.pwmp"
    assert main(["fit", str(data), "-o", str(path), *FAST]) == 0
    assert load_model(path).model_id == load_model(fitted[0]).model_id


def test_fit_parallel_gives_the_same_model(capsys, data, tmp_path):
    ids = []
    for jobs in ("1", "2"):
        path = tmp_path / f"j{jobs}.pwmp"
        assert main(["fit", str(data), "-o", str(path), "--degree", "2",
                     "--max-iter", "60", "--axes", "1,3", "--jobs", jobs]) == 0
        ids.append(load_model(path).model_id)
    assert ids[0] == ids[1]
    assert "axis 3: done" in capsys.readouterr().err


def test_fit_calibrates_eta_as_fit_model_with_calibrate_model(fitted, data):
    """`pwmp fit` is fit_model(..., calibrate=calibrate_model) with the options given:
    the same η records on every axis, hence the same model id."""
    from pwmp.models.core.calibration import calibrate_model
    from pwmp.models.fit.fitting import fit_model

    path, _, err = fitted
    cli = load_model(path)
    api = fit_model(load_recording(data), FitConfig(degree=2, max_iter=150, jobs=1),
                    calibrate=calibrate_model)
    assert "calibrating η" in err
    assert all(a.calibration.calibrated and a.calibration.eta_value > 0
               for a in cli.axes if a.n_models)
    assert [a.calibration for a in cli.axes] == [a.calibration for a in api.axes]
    assert cli.model_id == dumps(api)[1]


def test_fit_bad_input(capsys, data, tmp_path):
    out = str(tmp_path / "m.pwmp")
    _fails(capsys, ["fit", str(tmp_path / "missing.csv"), "-o", out],
           "missing.csv", "cannot read")
    _fails(capsys, ["fit", str(data), "-o", str(tmp_path / "no" / "m.pwmp")],
           "does not exist")
    _fails(capsys, ["fit", str(data), "-o", out, *FAST, "--axes", "5"],
           "unknown axis 5", "4 axes")
    _fails(capsys, ["fit", str(data), "-o", out, *FAST, "--library", "manipulator",
                    "--axis-kinds", "RRP"], "RRP")
    _fails(capsys, ["fit", str(data), "-o", out, "--train-trajectories", "9"],
           "only 3 trajectories")
    bad = tmp_path / "bad.csv"
    bad.write_text("trajectory,t,q1,tau1\n0,0.0,0.1,abc\n")
    _fails(capsys, ["fit", str(bad), "-o", out], "line 2", "tau1")
    assert not (tmp_path / "m.pwmp").exists()


@pytest.mark.parametrize("argv", [["--th", "-1"], ["--degree", "0"],
                                  ["--axes", "0,1"], ["--mode", "greedy"],
                                  ["--solver", "sclars"], ["--axis-kinds", "RXQ"],
                                  ["--jobs", "-2"]])
def test_fit_rejects_bad_option_values(capsys, data, tmp_path, argv):
    with pytest.raises(SystemExit) as info:
        main(["fit", str(data), "-o", str(tmp_path / "m.pwmp"), *argv])
    assert info.value.code == 2
    assert "error" in capsys.readouterr().err


# ------------------------------------------------------------------- evaluate

def test_evaluate_json_is_the_report(capsys, fitted, data):
    path = fitted[0]
    assert main(["evaluate", str(path), str(data), "--json"]) == 0
    out, err = capsys.readouterr()
    got = json.loads(out, parse_constant=lambda c: pytest.fail(f"non-JSON {c}"))
    assert set(got) == {"axes"} and list(got["axes"]) == ["1", "2", "3", "4"]
    model = load_model(path)
    want = strict_json(evaluate(model, load_recording(data, n_axes=4)))
    assert got == want
    assert "pwmp evaluate:" in err


def test_evaluate_table(capsys, fitted, data):
    assert main(["evaluate", str(fitted[0]), str(data)]) == 0
    lines = capsys.readouterr().out.strip().splitlines()
    assert "M95" in lines[0] and "sens" in lines[0]
    assert [ln.split()[0] for ln in lines[2:]] == ["1", "2", "3", "4"]


def test_strict_json_replaces_non_finite():
    assert strict_json({"a": [1.0, float("inf")], "b": {"c": float("nan")}, "d": 2}) \
        == {"a": [1.0, None], "b": {"c": None}, "d": 2}


def _corrupt(src, dst):
    data = bytearray(src.read_bytes())
    data[-50] ^= 0xFF
    dst.write_bytes(bytes(data))
    return dst


def test_evaluate_bad_input(capsys, fitted, data, tmp_path):
    path = fitted[0]
    _fails(capsys, ["evaluate", str(tmp_path / "nope.pwmp"), str(data)], "nope.pwmp")
    _fails(capsys, ["evaluate", str(_corrupt(path, tmp_path / "c.pwmp")), str(data)],
           "checksum mismatch")
    _fails(capsys, ["evaluate", str(data), str(data)], "not msgpack")  # CSV as model
    _fails(capsys, ["evaluate", str(path), str(tmp_path / "nope.csv")], "nope.csv")
    rec = simulate(1, 2.0, seed=0)
    two = tmp_path / "two_axes.csv"
    save_recording(Recording(t=rec.t, q=rec.q[:, :2], tau=rec.tau[:, :2],
                             trajectory=rec.trajectory), two)
    _fails(capsys, ["evaluate", str(path), str(two)], "2 axes", "model expects 4")


# ----------------------------------------------------------------------- info

def test_info_text(capsys, fitted):
    path = fitted[0]
    model = load_model(path)
    assert main(["info", str(path)]) == 0
    out = capsys.readouterr().out
    assert f"model      {model.model_id}" in out
    assert "schema     1" in out and f"pwmp {model.metadata['pwmp_version']}" in out
    assert "derivative savgol" in out and "lag 3 samples" in out and "dt 0.004" in out
    assert f"manipulator, degree 2, {model.library.n_terms} terms" in out
    tr = model.metadata["training"]
    assert tr["digest"] in out and str(tr["source"]) in out
    rows = {ln.split()[0]: ln.split() for ln in out.splitlines()
            if ln.split() and ln.split()[0] in {"1", "2", "3", "4"}}
    assert sorted(rows) == ["1", "2", "3", "4"]
    for a in model.axes:
        r = rows[str(a.axis)]
        assert (int(r[1]), int(r[2]), float(r[3])) == (a.n_models, a.n_coeffs, 0.3)
        if a.calibration.calibrated:
            assert "η" in " ".join(r)
        else:
            assert "not calibrated" in " ".join(r)


def test_info_json(capsys, fitted):
    path = fitted[0]
    model = load_model(path)
    assert main(["info", str(path), "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    assert info["model_id"] == model.model_id and info["schema"] == 1
    assert info["features"]["derivative"] == model.features.method
    assert info["features"]["dt"] == model.features.dt
    lib = info["library"]
    assert (lib["kind"], lib["degree"], lib["n_terms"]) == (
        "manipulator", 2, model.library.n_terms)
    assert lib["n_base_features"] == len(model.library.base_names_)
    assert [a["axis"] for a in info["axes"]] == [1, 2, 3, 4]
    for a, m in zip(info["axes"], model.axes):
        assert (a["n_models"], a["n_coeffs"], a["y_scale"]) == (
            m.n_models, m.n_coeffs, m.y_scale)
        assert a["th"] == 0.3 and a["fit_seconds"] == m.fit.fit_seconds
        assert a["calibration"] == (m.calibration.to_dict() or None)
    assert info["training"] == model.metadata["training"]


def test_info_shows_eta_calibration(capsys, fitted, tmp_path):
    from pwmp.models.core.modelfile import save_model

    model = load_model(fitted[0])
    model.axes[1].calibration = AxisCalibration(
        metric=MetricSpec("mean", 250),
        eta=EtaCalibration(method="eq2", fa=0.01, r=2, mu=0.01, mu_r=1e-6, eta=0.0123,
                           n_windows=100), train_false_alarm_rate=0.0)
    model.axes[2].calibration = AxisCalibration()
    path = tmp_path / "cal.pwmp"
    save_model(model, path)
    assert main(["info", str(path)]) == 0
    out = capsys.readouterr().out
    line2 = next(ln for ln in out.splitlines() if ln.split()[:1] == ["2"])
    line3 = next(ln for ln in out.splitlines() if ln.split()[:1] == ["3"])
    assert "η 0.0123" in line2 and "FA 0.01" in line2 and "window 250" in line2
    assert "not calibrated" in line3


def test_info_newer_schema_and_bad_files(capsys, fitted, tmp_path):
    path = fitted[0]
    outer = msgpack.unpackb(path.read_bytes(), raw=False)
    outer["schema"] = 99
    newer = tmp_path / "newer.pwmp"
    newer.write_bytes(msgpack.packb(outer, use_bin_type=True))
    _fails(capsys, ["info", str(newer)], "schema 99", "upgrade")
    trunc = tmp_path / "trunc.pwmp"
    trunc.write_bytes(path.read_bytes()[:100])
    _fails(capsys, ["info", str(trunc)], "truncated")
    _fails(capsys, ["info", str(_corrupt(path, tmp_path / "c.pwmp"))], "corrupted")
    _fails(capsys, ["info", str(tmp_path / "nope.pwmp")], "nope.pwmp")
    assert np.isfinite(load_model(path).axes[0].y_scale)  # the original is untouched


def test_cli_mode_choices_are_the_fit_modes():
    from pwmp.models.fit import contexts
    from pwmp.models.fit import fitting as fit

    assert cli_fit.MODES == fit.MODES
    assert cli_fit.CONTEXT_TERMS == contexts.CONTEXT_TERMS


def test_readme_exit_code_table_is_the_codes():
    """README's exit-code table is :data:`pwmp.cli.EXIT_CODES`, row for row."""
    import re
    from pathlib import Path

    from pwmp.cli import EXIT_CODES

    readme = (Path(__file__).resolve().parents[1] / "README.md").read_text()
    rows = dict(re.findall(r"^\| (\d+) \| (.+?) \|$", readme, re.M))
    assert {int(k): v for k, v in rows.items()} == EXIT_CODES
