"""CLI messages print plain numbers, never numpy reprs (issue 13, item 7)."""

from __future__ import annotations

import pytest

from pwmp.cli import main

HEAD = "trajectory,t,q1,q2,tau1,tau2\n"


@pytest.mark.parametrize("rows, says", [
    ("0,0.0,1,2,3,4\n0,0.004,1,2,nan,4\n0,0.008,1,2,3,4\n", "non-finite value nan"),
    ("0,0.0,1,2,3,4\n0,0.004,1,2,3,4\n0,0.002,1,2,3,4\n",
     "t is not increasing inside trajectory 0 (0.004 then 0.002)"),
    ("0,0.0,1,2,3,4\n0.5,0.004,1,2,3,4\n", "must be an integer"),
])
def test_bad_recordings_are_named_with_plain_numbers(tmp_path, capsys, rows, says):
    path = tmp_path / "bad.csv"
    path.write_text(HEAD + rows)
    assert main(["inject", str(path), str(tmp_path / "o.csv"), "--kind", "bias",
                 "--axis", "1", "--size", "0.1", "--start", "0", "--end", "1"]) == 2
    err = capsys.readouterr().err.strip()
    assert says in err, err
    assert "np." not in err and "float64" not in err and "int64" not in err
    last = err.splitlines()[-1]          # after the "reading …" progress line
    assert last.startswith("pwmp inject: ") and says in last


def test_detect_gives_rows_and_seconds(tmp_path, capsys, model_file, faulty):
    import json

    from pwmp.models.core.modelfile import load_model
    from pwmp.models.core.recording import save_recording

    path = save_recording(faulty, tmp_path / "faulty.csv")
    dt = load_model(model_file).features.dt
    assert main(["detect", str(model_file), str(path), "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert report["dt"] == dt and report["alarms"]
    for a in report["alarms"]:
        assert a["start_s"] == a["start"] * dt and a["end_s"] == a["end"] * dt
    first = min(report["alarms"], key=lambda a: a["start"])
    assert 10.0 <= first["start_s"] < 12.0          # the bias starts at 10 s
    assert main(["detect", str(model_file), str(path)]) == 0
    text = capsys.readouterr().out
    assert "start row" in text and "start s" in text and "0-based" in text
