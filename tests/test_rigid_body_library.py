"""RigidBodyLibrary: the regressor's columns explain a zoo arm's torque, exactly."""

from __future__ import annotations

import re

import msgpack
import numpy as np
import pytest
from numpy.testing import assert_allclose, assert_array_equal

from pwmp.models.core.domain import base_dependence, periodic_features
from pwmp.models.core.errors import PwmpError
from pwmp.models.core.kinematics import SerialChain
from pwmp.models.core.library import (
    FeatureLibrary,
    ManipulatorLibrary,
    MonomialLibrary,
    make_library,
)
from pwmp.models.core.regressor import CHUNK_ROWS, joint_torque_regressor
from pwmp.models.core.rigid_body import RigidBodyLibrary, independent_columns


def _chain(kind):
    from pwmp.models.sim.arms import ARMS, robots_dir
    try:
        root = robots_dir()
    except PwmpError:
        pytest.skip("example-robot-data not installed")
    rel, n = ARMS[kind]
    return SerialChain.from_urdf(root / rel, n_axes=n)


def _scale(n):
    return np.concatenate([np.full(n, 2.5), np.full(n, 1.7), np.full(n, 6.0)])


def _library(kind, **kw):
    chain = _chain(kind)
    return make_library("rigid_body", degree=3, n_features=3 * chain.n,
                        chain=chain, x_scale=_scale(chain.n), **kw)


def _states(n, rows, seed):
    rng = np.random.default_rng(seed)
    return (rng.uniform(-np.pi, np.pi, (rows, n)), rng.uniform(-2, 2, (rows, n)),
            rng.uniform(-5, 5, (rows, n)))


def _round_trip(lib):
    return FeatureLibrary.from_dict(msgpack.unpackb(msgpack.packb(lib.to_dict())))


@pytest.mark.parametrize("kind", ["ur5", "panda"])
def test_axis_columns_explain_a_zoo_arm_with_tool_and_payload(kind):
    pytest.importorskip("pinocchio")
    from pwmp.models.sim.arms import ArmDynamics, Tool
    lib = _library(kind)
    n = lib.chain_.n
    dyn = ArmDynamics(kind, np.linspace(0.85, 1.15, n), (Tool(0.8, 0.07),))
    q, qd, qdd = _states(n, 400, 7)
    rotor, fv = np.linspace(0.1, 0.4, n), np.linspace(2.0, 5.0, n)
    tau = dyn.rigid_torque(q, qd, qdd, payload_kg=1.3, tool=0) + rotor * qdd + fv * qd
    Xn = np.concatenate([q, qd, qdd], axis=1) / _scale(n)
    for library in (lib, _round_trip(lib)):
        Phi = library.evaluate(Xn)
        for axis in range(1, n + 1):
            cols = library.axis_terms(axis)
            A = Phi[:, cols]
            y = tau[:, axis - 1]
            coef = np.linalg.lstsq(A, y, rcond=None)[0]
            rel = np.linalg.norm(A @ coef - y) / np.linalg.norm(y)
            assert rel < 1e-8, (kind, axis, rel)
            # without the axis' own columns the torque is not explained
            other = np.setdiff1d(np.arange(library.n_terms), cols)[:len(cols)]
            coef2 = np.linalg.lstsq(Phi[:, other], y, rcond=None)[0]
            assert np.linalg.norm(Phi[:, other] @ coef2 - y) / np.linalg.norm(y) > 1e-3


def test_base_on_normalised_features_is_the_regressor_on_physical_ones():
    lib = _library("xarm7")
    n = lib.chain_.n
    q, qd, qdd = _states(n, 50, 3)
    Xn = np.concatenate([q, qd, qdd], axis=1) / _scale(n)
    G = lib.base(Xn)
    Y = joint_torque_regressor(lib.chain_, q, qd, qdd)
    c = lib.columns_
    n_reg = c.shape[0]
    assert_allclose(G[:, :n_reg], Y[:, c[:, 0], 10 * c[:, 1] + c[:, 2]],
                    rtol=1e-12, atol=1e-12)
    assert_array_equal(G[:, n_reg:n_reg + 2 * n], Xn[:, n:])      # q̇_i, q̈_i
    G1 = lib.base_ones(Xn)
    assert_array_equal(G1[:, :-1], G)
    assert_array_equal(G1[:, -1], 1.0)


