"""Vendor logs (:mod:`pwmp.models.io.columns`): named columns, motor currents scaled to
torques, jittered millisecond stamps resampled onto a uniform grid; CSV and parquet."""

from __future__ import annotations

import numpy as np
import pytest

from pwmp.cli import main
from pwmp.models.core.errors import RecordingError
from pwmp.models.core.recording import load_recording
from pwmp.models.io.columns import ColumnMap, ColumnMapError, load_table
from pwmp.models.io.load import load_any

GAINS = (10.0, 10.7, 3.2)
SPEC = "t=timestamp:scale=1e-3,q=actual_q_*,qd=actual_qd_*,tau=actual_current_*:" \
       "gains=10.0,10.7,3.2"


def vendor_log(k=500, jitter_ms=0.3, seed=4):
    """A UR-style log: ms stamps at 125 Hz with jitter, currents, an extra string
    column and the columns in a vendor's order."""
    rng = np.random.default_rng(seed)
    ms = 8.0 * np.arange(k) + rng.uniform(-jitter_ms, jitter_ms, k) + 1.7e12
    t = (ms - ms[0]) * 1e-3
    q = np.column_stack([0.1 * t, -0.2 * t + 1.0, 0.05 * t])      # linear in t
    qd = np.column_stack([np.full(k, 0.1), np.full(k, -0.2), np.full(k, 0.05)])
    current = np.column_stack([0.3 * t + 0.1, -0.1 * t, 0.02 * t - 0.5])
    cols = {"timestamp": ms, "robot_mode": ["RUNNING"] * k}
    for j in range(3):
        cols[f"actual_current_{j}"] = current[:, j]
    for j in range(3):
        cols[f"actual_q_{j}"] = q[:, j]
        cols[f"actual_qd_{j}"] = qd[:, j]
    return t, q, qd, current, cols


def write_csv(path, cols, delimiter=","):
    names = list(cols)
    rows = zip(*(cols[n] for n in names))
    lines = [delimiter.join(names)] + [
        delimiter.join(v if isinstance(v, str) else repr(float(v)) for v in row)
        for row in rows]
    path.write_text("\n".join(lines) + "\n")
    return path


def test_column_map_flag_form():
    m = ColumnMap.parse(SPEC)
    assert m == ColumnMap(q="actual_q_*", tau="actual_current_*", t="timestamp",
                          qd="actual_qd_*", t_scale=1e-3, gains=GAINS)


def test_column_map_toml_file(tmp_path):
    f = tmp_path / "ur.toml"
    f.write_text('t = "timestamp"\nt_scale = 1e-3\nq = "actual_q_*"\n'
                 'qd = "actual_qd_*"\ntau = "actual_current_*"\n'
                 'gains = [10.0, 10.7, 3.2]\n')
    assert ColumnMap.parse(str(f)) == ColumnMap.parse(SPEC)


@pytest.mark.parametrize("spec, fragment", [
    ("q=q_*", "tau=PATTERN is required"),
    ("q=q_*,tau=i_*:gain=2", "unknown option 'gain=2'"),
    ("q=q_*,tau=i_*:gains=1,x", "not a number"),
    ("q=q_,tau=i_*", "needs one '*'"),
    ("q=q_*,tau=i_*,speed=v_*", "unknown key 'speed'"),
    ("t=time:scale=0,q=q_*,tau=i_*", "scale must be > 0"),
    ("q=q_*,tau=i_*,oops", "'oops' is not KEY=COLUMN"),
])
def test_bad_column_maps_are_one_line(spec, fragment):
    with pytest.raises(ColumnMapError) as err:
        ColumnMap.parse(spec)
    assert fragment in str(err.value) and "\n" not in str(err.value)


@pytest.mark.parametrize("delimiter", [",", ";"])
def test_currents_to_torques_and_resampling(tmp_path, delimiter):
    t, q, qd, current, cols = vendor_log()
    path = write_csv(tmp_path / "ur.csv", cols, delimiter)
    with pytest.raises(RecordingError, match="irregular sampling"):
        load_table(path, ColumnMap.parse(SPEC))
    rec = load_table(path, ColumnMap.parse(SPEC), resample=True)
    step = np.diff(rec.t)
    assert abs(np.median(np.diff(t)) - step[0]) < 1e-12
    np.testing.assert_allclose(step, step[0], rtol=1e-9)
    assert rec.t[0] == 0.0 and rec.t[-1] <= t[-1]
    # every column is linear in t: interpolation onto the grid recovers it exactly
    np.testing.assert_allclose(rec.q, np.column_stack(
        [0.1 * rec.t, -0.2 * rec.t + 1.0, 0.05 * rec.t]), atol=1e-9)
    np.testing.assert_allclose(rec.tau, np.column_stack(
        [0.3 * rec.t + 0.1, -0.1 * rec.t, 0.02 * rec.t - 0.5]) * np.array(GAINS),
        atol=1e-9)
    np.testing.assert_allclose(rec.qd[:, 1], -0.2)


