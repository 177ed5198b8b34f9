"""Checks shared by the payload-range tests (a second direction, tools): each
polynomial's signed residual on a recording, and the residual plan against its
definition, one row against a batch, the model file's round trip and its schema, and
the refusal of an axis short of a polynomial."""

from __future__ import annotations

import dataclasses

import msgpack
import numpy as np
import pytest
from pwmp.models.core.errors import PwmpError


def polynomial_residuals(model, rec) -> tuple[list[np.ndarray], np.ndarray]:
    """([y − P_j (n, A) for every polynomial j], the rows with features) of ``model``
    on ``rec``: what its payload range is handed, the load-friction term included (on
    P_0, as the model computes it), before the domain test."""
    X, valid = model.features.transform(rec)
    X = X[valid]
    tau = model.features.torque(rec)[valid]
    Xn = model.normalise(X)
    d = []
    for a in model.axes:
        P = a.polyset.predict_all(Xn)
        if model.load_friction is not None:
            P = P + model.load_friction.term(P[:, 0], X, a.axis)[:, None]
        d.append(tau[:, a.axis - 1:a.axis] / a.y_scale - P)
    return [np.column_stack([x[:, j] for x in d]) for j in range(d[0].shape[1])], valid


def check_plan_and_file(model, rec, tmp_path, schema: int) -> None:
    """``model`` (fitted on ``rec``) computes the same errors by its residual plan and
    by the axis-by-axis definition, row by row and in a batch; its file is schema
    ``schema`` and loads to the same errors; one polynomial fewer on axis 1 is refused
    in one line naming the count."""
    from pwmp.models.core.modelfile import load_model, save_model

    X, valid = model.features.transform(rec)
    X, tau = X[valid][:400], model.features.torque(rec)[valid][:400]
    batch = model.detection_errors(X, tau)
    generic = model._detection_errors_generic(X, tau)
    assert all(np.array_equal(a, b, equal_nan=True) for a, b in zip(batch, generic))
    for i in (0, 123, 399):
        one = model.detection_errors(X[i:i + 1], tau[i:i + 1])
        np.testing.assert_allclose(np.hstack(one)[0], np.hstack(batch)[i], rtol=1e-12)
    path = tmp_path / "model.pwmp"
    save_model(model, path)
    assert msgpack.unpackb(path.read_bytes(), raw=False)["schema"] == schema
    back = load_model(path)
    assert back.payload == model.payload
    assert all(np.array_equal(a, b, equal_nan=True) for a, b in
               zip(back.candidate_errors(X, tau), model.candidate_errors(X, tau)))
    k = model.payload.n_polynomials
    ps = model.axes[0].polyset
    short = dataclasses.replace(model.axes[0], polyset=type(ps)(
        model.library, ps.terms[:k - 1], ps.coefs[:k - 1]))
    with pytest.raises(PwmpError, match=f"axis 1 holds {k - 1} polynomials, not the {k}"):
        dataclasses.replace(model, axes=[short] + model.axes[1:])