def test_friction_features_are_the_manipulator_librarys():
    lib = _library("ur5", friction_eps=(0.01, 0.1), stribeck=True)
    man = ManipulatorLibrary(axis_kinds=("R",) * 6, degree=1, friction_eps=(0.01, 0.1),
                             stribeck=True, q_scale=(2.5,) * 6).fit(18)
    Xn = np.concatenate(_states(6, 30, 4), axis=1) / _scale(6)
    k = 2 * 6 * 2                       # tanh and hump columns, 2 scales, 6 joints
    assert lib.base_names_[-k:] == man.base_names_[-k:]
    assert_array_equal(lib.base(Xn)[:, -k:], man.base(Xn)[:, -k:])


def test_base_does_not_depend_on_how_many_rows():
    lib = _library("panda")
    Xn = np.concatenate(_states(7, CHUNK_ROWS + 3, 5), axis=1) / _scale(7)
    G = lib.base(Xn)
    assert_array_equal(lib.base(Xn[-1:])[0], G[-1])
    assert_array_equal(lib.base(Xn[3:10]), G[3:10])


def test_round_trip_keeps_columns_and_values():
    lib = _library("ur10", stribeck=False, armature=False)
    back = _round_trip(lib)
    assert isinstance(back, RigidBodyLibrary)
    assert back.base_names_ == lib.base_names_
    assert_array_equal(back.columns_, lib.columns_)
    assert_array_equal(back.dependence_, lib.dependence_)
    Xn = np.concatenate(_states(6, 20, 6), axis=1)
    assert_array_equal(back.evaluate(Xn), lib.evaluate(Xn))
    assert not any(nm.startswith("qdd") for nm in back.base_names_)
    with pytest.raises(PwmpError, match="not a rigid-body library"):
        FeatureLibrary.from_dict({"kind": "rigid_body", "degree": 1})
    bad = lib.to_dict()
    bad["columns"] = [[2, 1, 0]]                    # link 2 does not move joint 3
    with pytest.raises(PwmpError, match="axis <= link"):
        FeatureLibrary.from_dict(bad)


def test_columns_are_a_basis_of_each_regressor_row():
    lib = _library("ur5")
    n = lib.chain_.n
    Y = joint_torque_regressor(lib.chain_, *_states(n, 300, 11))
    for i in range(n):
        kept = 10 * lib.columns_[lib.columns_[:, 0] == i, 1] + \
            lib.columns_[lib.columns_[:, 0] == i, 2]
        assert np.all(kept >= 10 * i)                  # only links i..n move joint i
        B = Y[:, i, kept]
        rank = np.linalg.matrix_rank(Y[:, i, :])
        assert np.linalg.matrix_rank(B) == rank == kept.size
        coef = np.linalg.lstsq(B, Y[:, i, :], rcond=None)[0]
        assert np.abs(B @ coef - Y[:, i, :]).max() < 1e-8
    # the last joint of a serial arm sees 7 functions of its link's 10 parameters
    assert int((lib.columns_[:, 0] == n - 1).sum()) == 7


def test_independent_columns_by_hand():
    rng = np.random.default_rng(0)
    a, b = rng.normal(size=(2, 50))
    M = np.stack([a, np.zeros(50), 2 * a, b, a - b, 1e-14 * b], axis=1)
    assert independent_columns(M) == [0, 3]


def test_axis_terms_are_the_constant_and_own_features():
    lib = _library("ur3")
    assert MonomialLibrary(2).fit(6).axis_terms(1) is None
    for axis in (1, 4, 6):
        terms = lib.axis_terms(axis)
        assert terms[0] == 0
        names = lib.term_names(terms)[1:]
        assert names and all(nm.startswith(f"Y{axis}[") or f"qd{axis}" in nm
                             or nm == f"qdd{axis}" for nm in names)
        assert f"qdd{axis}" in names and f"qd{axis}" in names


def test_domain_uses_the_explicit_dependence():
    lib = _library("ur5")
    dep = base_dependence(lib)
    assert dep is not None and dep.shape == (len(lib.base_names_), 18)
    assert_array_equal(dep, lib.dependence_)
    assert not dep[:, 0].any()           # the vertical first axis moves nothing
    assert periodic_features(lib) == {i: 2.5 for i in range(6)}
    # a feature marked unused does not change the base feature it is unused by
    Xn = np.concatenate(_states(6, 40, 9), axis=1) / _scale(6)
    G = lib.base(Xn)
    for k in (0, 5, 8, 14):
        moved = Xn.copy()
        moved[:, k] += 0.37
        changed = np.abs(lib.base(moved) - G).max(axis=0) > 1e-9
        assert not (changed & ~dep[:, k]).any()
        n_reg = lib.columns_.shape[0]      # (a saturated tanh need not move)
        assert changed[:n_reg][dep[:n_reg, k]].all()


