"""Fault injection of eqs. (30)-(32), its sidecar and the ``pwmp inject`` verb."""

from __future__ import annotations

import json

import numpy as np
import pytest

import pwmp.cli
from pwmp.models.core.errors import PwmpError
from pwmp.models.sim.faults import (
    FaultSpecError,
    describe_fault,
    fault_rows,
    fault_scales,
    inject_fault,
    read_fault_sidecar,
    sidecar_path,
    velocity,
    write_fault_sidecar,
)
from pwmp.models.core.recording import Recording, load_recording, save_recording
from pwmp.models.sim.simulate import simulate


@pytest.fixture(scope="module")
def rec():
    return simulate(n_trajectories=3, duration=8.0, seed=11)   # 3 x 2000 rows, dt 4 ms


def _changed(a: Recording, b: Recording):
    return np.argwhere(a.tau != b.tau)


def test_fault_rows_on_concatenated_timeline(rec):
    assert fault_rows(rec, 0.0, 0.004) == (0, 1)
    assert fault_rows(rec, 7.0, 9.0) == (1750, 2250)         # crosses trajectory 0 -> 1
    assert fault_rows(rec, 0.0021, 0.01) == (1, 3)
    assert fault_rows(rec, 23.0, 1e6) == (5750, 6000)        # end clipped


def test_relative_fault(rec):
    out = inject_fault(rec, "relative", 2, 0.1, 7.0, 9.0)
    rows = slice(1750, 2250)
    assert np.array_equal(np.unique(_changed(rec, out)[:, 1]), [1])
    assert set(_changed(rec, out)[:, 0]) <= set(range(1750, 2250))
    assert np.allclose(out.tau[rows, 1], 1.1 * rec.tau[rows, 1], rtol=1e-15)
    mask = np.ones(rec.n_samples, bool)
    mask[rows] = False
    assert np.array_equal(out.tau[mask], rec.tau[mask])
    assert np.array_equal(out.tau[:, [0, 2, 3]], rec.tau[:, [0, 2, 3]])
    assert list(np.unique(out.fault[rows])) == [2] and not out.fault[mask].any()
    assert np.array_equal(out.q, rec.q) and np.array_equal(out.t, rec.t)
    assert rec.fault is None                                  # input untouched


def test_friction_fault(rec):
    s_tau, s_qd = fault_scales(rec, 1)
    out = inject_fault(rec, "friction", 1, 0.1, 2.0, 6.0)
    rows = slice(500, 1500)
    qd = velocity(rec)[rows, 0]
    expected = rec.tau[rows, 0] + 0.1 * qd / s_qd * s_tau
    assert np.allclose(out.tau[rows, 0], expected, rtol=0, atol=1e-12)
    changed = _changed(rec, out)
    assert set(changed[:, 1]) == {0}
    assert set(changed[:, 0]) <= set(range(500, 1500))
    assert np.array_equal(out.fault[rows], np.ones(1000, int))
    # q̇ from a central difference of q within each trajectory: scale is ~99th pct
    assert 0.5 < s_qd < 4.0 and s_tau > 1.0


def test_friction_uses_qd_column_when_present(rec):
    qd = np.full_like(rec.q, 2.0)
    qd[::2] = -2.0
    with_qd = Recording(t=rec.t, q=rec.q, tau=rec.tau, trajectory=rec.trajectory, qd=qd)
    out = inject_fault(with_qd, "friction", 3, 0.5, 0.0, 0.04)     # rows 0..9
    s_tau, s_qd = fault_scales(with_qd, 3)
    assert s_qd == 2.0
    assert np.allclose(out.tau[:10, 2] - rec.tau[:10, 2], 0.5 * np.sign(qd[:10, 2]) * s_tau)


def test_bias_fault(rec):
    s_tau, _ = fault_scales(rec, 4)
    assert s_tau == pytest.approx(np.percentile(np.abs(rec.tau[:, 3]), 99))
    out = inject_fault(rec, "bias", 4, 0.12, 10.0, 10.5)
    rows = slice(2500, 2625)
    assert np.allclose(out.tau[rows, 3] - rec.tau[rows, 3], 0.12 * s_tau, atol=1e-15)
    assert set(_changed(rec, out)[:, 1]) == {3}
    assert set(_changed(rec, out)[:, 0]) == set(range(2500, 2625))


def test_chained_faults_keep_earlier_marks_and_scales(rec):
    a = inject_fault(rec, "bias", 1, 0.2, 0.0, 2.0)
    b = inject_fault(a, "relative", 3, -0.05, 4.0, 6.0)
    assert set(np.unique(b.fault[:500])) == {1}
    assert set(np.unique(b.fault[1000:1500])) == {3}
    assert not b.fault[500:1000].any() and not b.fault[1500:].any()
    assert np.array_equal(b.tau[:, 0], a.tau[:, 0])
    # scales come from the healthy rows only (earlier faulty rows are left out)
    s_tau, _ = fault_scales(a, 1)
    assert s_tau == np.percentile(np.abs(rec.tau[500:, 0]), 99)
    c = inject_fault(a, "bias", 1, 0.2, 10.0, 12.0)
    assert np.allclose(c.tau[2500:3000, 0] - a.tau[2500:3000, 0], 0.2 * s_tau)
    with pytest.raises(FaultSpecError, match="already carries a fault on axis 1"):
        inject_fault(a, "bias", 2, 0.1, 1.0, 3.0)
    same_axis = inject_fault(a, "relative", 1, 0.1, 1.0, 3.0)   # same axis: compound
    assert set(np.unique(same_axis.fault[:750])) == {1}


