"""The model file: bit-identical round trip, stable ids, every corruption named."""

from __future__ import annotations

from dataclasses import FrozenInstanceError
from pathlib import Path

import msgpack
import numpy as np
import pytest
from numpy.testing import assert_array_equal

from pwmp.models.core.errors import ModelFileError, PwmpError
from pwmp.models.fit.fitting import FitConfig, fit_model
from pwmp.models.core.library import MonomialLibrary
from pwmp.models.core.modelfile import (
    SCHEMA_PLAIN,
    dumps,
    load_model,
    loads,
    model_id_of,
    model_to_dict,
    save_model,
)
from pwmp.models.core.calibration import axis_eta
from pwmp.models.core.polyset import PolynomialSet, min_candidate
from pwmp.models.core.records import (
    AxisCalibration,
    CalibrationConfig,
    MetricSpec,
    fitted_th,
)
from pwmp.models.core.threshold import EtaCalibration
from pwmp.models.sim.simulate import simulate

CFG = {"th": 0.3, "degree": 2, "jobs": 1, "max_iter": 200}


@pytest.fixture(scope="module")
def rec():
    return simulate(3, 10.0, seed=11)


@pytest.fixture(scope="module")
def model(rec):
    return fit_model(rec, FitConfig(**CFG))


@pytest.fixture(scope="module")
def inputs(model, rec):
    X, valid = model.features.transform(rec)
    return X[valid], rec.tau[valid]


@pytest.fixture
def saved(model, tmp_path):
    path = tmp_path / "m.pwmp"
    model_id = save_model(model, path)
    return path, model_id


def test_round_trip_is_bit_identical(model, inputs, saved):
    path, model_id = saved
    assert len(model_id) == 12 and model.model_id == model_id
    back = load_model(path)
    assert back.model_id == model_id
    X, tau = inputs
    r0, r1 = model.residuals(X, tau), back.residuals(X, tau)
    assert r0.shape == (X.shape[0], 4) and np.isfinite(r0).mean() > 0.9
    assert_array_equal(r1, r0)
    for a, b in zip(model.axes, back.axes):
        assert (a.axis, a.y_scale, a.y_ref) == (b.axis, b.y_scale, b.y_ref)
        assert a.n_models == b.n_models and a.n_coeffs == b.n_coeffs
    assert back.features == model.features
    assert_array_equal(back.normalizer.scale_, model.normalizer.scale_)
    assert_array_equal(back.x_lo, model.x_lo)
    assert back.metadata["training"] == model.metadata["training"]
    # saving the loaded model again gives the same bytes
    assert dumps(back)[0] == path.read_bytes()


def test_save_is_atomic_and_leaves_no_temp_file(saved):
    path, _ = saved
    assert sorted(p.name for p in path.parent.iterdir()) == [path.name]


def _raises(path, *fragments):
    with pytest.raises(ModelFileError) as info:
        load_model(path)
    msg = str(info.value)
    assert str(path) in msg and "not a usable pwmp model" in msg
    for f in fragments:
        assert f in msg, msg
    return msg


