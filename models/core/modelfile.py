"""The model file: versioned msgpack of plain data with a SHA-256 checksum, never pickle.

Layout: an outer msgpack map ``{"format": "pwmp-model", "schema": 1, "sha256": hex,
"body": bytes}``; ``body`` is the msgpack of the model. The model id is the first 12
hex digits of a hash of what the model computes (metadata and timings left out), so
two fits of the same data with the same configuration and seed share an id.

Per axis the records of :mod:`pwmp.models.core.records` are stored as their plain
maps: ``fit`` (:class:`FitInfo`), ``calibration`` (:class:`AxisCalibration`) and
``noise`` (:class:`~pwmp.models.core.noise.NoiseScale`, ``{}`` when none). An axis
without polynomial is stored as an empty ``polynomials`` list (``domains`` null) with
the calibration record ``{"unmonitored": ...}`` (files before it hold an ``error``
record there; both load and are watched alike). ``domain_features`` lists the feature
columns bounding the axis' training domain; files without it (written before) bound it
by every feature the axis' terms use.

A model with a continuous payload range (:mod:`pwmp.models.core.payload`) stores it as
``payload`` ({lo, hi, weights}, and ``second`` [s_lo, s_hi] with a second direction)
and is written as schema 2: its polynomials per axis are P_0, P_1 (and P_2) of one
estimated mass (and coordinate), not eq. (5)'s candidates, so a reader of schema 1
(which would take their min) must refuse it. A model with load-dependent friction
(:mod:`pwmp.models.core.load_friction`) stores ``load_friction`` ({mu, eps}) and is
written as schema 3: a reader of schema 2 would take its residuals on τ instead of the
effective torque. A model that tracks the drives' warm-up (:mod:`pwmp.models.core.warmup`)
stores ``warmup`` and is written as schema 4: a reader of schema 3 would leave the drift
in its residuals. A payload range with tools (``payload.tools``, a pair of polynomials
per tool) is written as schema 5: a reader of schema 4 would take the second tool's
pair for a second direction. Every other model is schema 1.

th is stored once, in ``metadata.fit_config``. Files written before that also repeat
it in each axis' ``fit`` map; it is read and dropped (the file is still schema 1:
every key a schema-1 reader needs is written, with the same meaning, and ``fit`` is
outside the model id).
"""

from __future__ import annotations

import hashlib
import os
from pathlib import Path

import msgpack
import numpy as np

from pwmp.models.core.errors import ModelFileError, PwmpError
from pwmp.models.core.features import FeatureSpec, Normalizer
from pwmp.models.core.library import FeatureLibrary
from pwmp.models.core.load_friction import LoadFriction
from pwmp.models.core.model import AxisModel, PwmpModel
from pwmp.models.core.noise import NoiseScale
from pwmp.models.core.payload import PayloadRange
from pwmp.models.core.plaindata import plain
from pwmp.models.core.polyset import PolynomialSet
from pwmp.models.core.records import AxisCalibration, FitInfo
from pwmp.models.core.warmup import WarmupTracker

FORMAT = "pwmp-model"
SCHEMA_VERSION = 5
#: the schema of a model that tracks the drives' warm-up (and has no tools)
SCHEMA_WARMUP = 4
#: the schema of a model with load friction and no warm-up tracking
SCHEMA_LOAD = 3
#: the schema of a model without a payload range (what every reader of schema 1 reads)
SCHEMA_PLAIN = 1
#: the schema of a model with a payload range and no load friction
SCHEMA_PAYLOAD = 2
MAX_FILE_BYTES = 256 * 1024 * 1024


def model_to_dict(model: PwmpModel) -> dict:
    return plain({
        "features": model.features.to_dict(),
        "normalizer": model.normalizer.to_dict(),
        "library": model.library.to_dict(),
        "x_lo": model.x_lo, "x_hi": model.x_hi,
        "axes": [{"axis": a.axis, "y_scale": a.y_scale, "y_ref": a.y_ref,
                  "polyset": a.polyset.to_dict(), "fit": a.fit.to_dict(),
                  "calibration": a.calibration.to_dict(),
                  "noise": {} if a.noise is None else a.noise.to_dict(),
                  **({} if a.domain_features is None
                     else {"domain_features": list(a.domain_features)})}
                 for a in model.axes],
        **({} if model.payload is None else {"payload": model.payload.to_dict()}),
        **({} if model.load_friction is None
           else {"load_friction": model.load_friction.to_dict()}),
        **({} if model.warmup is None else {"warmup": model.warmup.to_dict()}),
        "metadata": model.metadata,
    }, keep_nonfinite=True)  # msgpack stores inf/nan exactly