def test_deterministic(rec):
    a = inject_fault(rec, "friction", 2, 0.1, 1.0, 3.0)
    b = inject_fault(rec, "friction", 2, 0.1, 1.0, 3.0)
    assert np.array_equal(a.tau, b.tau)


@pytest.mark.parametrize("kwargs, words", [
    ({"kind": "drift"}, "unknown fault kind 'drift'"),
    ({"axis": 0}, "axis 0 does not exist"),
    ({"axis": 5}, "axes 1..4"),
    ({"axis": 1.0}, "axis must be an integer"),
    ({"size": float("nan")}, "size must be finite"),
    ({"size": "big"}, "size must be a number"),
    ({"start": -1.0}, "negative"),
    ({"start": 3.0, "end": 3.0}, "must be after start"),
    ({"start": 3.0, "end": 2.0}, "must be after start"),
    ({"start": 24.0, "end": 30.0}, "selects no row"),
    ({"start": 1.0, "end": float("inf")}, "finite"),
])
def test_bad_specs(rec, kwargs, words):
    spec = {"kind": "bias", "axis": 1, "size": 0.1, "start": 1.0, "end": 2.0} | kwargs
    with pytest.raises(FaultSpecError, match=words) as info:
        inject_fault(rec, **spec)
    assert isinstance(info.value, PwmpError)


def test_friction_on_still_axis_is_an_error(rec):
    still = Recording(t=rec.t, q=np.zeros_like(rec.q), tau=rec.tau,
                      trajectory=rec.trajectory)
    with pytest.raises(FaultSpecError, match="never moves"):
        inject_fault(still, "friction", 1, 0.1, 0.0, 1.0)


# ------------------------------------------------------------------ sidecar

def test_sidecar_path():
    assert sidecar_path("/d/run.csv.gz").name == "run.faults.json"
    assert sidecar_path("/d/run.csv").name == "run.faults.json"
    assert sidecar_path("/d/run.faults.json").name == "run.faults.json"


def test_sidecar_round_trip(rec, tmp_path):
    spec = describe_fault(rec, "relative", 2, 0.1, 7.0, 9.0)
    for key in ("kind", "axis", "size", "start_s", "end_s", "start_row", "end_row"):
        assert key in spec
    assert (spec["start_row"], spec["end_row"]) == (1750, 2250)
    csv = tmp_path / "out.csv"
    side = write_fault_sidecar(csv, [spec])
    assert side == tmp_path / "out.faults.json"
    assert json.loads(side.read_text())["faults"][0]["axis"] == 2
    assert read_fault_sidecar(csv) == [spec]
    assert read_fault_sidecar(tmp_path / "none.csv") == []
    side.write_text("[1, 2]")
    with pytest.raises(FaultSpecError, match="not a fault sidecar"):
        read_fault_sidecar(csv)


# ------------------------------------------------------------------ CLI

@pytest.fixture
def cli(monkeypatch):
    monkeypatch.setattr(pwmp.cli, "VERBS", {k: pwmp.cli.VERBS[k]
                                              for k in ("simulate", "inject")})
    return pwmp.cli.main


def test_cli_inject_chain(cli, rec, tmp_path, capsys):
    src = save_recording(rec, tmp_path / "healthy.csv.gz")
    one = tmp_path / "one.csv.gz"
    two = tmp_path / "two.csv"
    assert cli(["inject", str(src), str(one), "--kind", "relative", "--axis", "1",
                "--size", "0.1", "--start", "1", "--end", "2"]) == 0
    assert cli(["inject", str(one), str(two), "--kind", "bias", "--axis", "2",
                "--size", "0.12", "--start", "5", "--end", "6"]) == 0
    captured = capsys.readouterr()
    assert "reading" in captured.err
    assert "bias fault (32) on axis 2" in captured.out
    out = load_recording(two)
    expected = inject_fault(inject_fault(rec, "relative", 1, 0.1, 1, 2), "bias", 2, 0.12,
                            5, 6)
    assert np.array_equal(out.tau, expected.tau)
    assert np.array_equal(out.fault, expected.fault)
    faults = read_fault_sidecar(two)
    assert [(f["kind"], f["axis"], f["start_row"], f["end_row"]) for f in faults] == [
        ("relative", 1, 250, 500), ("bias", 2, 1250, 1500)]
    assert len(read_fault_sidecar(one)) == 1


def test_cli_inject_bad_axis(cli, rec, tmp_path, capsys):
    src = save_recording(rec, tmp_path / "healthy.csv")
    code = cli(["inject", str(src), str(tmp_path / "o.csv"), "--kind", "bias",
                "--axis", "9", "--size", "0.1", "--start", "0", "--end", "1"])
    assert code == 2
    last = capsys.readouterr().err.strip().splitlines()[-1]
    assert last == "pwmp inject: axis 9 does not exist; the recording has axes 1..4"
    assert not (tmp_path / "o.csv").exists()


def test_cli_inject_missing_input(cli, tmp_path, capsys):
    code = cli(["inject", str(tmp_path / "absent.csv"), str(tmp_path / "o.csv"),
                "--kind", "bias", "--axis", "1", "--size", "0.1", "--start", "0",
                "--end", "1"])
    assert code == 2
    assert "cannot read" in capsys.readouterr().err.strip().splitlines()[-1]


def test_cli_inject_rejects_unknown_kind(cli, tmp_path):
    with pytest.raises(SystemExit) as info:
        cli(["inject", "a.csv", "b.csv", "--kind", "drift", "--axis", "1", "--size",
             "0.1", "--start", "0", "--end", "1"])
    assert info.value.code == 2