def test_truncated_file(saved):
    path, _ = saved
    data = path.read_bytes()
    for cut in (len(data) // 2, len(data) - 1, 3):
        path.write_bytes(data[:cut])
        _raises(path, "truncated")


def test_bit_flipped_file(saved):
    path, _ = saved
    data = bytearray(path.read_bytes())
    data[len(data) - 200] ^= 0x10  # inside the body (the last field of the map)
    path.write_bytes(bytes(data))
    _raises(path, "checksum mismatch", "corrupted")


def test_file_that_is_not_msgpack(tmp_path):
    path = tmp_path / "data.csv"
    path.write_text("trajectory,t,q1,tau1\n0,0.0,0.1,0.2\n")
    _raises(path, "not msgpack")


def test_empty_file(tmp_path):
    path = tmp_path / "empty.pwmp"
    path.write_bytes(b"")
    _raises(path, "not msgpack")


def test_msgpack_map_without_marker(tmp_path):
    path = tmp_path / "other.msgpack"
    path.write_bytes(msgpack.packb({"schema": 1, "body": b"x"}, use_bin_type=True))
    _raises(path, "missing format marker")
    path.write_bytes(msgpack.packb([1, 2, 3]))
    _raises(path, "missing format marker")


def test_newer_schema_version(saved):
    path, _ = saved
    outer = msgpack.unpackb(path.read_bytes(), raw=False)
    assert outer["schema"] == SCHEMA_PLAIN   # no payload range: what schema-1 readers read
    outer["schema"] = 99
    path.write_bytes(msgpack.packb(outer, use_bin_type=True))
    _raises(path, "schema 99", "upgrade pwmp")
    outer["schema"] = 0
    path.write_bytes(msgpack.packb(outer, use_bin_type=True))
    _raises(path, "schema version 0")
    del outer["schema"]
    path.write_bytes(msgpack.packb(outer, use_bin_type=True))
    _raises(path, "schema version missing")


def _write_body(path, d: dict):
    """A model file around the body ``d``, with a valid checksum."""
    import hashlib

    body = msgpack.packb(d, use_bin_type=True)
    path.write_bytes(msgpack.packb({"format": "pwmp-model", "schema": 1,
                                    "sha256": hashlib.sha256(body).hexdigest(),
                                    "body": body}, use_bin_type=True))
    return path


def test_valid_checksum_inconsistent_content(model, tmp_path):
    d = model_to_dict(model)
    del d["library"]
    _raises(_write_body(tmp_path / "bad.pwmp", d), "inconsistent content")


def test_missing_file(tmp_path):
    _raises(tmp_path / "nope.pwmp", "No such file")


def test_loads_names_its_source():
    with pytest.raises(ModelFileError, match="<bytes>"):
        loads(b"\x81")


# --------------------------------------------------------------------- model ids

def test_same_seed_same_model_id(model, rec):
    again = fit_model(rec, FitConfig(**CFG))
    assert dumps(again)[1] == dumps(model)[1]
    other = fit_model(rec, FitConfig(**CFG, seed=5))
    assert dumps(other)[1] != dumps(model)[1]


def test_model_id_ignores_metadata_and_timings(model):
    d = model_to_dict(model)
    base = model_id_of(d)
    d["metadata"]["created_unix"] = 0.0
    d["axes"][0]["fit"]["fit_seconds"] = 123.0
    assert model_id_of(d) == base
    d["axes"][0]["polyset"]["polynomials"][0]["coefs"][0] += 1e-12
    assert model_id_of(d) != base


# ----------------------------------------------------------------- PolynomialSet

def test_polyset_dict_round_trip(model, inputs):
    X, tau = inputs
    Xn = model.normalise(X)
    for a in model.axes:
        ps = a.polyset
        back = PolynomialSet.from_dict(ps.to_dict(), model.library)
        assert back.n_models == ps.n_models and back.n_coeffs == ps.n_coeffs
        for t0, t1, c0, c1 in zip(ps.terms, back.terms, ps.coefs, back.coefs):
            assert_array_equal(t1, t0)
            assert_array_equal(c1, c0)
        assert_array_equal(back.domains, ps.domains)
        y = tau[:, a.axis - 1] / a.y_scale
        assert_array_equal(back.residual(Xn, y), ps.residual(Xn, y))


def test_polyset_without_domains_round_trip():
    lib = MonomialLibrary(degree=2).fit(3)
    ps = PolynomialSet(lib, [np.array([0, 4]), np.array([1])],
                       [np.array([1.0, -2.0]), np.array([0.5])])
    d = ps.to_dict()
    assert d["domains"] is None
    assert d["polynomials"][0]["exponents"] == [[0, 0, 0], [2, 0, 0]]
    back = PolynomialSet.from_dict(d, lib)
    X = np.random.default_rng(0).uniform(-1, 1, (10, 3))
    assert_array_equal(back.predict_all(X), ps.predict_all(X))
    assert back.domains is None


def test_polyset_from_dict_unknown_monomial():
    lib = MonomialLibrary(degree=2).fit(3)
    d = {"polynomials": [{"exponents": [[3, 0, 0]], "coefs": [1.0]}], "domains": None}
    with pytest.raises(PwmpError, match="lacks"):
        PolynomialSet.from_dict(d, lib)


@pytest.mark.parametrize("terms, coefs, domains", [
    ([np.array([0])], [], None),
    ([np.array([0, 1])], [np.array([1.0])], None),
    ([np.array([99])], [np.array([1.0])], None),
    ([np.array([0])], [np.array([1.0])], np.zeros((1, 2, 2))),
])
def test_polyset_rejects_inconsistent_parts(terms, coefs, domains):
    lib = MonomialLibrary(degree=2).fit(3)
    with pytest.raises(PwmpError):
        PolynomialSet(lib, terms, coefs, domains)


# ------------------------------------------------- records, and files written before

DATA = Path(__file__).parent / "data"


def _body(path) -> dict:
    outer = msgpack.unpackb(Path(path).read_bytes(), raw=False, strict_map_key=False)
    return msgpack.unpackb(outer["body"], raw=False, strict_map_key=False)


def test_a_file_written_before_the_typed_records_loads_to_what_it_computed(tmp_path):
    """tests/data/model_schema1.pwmp was written at commit 46ccd96 (dict records, th in
    every axis' fit map); it loads to the same residuals, e/σ and η, bit for bit."""
    old = load_model(DATA / "model_schema1.pwmp")
    ref = np.load(DATA / "model_schema1.npz")
    assert old.model_id == str(ref["model_id"])
    assert_array_equal(old.residuals(ref["X"], ref["tau"]), ref["residuals"])
    det = np.stack([min_candidate(c)
                    for c in old.detection_errors(ref["X"], ref["tau"])], axis=1)
    assert_array_equal(det, ref["detection"])
    assert_array_equal([axis_eta(a) for a in old.axes], ref["eta"])
    assert np.isfinite(ref["eta"][:3]).all() and old.axes[3].calibration.unmonitored
    assert [a.noise is not None for a in old.axes] == [True, True, True, False]
    # written again by this version: same id and content, th no longer repeated
    path = tmp_path / "again.pwmp"
    assert save_model(old, path) == old.model_id
    before, after = _body(DATA / "model_schema1.pwmp"), _body(path)
    assert [a["fit"].pop("th") for a in before["axes"]] == [0.3, 0.3, 0.3, 1e-4]
    assert after == before            # every other key and value as written before
    assert old.axes[0].fit.history and old.axes[0].fit.n_iter > 0
    assert after["metadata"]["fit_config"]["th"] == [0.3, 0.3, 0.3, 1e-4]
    assert [fitted_th(old, a.axis) for a in old.axes] == [0.3, 0.3, 0.3, 1e-4]


def test_th_is_stored_once(model, saved):
    path, _ = saved
    body = _body(path)
    assert all("th" not in a["fit"] for a in body["axes"])
    assert body["metadata"]["fit_config"]["th"] == CFG["th"]
    assert [fitted_th(model, a.axis) for a in model.axes] == [CFG["th"]] * 4


def test_records_are_frozen_and_round_trip(model):
    cal = AxisCalibration(metric=MetricSpec("mean", 50),
                          eta=EtaCalibration("eq2", 0.01, 2, 0.1, 0.01, 1.1, 9),
                          config=CalibrationConfig(window=50),
                          train_false_alarm_rate=0.0)
    for rec in (cal, AxisCalibration(unmonitored="no polynomial"),
                AxisCalibration(error="too short", config=CalibrationConfig()),
                AxisCalibration(), model.axes[0].fit):
        assert type(rec).from_dict(rec.to_dict()) == rec
        with pytest.raises(FrozenInstanceError):
            rec.error = "changed"
    assert list(cal.to_dict()) == ["metric", "eta", "config", "train_false_alarm_rate"]
    assert cal.calibrated and not AxisCalibration(unmonitored="x").calibrated
    assert model.axes[0].fit.n_train == model.metadata["training"]["n_samples"]


def test_a_record_with_unknown_keys_is_refused(model, tmp_path):
    for where, bad in (("calibration", {"eta": {}, "colour": "red"}),
                       ("fit", {"n_iter": 3, "speed": 1}),
                       ("calibration", {"metric": {"name": "mean"}})):
        d = model_to_dict(model)
        d["axes"][0][where] = bad
        _raises(_write_body(tmp_path / "bad.pwmp", d), "inconsistent content")
