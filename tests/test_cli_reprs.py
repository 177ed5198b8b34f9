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
