"""Recording CSV I/O: round trip, validation messages, resampling, the real Schunk file."""

from __future__ import annotations

import gzip
import time
from pathlib import Path

import numpy as np
import pytest

from pwmp.models.core.errors import RecordingError
from pwmp.models.core.recording import Recording, load_recording, median_dt, save_recording

SHARED_DATA = Path(__file__).resolve().parents[2] / "shared" / "data"


def _recording(n_traj=3, n=50, axes=2, seed=0, qd=False, fault=False):
    rng = np.random.default_rng(seed)
    rows = n_traj * n
    t = np.tile(np.arange(n) * 0.004, n_traj)
    return Recording(
        t=t, q=rng.normal(size=(rows, axes)), tau=rng.normal(size=(rows, axes)) * 1e3,
        trajectory=np.repeat(np.arange(n_traj) * 7 + 3, n),
        qd=rng.normal(size=(rows, axes)) if qd else None,
        fault=rng.integers(0, axes + 1, rows) if fault else None)


def _same(a: Recording, b: Recording):
    for name in ("t", "q", "tau", "trajectory", "qd", "qdd", "fault"):
        x, y = getattr(a, name), getattr(b, name)
        if x is None or y is None:
            assert x is None and y is None, name
        else:
            assert x.dtype == y.dtype and np.array_equal(x, y), name


def _write(tmp_path, text, name="bad.csv"):
    p = tmp_path / name
    p.write_text(text)
    return p


def _error(path, **kw) -> RecordingError:
    with pytest.raises(RecordingError) as info:
        load_recording(path, **kw)
    return info.value


GOOD = ("trajectory,t,q1,q2,tau1,tau2\n"
        "0,0.0,0.1,0.2,1.0,2.0\n"
        "0,0.004,0.1,0.2,1.0,2.0\n"
        "0,0.008,0.1,0.2,1.0,2.0\n"
        "1,0.0,0.1,0.2,1.0,2.0\n"
        "1,0.004,0.1,0.2,1.0,2.0\n")


# ------------------------------------------------------------------ round trip

@pytest.mark.parametrize("name", ["rec.csv", "rec.csv.gz"])
@pytest.mark.parametrize("extras", [{}, {"qd": True, "fault": True}])
def test_round_trip_is_bit_identical(tmp_path, name, extras):
    rec = _recording(**extras)
    rec = Recording(t=rec.t, q=rec.q, tau=rec.tau, trajectory=rec.trajectory, qd=rec.qd,
                    qdd=None if rec.qd is None else rec.qd * np.pi, fault=rec.fault)
    path = save_recording(rec, tmp_path / name)
    back = load_recording(path)
    _same(rec, back)
    assert back.source == str(path)


def test_gzip_output_is_deterministic(tmp_path):
    rec = _recording()
    a = save_recording(rec, tmp_path / "a.csv.gz").read_bytes()
    b = save_recording(rec, tmp_path / "b.csv.gz").read_bytes()
    assert a == b
    assert gzip.decompress(a).startswith(b"trajectory,t,q1,q2,tau1,tau2\n")


def test_minimal_file_defaults(tmp_path):
    p = _write(tmp_path, "t,q1,tau1,notes\n0,1,2,hello\n0.5,1,2,x y\n1.0,1,2,\n")
    rec = load_recording(p)
    assert rec.n_axes == 1 and rec.n_samples == 3
    assert np.array_equal(rec.trajectory, [0, 0, 0])
    assert rec.qd is None and rec.qdd is None and rec.fault is None
    assert median_dt(rec) == 0.5


def test_columns_in_any_order(tmp_path):
    p = _write(tmp_path, "tau2,q2,t,tau1,q1\n2,0.2,0,1,0.1\n2,0.2,1,1,0.1\n")
    rec = load_recording(p)
    assert np.array_equal(rec.q[0], [0.1, 0.2]) and np.array_equal(rec.tau[0], [1, 2])


def test_segments_and_ids(tmp_path):
    rec = load_recording(_write(tmp_path, GOOD))
    assert rec.segments() == [slice(0, 3), slice(3, 5)]
    assert list(rec.trajectory_ids()) == [0, 1]
    assert rec.select_trajectories([1]).n_samples == 2


def test_median_dt_ignores_trajectory_boundaries(tmp_path):
    rec = load_recording(_write(tmp_path, GOOD))
    assert median_dt(rec) == pytest.approx(0.004)