def test_regular_log_within_tolerance_is_kept_as_is(tmp_path):
    t, q, _, current, cols = vendor_log(jitter_ms=0.1)      # 1.25 % of the step
    rec = load_table(write_csv(tmp_path / "ur.csv", cols), ColumnMap.parse(SPEC))
    np.testing.assert_allclose(rec.t, t, atol=1e-9)
    np.testing.assert_array_equal(rec.q, q)
    np.testing.assert_allclose(rec.tau, current * np.array(GAINS))


def test_named_joint_columns_need_the_joint_names(tmp_path):
    k = 20
    t = 0.01 * np.arange(k)
    cols = {"time": t}
    for j in ("base", "shoulder"):
        cols[f"{j}.pos"] = np.arange(k, dtype=float) * (2 if j == "base" else 3)
        cols[f"{j}.cur"] = np.ones(k)
    path = write_csv(tmp_path / "arm.csv", cols)
    cmap = ColumnMap.parse("t=time,q=*.pos,tau=*.cur:gains=2.0,5.0")
    with pytest.raises(RecordingError, match=r"give the joint names \(--joints\)"):
        load_table(path, cmap)
    rec = load_table(path, cmap, ["shoulder", "base"])
    np.testing.assert_array_equal(rec.q[:, 0], 3 * np.arange(k))
    np.testing.assert_array_equal(rec.tau[0], [2.0, 5.0])    # gains in axis order


def _refused(tmp_path, cols, spec, fragment, **kw):
    path = write_csv(tmp_path / "log.csv", cols)
    with pytest.raises(RecordingError) as err:
        load_table(path, ColumnMap.parse(spec), **kw)
    assert fragment in str(err.value) and "\n" not in str(err.value), str(err.value)


def test_bad_logs_are_refused_naming_line_and_column(tmp_path):
    *_, cols = vendor_log(k=10, jitter_ms=0.0)
    spec = SPEC
    _refused(tmp_path, {k: v for k, v in cols.items() if k != "actual_qd_2"}, spec,
             "2 qd columns for 3 q columns")
    _refused(tmp_path, cols, SPEC.replace("3.2", "3.2,1.0"), "4 gains for 3 joints")
    _refused(tmp_path, cols, spec.replace("timestamp", "stamp"), "no column 'stamp'")
    bad = dict(cols)
    bad["actual_q_1"] = [*cols["actual_q_1"][:4], float("nan"), *cols["actual_q_1"][5:]]
    _refused(tmp_path, bad, spec, "(line 6, column 'actual_q_1'): non-finite value nan")
    bad = dict(cols)
    bad["actual_current_0"] = ["x", *cols["actual_current_0"][1:]]
    _refused(tmp_path, bad, spec, "(line 2, column 'actual_current_0'): non-numeric "
             "value 'x'")


def test_parquet_log(tmp_path):
    pa = pytest.importorskip("pyarrow")
    import pyarrow.parquet as pq

    t, q, qd, current, cols = vendor_log(jitter_ms=0.0)
    pq.write_table(pa.table(cols), tmp_path / "ur.parquet")
    rec = load_any(tmp_path / "ur.parquet", column_map=SPEC)
    np.testing.assert_array_equal(rec.q, q)
    np.testing.assert_allclose(rec.tau, current * np.array(GAINS))
    with pytest.raises(RecordingError, match="needs a column map"):
        load_any(tmp_path / "ur.parquet")


def test_pwmp_import_of_a_vendor_log(tmp_path, capsys):
    t, q, qd, current, cols = vendor_log()
    path = write_csv(tmp_path / "ur.csv", cols)
    out = tmp_path / "ur-pwmp.csv"
    assert main(["import", str(path), str(out), "--map", SPEC, "--resample"]) == 0
    assert "step 0.008" in capsys.readouterr().out
    rec = load_recording(out)
    np.testing.assert_allclose(np.diff(rec.t), np.diff(rec.t)[0], rtol=1e-9)
    np.testing.assert_allclose(rec.tau[:, 0], (0.3 * rec.t + 0.1) * 10.0, atol=1e-9)
    rc = main(["import", str(path), str(out), "--map", SPEC])
    err = capsys.readouterr().err.strip().splitlines()[-1]
    assert rc == 2 and err.startswith("pwmp import: ") and "irregular sampling" in err


def test_documented_defaults_come_from_the_code():
    import inspect
    import pathlib

    from pwmp.models.io.timeline import DT_TOLERANCE, GAP_STEPS

    text = (pathlib.Path(__file__).parents[1] / "docs" / "connecting.md").read_text()
    assert f"within **{DT_TOLERANCE * 100:g} %** of the median step" in text
    assert f"longer than **{GAP_STEPS:g} median steps**" in text
    assert inspect.signature(load_recording).parameters["dt_tolerance"].default \
        == DT_TOLERANCE
