"""``pwmp detect``, ``evaluate`` and ``plot`` on a recording mostly outside the
training domain: said loudly, not as "0 alarm interval(s)" and exit 0."""

from __future__ import annotations

import json
import re
from dataclasses import replace

import pytest

from pwmp.cli import main
from pwmp.models.core.recording import save_recording
from pwmp.models.sim.simulate import simulate


@pytest.fixture(scope="module")
def recordings(tmp_path_factory):
    d = tmp_path_factory.mktemp("domain")
    rec = simulate(1, 8.0, seed=7)
    q = rec.q.copy()
    q[:, 1] += 10.0                  # the elbow far outside its training range
    save_recording(rec, d / "healthy.csv")
    save_recording(replace(rec, q=q), d / "out.csv")
    return d / "healthy.csv", d / "out.csv"


def test_detect_says_most_rows_were_not_watched(capsys, model_file, recordings):
    rc = main(["detect", str(model_file), str(recordings[1])])
    out, err = capsys.readouterr()
    assert rc == 1, (out, err)
    lines = out.splitlines()
    assert lines[1].startswith("WARNING: most rows out of the training domain on axis")
    nm = next(line for line in lines if line.startswith("time not monitored"))
    shares = [float(x) for x in re.findall(r"axis \d: ([\d.]+) %", nm)]
    # every row out of domain on the elbow's axes: not monitored but for the first
    # domain_delay (0.5 s of the 8 s)
    assert max(shares) == pytest.approx(100 * (1 - 0.5 / 8.0), abs=0.5), nm


def test_detect_json_carries_the_shares_and_the_exit_code(capsys, model_file,
                                                          recordings):
    rc = main(["detect", str(model_file), str(recordings[1]), "--json"])
    out, err = capsys.readouterr()
    report = json.loads(out)
    assert rc == 1 and "WARNING" in err
    assert report["mostly_out_of_domain"]
    for a in report["mostly_out_of_domain"]:
        assert report["out_of_domain_share"][str(a)] > 0.5
        assert report["not_monitored_share"][str(a)] > 0.5
    assert report["not_monitored_intervals"]


def test_detect_on_healthy_data_stays_quiet(capsys, model_file, recordings):
    rc = main(["detect", str(model_file), str(recordings[0])])
    out, _ = capsys.readouterr()
    assert rc == 0 and "WARNING" not in out and "time not monitored" in out


def test_evaluate_warns(capsys, model_file, recordings):
    rc = main(["evaluate", str(model_file), str(recordings[1])])
    out, err = capsys.readouterr()
    assert rc == 0
    assert "pwmp evaluate: WARNING: most rows out of the training domain" in err
    rc = main(["evaluate", str(model_file), str(recordings[0])])
    assert "WARNING" not in capsys.readouterr().err


def test_plot_shades_what_was_not_watched(tmp_path, capsys, model_file, recordings):
    pytest.importorskip("matplotlib")
    png = tmp_path / "out.png"
    rc = main(["plot", str(model_file), str(recordings[1]), "-o", str(png)])
    assert rc == 0 and png.stat().st_size > 1000