def test_n_axes_mismatch(tmp_path):
    err = _error(_write(tmp_path, GOOD), n_axes=4)
    assert "recording has 2 axes, model expects 4" in str(err)
    assert load_recording(_write(tmp_path, GOOD), n_axes=2).n_axes == 2


# ------------------------------------------------------------------ validation

@pytest.mark.parametrize("header, column, words", [
    ("trajectory,q1,tau1", "t", "missing column 't'"),
    ("t,tau1,tau2", "q1", "missing column 'q1'"),
    ("t,q1,q3,tau1,tau2,tau3", "q2", "contiguous"),
    ("t,q1,q2,tau1", "tau2", "missing column 'tau2'"),
    ("t,q1,tau1,tau2", "tau2", "no matching 'q2'"),
    ("t,q1,q2,qd1,tau1,tau2", "qd2", "all present or all absent"),
    ("t,q1,q1,tau1", "q1", "duplicate"),
])
def test_header_errors(tmp_path, header, column, words):
    n = header.count(",") + 1
    err = _error(_write(tmp_path, header + "\n" + ",".join(["0"] * n) + "\n"))
    assert err.row == 1 and err.column == column
    assert words in str(err) and "line 1" in str(err)


@pytest.mark.parametrize("line, cell, column, words", [
    (3, "abc", "q2", "non-numeric value 'abc'"),
    (4, "", "tau1", "empty cell"),
    (5, "nan", "tau2", "non-finite"),
    (2, "inf", "t", "non-finite"),
    (6, "-inf", "q1", "non-finite"),
])
def test_bad_cells_name_line_and_column(tmp_path, line, cell, column, words):
    rows = GOOD.splitlines()
    names = rows[0].split(",")
    fields = rows[line - 1].split(",")
    fields[names.index(column)] = cell
    rows[line - 1] = ",".join(fields)
    err = _error(_write(tmp_path, "\n".join(rows) + "\n"))
    assert (err.row, err.column) == (line, column)
    assert words in str(err)
    assert f"line {line}" in str(err) and repr(column) in str(err)


def test_bad_cell_in_gzip_file(tmp_path):
    p = tmp_path / "bad.csv.gz"
    p.write_bytes(gzip.compress(GOOD.replace("0,0.008,0.1", "0,0.008,x").encode()))
    err = _error(p)
    assert (err.row, err.column) == (4, "q1")


def test_junk_in_ignored_column_is_fine(tmp_path):
    text = GOOD.replace("tau2\n", "tau2,comment\n")
    text = "\n".join(r if i == 0 else r + ",free text" for i, r in
                     enumerate(text.splitlines())) + "\n"
    assert load_recording(_write(tmp_path, text)).n_samples == 5


def test_short_row(tmp_path):
    err = _error(_write(tmp_path, GOOD.replace("1,0.0,0.1,0.2,1.0,2.0", "1,0.0,0.1")))
    assert err.row == 5 and "3 fields, header has 6" in str(err)


def test_trajectory_not_contiguous(tmp_path):
    text = GOOD + "0,0.012,0.1,0.2,1.0,2.0\n"
    err = _error(_write(tmp_path, text))
    assert (err.row, err.column) == (7, "trajectory")
    assert "trajectory 0 reappears" in str(err) and "line 2" in str(err)


def test_non_integer_trajectory(tmp_path):
    err = _error(_write(tmp_path, GOOD.replace("1,0.004", "1.5,0.004")))
    assert (err.row, err.column) == (6, "trajectory")


def test_fault_out_of_range(tmp_path):
    text = GOOD.replace("tau2\n", "tau2,fault\n")
    text = "\n".join(r if i == 0 else r + (",3" if i == 2 else ",0") for i, r in
                     enumerate(text.splitlines())) + "\n"
    err = _error(_write(tmp_path, text))
    assert (err.row, err.column) == (3, "fault") and "0..2" in str(err)


@pytest.mark.parametrize("old, new, line", [
    ("0,0.008", "0,0.004", 4),      # repeated time
    ("0,0.008", "0,0.002", 4),      # going back
    ("0,0.004", "0,0.0", 3),
])
def test_non_increasing_time(tmp_path, old, new, line):
    err = _error(_write(tmp_path, GOOD.replace(old, new)))
    assert (err.row, err.column) == (line, "t") and "not increasing" in str(err)


def test_irregular_sampling(tmp_path):
    rows = ["t,q1,tau1"] + [f"{k * 0.004!r},{k},{k}" for k in range(10)]
    rows[7] = "0.0245,6,6"                      # row 7 (line 8) late by 0.5 ms
    path = _write(tmp_path, "\n".join(rows) + "\n")
    err = _error(path)
    assert (err.row, err.column) == (8, "t") and "irregular sampling" in str(err)
    assert load_recording(path, dt_tolerance=0.2).n_samples == 10