def test_make_library_rejects_bad_settings():
    chain = _chain("ur5")
    with pytest.raises(PwmpError, match="differ from the URDF"):
        make_library("rigid_body", degree=1, n_features=18, chain=chain,
                     axis_kinds="RRRRRP")
    with pytest.raises(PwmpError, match="needs the arm's kinematic chain"):
        make_library("rigid_body", degree=1, n_features=18)
    with pytest.raises(PwmpError, match="needs 18 features"):
        make_library("rigid_body", degree=1, n_features=12, chain=chain)
    with pytest.raises(PwmpError, match="x_scale must hold 18"):
        make_library("rigid_body", degree=1, n_features=18, chain=chain, x_scale=[1.0])
    with pytest.raises(PwmpError, match="friction_eps"):
        make_library("rigid_body", degree=1, n_features=18, chain=chain,
                     friction_eps=(0.0,))
    lib = make_library("rigid_body", degree=1, n_features=18, chain=chain.to_dict(),
                       axis_kinds="RRRRRR")
    assert lib.degree == 1 and lib.n_terms == len(lib.base_names_) + 1


@pytest.mark.parametrize("kind", ["ur5", "panda"])
def test_parameter_map_writes_every_links_parameters_in_each_axis_terms(kind):
    """L θ on an axis' regressor terms is τ_a = Y_a θ for any θ of every link, and
    the terms θ does not set are the constant, friction and armature ones."""
    lib = _library(kind)
    n = lib.chain_.n
    q, qd, qdd = _states(n, 300, 5)
    X = np.hstack([q, qd, qdd]) / _scale(n)
    theta = np.random.default_rng(6).normal(size=10 * n)
    Y = joint_torque_regressor(lib.chain_, q, qd, qdd)
    for axis in range(1, n + 1):
        terms = lib.axis_terms(axis)
        L, free = lib.parameter_map(axis, terms)
        assert L.shape == (terms.size, 10 * n)
        want = Y[:, axis - 1, :] @ theta
        assert_allclose(lib.evaluate(X, terms) @ (L @ theta), want,
                        atol=1e-8 * max(1.0, np.abs(want).max()))
        assert not L[free].any()
        names = [lib.term_names(terms)[i] for i in free]
        assert "1" in names and f"qd{axis}" in names and f"qdd{axis}" in names
        assert not any(nm.startswith("Y") for nm in names), names
        # the last link's columns are context_directions' T
        T, _ = lib.context_directions(axis, terms)
        assert_allclose(L[:, 10 * (n - 1):], T, atol=1e-9 * max(1.0, np.abs(T).max()))


@pytest.mark.parametrize("kind", ["ur5", "panda"])
def test_context_directions_write_a_last_link_change_in_each_axis_terms(kind):
    lib = _library(kind)
    n = lib.chain_.n
    q, qd, qdd = _states(n, 300, 3)
    X = np.hstack([q, qd, qdd]) / _scale(n)
    dtheta = np.random.default_rng(4).normal(size=10)   # any change of θ_n
    Y = joint_torque_regressor(lib.chain_, q, qd, qdd)
    for axis in range(1, n + 1):
        terms = lib.axis_terms(axis)
        T, fric = lib.context_directions(axis, terms)
        assert T.shape == (terms.size, 10)
        want = Y[:, axis - 1, 10 * (n - 1):] @ dtheta   # the torque change of axis
        assert_allclose(lib.evaluate(X, terms) @ (T @ dtheta), want,
                        atol=1e-8 * max(1.0, np.abs(want).max()))
        names = [lib.term_names(terms)[i] for i in fric]
        # the joint's own viscous and friction features, neither its rotor inertia
        # nor another joint's
        assert f"qd{axis}" in names and f"qdd{axis}" not in names
        assert len(names) > 1 and all(
            set(re.findall(r"qd(\d+)", nm)) == {str(axis)} for nm in names), names