def model_from_dict(d: dict, model_id: str = "") -> PwmpModel:
    library = FeatureLibrary.from_dict(d["library"])
    axes = [AxisModel(axis=int(a["axis"]),
                      polyset=PolynomialSet.from_dict(a["polyset"], library),
                      y_scale=float(a["y_scale"]), y_ref=float(a["y_ref"]),
                      fit=FitInfo.from_dict(a.get("fit") or {}),
                      calibration=AxisCalibration.from_dict(a.get("calibration") or {}),
                      noise=(NoiseScale.from_dict(a["noise"]) if a.get("noise")
                             else None),
                      domain_features=_domain_features(a, library))
            for a in d["axes"]]
    return PwmpModel(features=FeatureSpec.from_dict(d["features"]),
                     normalizer=Normalizer.from_dict(d["normalizer"]), library=library,
                     axes=axes, x_lo=np.asarray(d["x_lo"], dtype=float),
                     x_hi=np.asarray(d["x_hi"], dtype=float),
                     metadata=d.get("metadata", {}), model_id=model_id,
                     payload=(PayloadRange.from_dict(d["payload"]) if d.get("payload")
                              else None),
                     load_friction=(LoadFriction.from_dict(d["load_friction"])
                                    if d.get("load_friction") else None),
                     warmup=(WarmupTracker.from_dict(d["warmup"]) if d.get("warmup")
                             else None))


def _domain_features(a: dict, library: FeatureLibrary) -> tuple[int, ...] | None:
    """An axis' ``domain_features`` (None in files written before them: every feature
    its terms use, :meth:`PwmpModel.axis_domain_mask`)."""
    cols = a.get("domain_features")
    if cols is None:
        return None
    cols = tuple(int(c) for c in cols)
    if any(not 0 <= c < library.n_features_in_ for c in cols):
        raise PwmpError(f"axis {a.get('axis')}: domain feature outside 0.."
                        f"{library.n_features_in_ - 1}")
    return cols


def model_id_of(d: dict) -> str:
    """Id of what the model computes: a hash of everything but metadata and timings.

    Two fits with the same data, configuration and seed get the same id.
    """
    functional = {k: v for k, v in d.items() if k != "metadata"}
    functional["axes"] = [{k: v for k, v in a.items() if k != "fit"}
                          for a in d["axes"]]
    return hashlib.sha256(msgpack.packb(functional, use_bin_type=True)).hexdigest()[:12]


def dumps(model: PwmpModel) -> tuple[bytes, str]:
    """Serialise; returns the file bytes and the model id."""
    d = model_to_dict(model)
    body = msgpack.packb(d, use_bin_type=True)
    digest = hashlib.sha256(body).hexdigest()
    schema = (SCHEMA_VERSION if model.payload is not None and model.payload.tools
              else SCHEMA_WARMUP if model.warmup is not None
              else SCHEMA_LOAD if model.load_friction is not None
              else SCHEMA_PLAIN if model.payload is None else SCHEMA_PAYLOAD)
    outer = msgpack.packb({"format": FORMAT, "schema": schema,
                           "sha256": digest, "body": body}, use_bin_type=True)
    return outer, model_id_of(d)


def save_model(model: PwmpModel, path) -> str:
    """Write atomically (temp file + rename); sets and returns ``model.model_id``."""
    data, model_id = dumps(model)
    path = Path(path)
    tmp = path.with_name(f".{path.name}.tmp{os.getpid()}")
    tmp.write_bytes(data)
    os.replace(tmp, path)
    model.model_id = model_id
    return model_id


def loads(data: bytes, where: str = "<bytes>") -> PwmpModel:
    """Parse and check model bytes; raise :class:`ModelFileError` naming the problem."""
    try:
        outer = msgpack.unpackb(data, raw=False, strict_map_key=False)
    except Exception as exc:  # msgpack raises several types on truncation/garbage
        raise ModelFileError(where, f"not msgpack or truncated ({type(exc).__name__})")
    if not isinstance(outer, dict) or outer.get("format") != FORMAT:
        raise ModelFileError(where, "not a pwmp model file (missing format marker)")
    schema = outer.get("schema")
    if not isinstance(schema, int):
        raise ModelFileError(where, "schema version missing")
    if schema > SCHEMA_VERSION:
        raise ModelFileError(where, f"schema {schema} is newer than this pwmp "
                             f"(reads up to {SCHEMA_VERSION}); upgrade pwmp")
    if schema < 1:
        raise ModelFileError(where, f"unknown schema version {schema}")
    body = outer.get("body")
    if not isinstance(body, bytes):
        raise ModelFileError(where, "model body missing")
    digest = hashlib.sha256(body).hexdigest()
    if digest != outer.get("sha256"):
        raise ModelFileError(where, "checksum mismatch: the file is corrupted")
    try:
        d = msgpack.unpackb(body, raw=False, strict_map_key=False)
        return model_from_dict(d, model_id=model_id_of(d))
    except ModelFileError:
        raise
    except (PwmpError, KeyError, TypeError, ValueError) as exc:
        raise ModelFileError(where, f"inconsistent content ({exc})")


def load_model(path) -> PwmpModel:
    path = Path(path)
    try:
        size = path.stat().st_size
        if size > MAX_FILE_BYTES:
            raise ModelFileError(path, f"{size} bytes is larger than any model")
        data = path.read_bytes()
    except OSError as exc:
        raise ModelFileError(path, exc.strerror or str(exc))
    return loads(data, str(path))
