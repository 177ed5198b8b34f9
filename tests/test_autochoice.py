"""The decision of ``pwmp fit --auto`` (models/fit/autochoice.py): choose under the
false-alarm constraint, refuse with what to change."""

from __future__ import annotations

import contextlib
import io
from dataclasses import replace

import numpy as np
import pytest

from pwmp.cli import main
from pwmp.models.core.errors import PwmpError
from pwmp.models.core.recording import save_recording
from pwmp.models.fit import autotune as at
from pwmp.models.fit.autochoice import AutoRefused, choose
from pwmp.models.fit.fitting import FitConfig
from pwmp.models.sim.simulate import simulate


def cand(th, det, fa, coeffs=10, eps=8, per_axis_det=(1, 1), per_axis_fa=(0, 0),
         excluded=None):
    return at.Candidate(th=th, degree=2, n_coeffs=coeffs, n_models=[1, 1],
                        detection_rate=det, n_episodes=eps, false_alarms_per_hour=fa,
                        excluded=excluded, detected_per_axis=list(per_axis_det),
                        episodes_per_axis=[eps // 2, eps // 2],
                        false_alarm_onsets_per_axis=list(per_axis_fa))


def test_the_most_detecting_candidate_within_the_constraint_wins():
    loud = cand(0.1, 0.9, 63.8, per_axis_fa=(5, 1))   # detects most, alarms too often
    a = cand(0.2, 0.6, 0.5, coeffs=30)
    b = cand(0.3, 0.6, 0.5, coeffs=20)                 # same figures, fewer terms
    c = cand(0.4, 0.6, 0.0, coeffs=40)                 # same detection, fewer FA
    assert choose([loud, a, b], 1.0) is b
    assert choose([loud, a, b, c], 1.0) is c
    assert choose([loud, a, b, c], 100.0) is loud
    with pytest.raises(PwmpError, match="false-alarm constraint must be"):
        choose([a], -1.0)


def test_no_detection_at_all_is_refused_with_the_axes_that_never_detect():
    cands = [cand(0.1, 0.0, 0.0, per_axis_det=(0, 0)),
             cand(0.2, 0.0, 0.0, per_axis_det=(0, 0)),
             cand(0.3, float("nan"), 0.0, excluded="no polynomial on axes [2]")]
    with pytest.raises(AutoRefused) as exc:
        choose(cands, 1.0, calibration_seconds=42.0)
    msg = str(exc.value)
    assert "\n" not in msg
    assert msg.startswith("no candidate of 2 detects any of the injected faults")
    assert "42 s of calibration" in msg and "(1, 2)" in msg.replace("axes that never "
                                                                    "detect ", "")


def test_detecting_but_too_loud_is_refused_naming_the_noisy_axes():
    cands = [cand(0.1, 0.9, 63.8, per_axis_fa=(0, 7)),
             cand(0.2, 0.0, 0.0, per_axis_det=(0, 0)),        # quiet, but blind
             cand(0.3, 0.5, 12.0, per_axis_fa=(1, 3))]
    with pytest.raises(AutoRefused) as exc:
        choose(cands, 1.0)
    msg = str(exc.value)
    assert "\n" not in msg and "1 per hour" in msg
    assert "th 0.3 degree 2, raises 12 per hour, onsets on axes 2, 1" in msg
    assert "--auto-max-fa" in msg and "larger th" in msg


def test_refusals_when_nothing_could_be_scored_or_excited():
    with pytest.raises(AutoRefused, match="no \\(th, degree\\) of the grid"):
        choose([cand(0.1, float("nan"), float("nan"), excluded="no polynomial")])
    with pytest.raises(AutoRefused, match="no injected fault could show"):
        choose([cand(0.1, float("nan"), 0.0, eps=0)])


FAST = FitConfig(degree=2, max_iter=30, n_min=60, jobs=1, calibration={"window": 100})


@pytest.fixture(scope="module")
def tiny():
    return simulate(5, 6.0, seed=11)


def test_autotune_refuses_faults_too_small_to_detect(tiny):
    err = io.StringIO()
    auto = at.AutoConfig(th=(0.5,), degree=(1,), faults=(("bias", 1e-9),))
    with pytest.raises(AutoRefused, match="detects any of the injected faults"):
        at.autotune(tiny, FAST, auto, stream=err)
    assert "det %" in err.getvalue()          # the table was printed before refusing


def test_cli_fit_auto_refusal_exits_2_with_one_line(tiny, tmp_path):
    """A burst on axis 2 of the fault-test trajectory's healthy part: the candidate
    detects but raises false alarms; refused (exit 2, no model written), one line
    naming the axis and the way out; --auto-max-fa relaxes it."""
    tau = tiny.tau.copy()
    rows = np.flatnonzero(tiny.trajectory == 4)[100:400]   # before the fault span
    tau[rows, 1] += 2.0 * np.median(np.abs(tau[:, 1]))
    data = tmp_path / "d.csv"
    save_recording(replace(tiny, tau=tau), data)
    out = tmp_path / "m.pwmp"
    argv = ["fit", str(data), "-o", str(out), "--auto", "--auto-th", "0.5",
            "--auto-degree", "1", "--max-iter", "30", "--jobs", "1"]
    se = io.StringIO()
    with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(se):
        rc = main(argv)
    last = se.getvalue().rstrip().splitlines()[-1]
    assert rc == 2 and not out.exists()
    assert last.startswith("pwmp fit: no detecting candidate meets the false-alarm "
                           "constraint of 1 per hour")
    assert "onsets on axes 2)" in last and "more healthy data" in last
    se = io.StringIO()
    with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(se):
        rc = main([*argv, "--auto-max-fa", "1e6"])
    assert rc == 0 and out.exists() and "<- chosen" in se.getvalue()


def test_payload_direction_candidates_are_named_so_and_not_told_to_change_th():
    """Under a continuous payload range th does not shape the fit: the candidates are
    named by their payload directions and no refusal advises a th."""
    loud = [replace(cand(0.3, 0.9, 63.8, per_axis_fa=(0, 7)), directions=1),
            replace(cand(0.3, 0.5, 12.0, per_axis_fa=(1, 3)), directions=2)]
    with pytest.raises(AutoRefused) as exc:
        choose(loud, 1.0)
    msg = str(exc.value)
    assert "the lowest, payload directions 2, raises 12 per hour" in msg
    assert "larger th" not in msg and "--th" not in msg and "--auto-max-fa" in msg
    assert choose(loud, 100.0) is loud[0]
    blind = [replace(cand(0.3, 0.0, 0.0, per_axis_det=(0, 1)), directions=k) for k in (1, 2)]
    with pytest.raises(AutoRefused, match="the axes that never detect: 1\\)$"):
        choose(blind, 1.0)
    with pytest.raises(AutoRefused, match="^no payload direction count of the grid"):
        choose([replace(cand(0.3, float("nan"), float("nan"), excluded="no polynomial"),
                        directions=2)])


def test_the_grid_is_the_payload_directions_under_a_continuous_range():
    """A rigid-body continuous fit: one candidate per payload direction count, th and
    degree the base's (said on the stream); otherwise the (th, degree) grid."""
    cont = FitConfig(library="rigid_body", urdf="arm.urdf", th=[0.4, 0.5])
    assert cont.fit_context_terms == "continuous"
    out = io.StringIO()
    grid = at._grid(cont, at.AutoConfig(), out)
    assert grid == [(0.4, cont.degree, 1), (0.4, cont.degree, 2)]
    assert "th and degree do not shape its fit" in out.getvalue()
    assert at._grid(cont, at.AutoConfig(directions=(2, 2)), io.StringIO()) == \
        [(0.4, cont.degree, 2)]
    with pytest.raises(PwmpError, match="--auto-directions takes 1 and/or 2"):
        at._grid(cont, at.AutoConfig(directions=(3,)), io.StringIO())
    plain = at._grid(FitConfig(), at.AutoConfig(th=(0.1, 0.2), degree=(2,)), io.StringIO())
    assert plain == [(0.1, 2, None), (0.2, 2, None)]
    table = at.format_candidates([replace(cand(0.3, 0.5, 0.0), directions=2),
                                  cand(0.2, 0.5, 0.0)])
    rows = table.splitlines()
    assert rows[0].split()[:3] == ["th", "deg", "dirs"]
    assert rows[2].split()[2] == "2" and rows[3].split()[2] == "-"


def test_cli_auto_directions_without_a_urdf_fails_in_one_line(tiny, tmp_path):
    data = tmp_path / "d.csv"
    save_recording(tiny, data)
    se = io.StringIO()
    with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(se):
        rc = main(["fit", str(data), "-o", str(tmp_path / "m.pwmp"), "--auto",
                   "--auto-directions", "1,2", "--jobs", "1"])
    lines = se.getvalue().strip().splitlines()
    assert rc != 0 and "Traceback" not in se.getvalue()
    assert lines[-1].endswith("--auto-directions applies to the continuous payload "
                              "range (a URDF) only")


def test_cli_auto_directions_takes_one_and_two_only(tiny, tmp_path):
    data = tmp_path / "d.csv"
    save_recording(tiny, data)
    se = io.StringIO()
    with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(se), \
            pytest.raises(SystemExit):
        main(["fit", str(data), "-o", str(tmp_path / "m.pwmp"), "--auto",
              "--auto-directions", "1,3"])
    assert "takes 1 and/or 2, got '1,3'" in se.getvalue()