def test_resample_onto_uniform_grid(tmp_path):
    t = np.array([0.0, 0.1, 0.2, 0.35, 0.4, 0.5, 0.6, 0.7])
    q = 3.0 * t + 1.0
    rows = ["trajectory,t,q1,tau1,fault"]
    rows += [f"5,{a!r},{b!r},{-b!r},{int(a >= 0.4)}" for a, b in zip(t.tolist(), q.tolist())]
    rows += ["6,0.0,1,1,0", "6,0.1,2,2,0", "6,0.2,3,3,0"]
    path = _write(tmp_path, "\n".join(rows) + "\n")
    assert _error(path).row == 5
    rec = load_recording(path, resample=True)
    assert rec.segments() == [slice(0, 8), slice(8, 11)]
    assert np.allclose(np.diff(rec.t[:8]), 0.1)
    assert np.allclose(rec.q[:8, 0], 3.0 * rec.t[:8] + 1.0)     # linear -> exact
    assert np.allclose(rec.tau[:8, 0], -rec.q[:8, 0])
    assert list(rec.fault[:8]) == [0, 0, 0, 0, 1, 1, 1, 1]
    assert np.allclose(rec.q[8:, 0], [1, 2, 3])


def test_missing_file(tmp_path):
    err = _error(tmp_path / "absent.csv")
    assert "cannot read" in str(err)


def test_empty_body(tmp_path):
    err = _error(_write(tmp_path, "t,q1,tau1\n"))
    assert "no data rows" in str(err)


def test_windows_line_endings(tmp_path):
    p = tmp_path / "crlf.csv"
    p.write_bytes(GOOD.replace("\n", "\r\n").encode())
    assert load_recording(p).n_samples == 5


# ------------------------------------------------------------------ real data

def test_schunk_file_loads_fast():
    path = SHARED_DATA / "schunk_lwa4p.csv.gz"
    if not path.exists():
        pytest.skip(f"{path} not available")
    t0 = time.perf_counter()
    rec = load_recording(path)
    elapsed = time.perf_counter() - t0
    assert rec.n_axes == 6 and rec.n_samples == 67_450
    assert len(rec.segments()) == 100 and len(set(rec.trajectory_ids())) == 100
    assert rec.qd is not None and rec.qdd is None and rec.fault is None
    assert 1.0 / median_dt(rec) == pytest.approx(250.0)
    assert elapsed < 2.0


def test_blank_lines_keep_line_numbers(tmp_path):
    rows = GOOD.splitlines()
    rows.insert(2, "")                                       # line 3 blank
    rows[5] = rows[5].replace("1,0.0,0.1", "1,0.0,oops")     # line 6
    err = _error(_write(tmp_path, "\n".join(rows) + "\n"))
    assert (err.row, err.column) == (6, "q1")
    rows[5] = GOOD.splitlines()[4]
    rows.append("0,0.5,0.1,0.2,1.0,2.0")                     # line 8: id 0 again
    err = _error(_write(tmp_path, "\n".join(rows) + "\n"))
    assert (err.row, err.column) == (8, "trajectory")


def test_trajectory_slices_cut_wherever_the_id_changes():
    from pwmp.models.core.recording import trajectory_slices

    assert trajectory_slices(np.array([], dtype=np.int64)) == []
    assert trajectory_slices(np.array([4])) == [slice(0, 1)]
    ids = np.array([3, 3, 1, 1, 1, 3, 9])       # an id may come back: a new run
    assert trajectory_slices(ids) == [slice(0, 2), slice(2, 5), slice(5, 6),
                                      slice(6, 7)]
    rng = np.random.default_rng(5)
    for _ in range(50):
        ids = rng.integers(0, 3, size=int(rng.integers(1, 40)))
        cuts = trajectory_slices(ids)
        assert cuts[0].start == 0 and cuts[-1].stop == ids.size
        assert all(a.stop == b.start for a, b in zip(cuts, cuts[1:]))
        assert all((ids[s] == ids[s.start]).all() for s in cuts)
        assert all(ids[a.start] != ids[b.start] for a, b in zip(cuts, cuts[1:]))
    rec = _recording(n_traj=3, n=5)
    assert rec.segments() == trajectory_slices(rec.trajectory) == [
        slice(0, 5), slice(5, 10), slice(10, 15)]
