"""``pwmp plot MODEL DATA -o FILE.png`` through :func:`pwmp.cli.main`."""

from __future__ import annotations

import contextlib
import io

import pytest

from pwmp.cli import main
from pwmp.models.sim.faults import inject_fault
from pwmp.models.core.recording import save_recording
from pwmp.models.sim.simulate import simulate


def _run(argv):
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        rc = main(argv)
    return rc, out.getvalue(), err.getvalue()


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    d = tmp_path_factory.mktemp("plot")
    train = d / "train.csv"
    save_recording(simulate(3, 6.0, seed=5), train)
    model = d / "m.pwmp"
    rc, _, err = _run(["fit", str(train), "-o", str(model), "--degree", "1",
                       "--max-iter", "30", "--jobs", "1"])
    assert rc == 0, err
    test = inject_fault(simulate(2, 6.0, seed=6), "bias", 2, 0.2, 4.0, 9.0)
    data = d / "faulty.csv"
    save_recording(test, data)
    return d, model, data


def test_plot_writes_a_png(files):
    d, model, data = files
    png = d / "fig.png"
    rc, out, err = _run(["plot", str(model), str(data), "-o", str(png)])
    assert rc == 0, err
    blob = png.read_bytes()
    assert blob[:8] == b"\x89PNG\r\n\x1a\n"
    assert len(blob) > 20_000
    assert str(png) in out


@pytest.mark.parametrize("case", ["no-model", "bad-dir", "not-png", "bad-data"])
def test_plot_bad_input_exits_2(files, case):
    d, model, data = files
    argv = {"no-model": ["plot", str(d / "missing.pwmp"), str(data), "-o",
                         str(d / "x.png")],
            "bad-dir": ["plot", str(model), str(data), "-o", str(d / "no" / "x.png")],
            "not-png": ["plot", str(model), str(data), "-o", str(d / "x.pdf")],
            "bad-data": ["plot", str(model), str(model), "-o", str(d / "x.png")]}[case]
    rc, _, err = _run(argv)
    assert rc == 2
    assert err.startswith("pwmp plot:")
