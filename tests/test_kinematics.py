"""SerialChain from URDFs and the joint-torque regressor, against Pinocchio."""

from __future__ import annotations

import msgpack
import numpy as np
import pytest
from numpy.testing import assert_allclose

from pwmp.models.core.errors import PwmpError
from pwmp.models.core.kinematics import SerialChain
from pwmp.models.core.regressor import CHUNK_ROWS, joint_torque_regressor


def _states(n, rows, seed):
    rng = np.random.default_rng(seed)
    return (rng.uniform(-np.pi, np.pi, (rows, n)), rng.normal(size=(rows, n)),
            rng.normal(size=(rows, n)))


def _check_against_pinocchio(pin, model, chain, seed, rows=6):
    """Y equals computeJointTorqueRegressor; Y θ equals rnea (θ of the model)."""
    data = model.createData()
    q, qd, qdd = _states(chain.n, rows, seed)
    Y = joint_torque_regressor(chain, q, qd, qdd)
    theta = np.concatenate([model.inertias[j].toDynamicParameters()
                            for j in range(1, model.njoints)])
    for k in range(rows):
        qk = _pin_configuration(model, q[k])
        ref = pin.computeJointTorqueRegressor(model, data, qk, qd[k], qdd[k])
        assert_allclose(Y[k], ref, rtol=0, atol=1e-9)
        assert_allclose(Y[k] @ theta, pin.rnea(model, data, qk, qd[k], qdd[k]),
                        rtol=0, atol=1e-9)


def _pin_configuration(model, q):
    """Pinocchio's q of joint angles: (cos, sin) for a continuous joint (nq 2)."""
    out = []
    for j in range(1, model.njoints):
        a = q[model.joints[j].idx_v]
        out += [np.cos(a), np.sin(a)] if model.joints[j].nq == 2 else [a]
    return np.array(out)


def _arm_kinds():
    from pwmp.models.sim.arms import ARMS
    return sorted(ARMS)


@pytest.mark.parametrize("kind", _arm_kinds())
def test_regressor_equals_pinocchio_on_zoo_arms(kind):
    pin = pytest.importorskip("pinocchio")
    from pwmp.models.sim.arms import ARMS, load_arm, robots_dir
    try:
        root = robots_dir()
    except PwmpError:
        pytest.skip("example-robot-data not installed")
    rel, n = ARMS[kind]
    chain = SerialChain.from_urdf(root / rel, n_axes=n)
    assert chain.n == n and chain.kinds == "R" * n
    _check_against_pinocchio(pin, load_arm(kind), chain, seed=n)


def test_joints_selection_locks_the_others_at_zero():
    pin = pytest.importorskip("pinocchio")
    from pwmp.models.sim.arms import ARMS, robots_dir
    path = robots_dir() / ARMS["ur5"][0]
    names = ["shoulder_lift_joint", "elbow_joint", "wrist_2_joint"]
    chain = SerialChain.from_urdf(path, joints=names)
    assert chain.names == tuple(names)
    full = pin.buildModelFromUrdf(str(path))
    lock = [full.getJointId(j) for j in full.names[1:] if j not in names]
    model = pin.buildReducedModel(full, lock, np.zeros(full.nq))
    _check_against_pinocchio(pin, model, chain, seed=3)


def test_panda_fingers_are_rigid():
    from pwmp.models.sim.arms import ARMS, robots_dir
    path = robots_dir() / ARMS["panda"][0]
    expected = tuple(f"panda_joint{i}" for i in range(1, 8))
    assert SerialChain.from_urdf(path, n_axes=7).names == expected
    assert SerialChain.from_urdf(path).names == expected      # stops at the branch
    with pytest.raises(PwmpError, match="branches .* joints="):
        SerialChain.from_urdf(path, n_axes=8)
    with pytest.raises(PwmpError, match="mimic"):
        SerialChain.from_urdf(path, joints=[*expected, "panda_finger_joint2"])


_LINK = """<link name="{name}"><inertial><origin xyz="{c}" rpy="0.1 -0.2 0.3"/>
<mass value="{m}"/><inertia ixx="0.03" ixy="0.001" ixz="-0.002" iyy="0.05" iyz="0.003"
izz="0.04"/></inertial></link>"""


def _tiny_urdf(tmp_path, second="prismatic", axis2="1 0 0", extra=""):
    links = "".join(_LINK.format(name=f"l{i}", c=f"0.1 {0.02 * i} -0.05", m=1.0 + i)
                    for i in range(4))
    joints = f"""
<joint name="j1" type="revolute"><parent link="l0"/><child link="l1"/>
 <origin xyz="0 0 0.3" rpy="0 0 0.2"/><axis xyz="0 0 1"/>
 <limit lower="-3" upper="3" effort="1" velocity="1"/></joint>
<joint name="j2" type="{second}"><parent link="l1"/><child link="l2"/>
 <origin xyz="0.2 0.05 0" rpy="0.3 0.1 -0.4"/><axis xyz="{axis2}"/>
 <limit lower="-0.5" upper="0.5" effort="1" velocity="1"/></joint>
<joint name="j3" type="continuous"><parent link="l2"/><child link="l3"/>
 <origin xyz="0 0.1 0.25" rpy="1.5708 0 0"/><axis xyz="0 0.6 0.8"/></joint>"""
    path = tmp_path / "tiny.urdf"
    path.write_text(f'<robot name="tiny">{links}{joints}{extra}</robot>')
    return path


def test_prismatic_joint_matches_pinocchio(tmp_path):
    pin = pytest.importorskip("pinocchio")
    path = _tiny_urdf(tmp_path)
    chain = SerialChain.from_urdf(path)
    assert chain.kinds == "RPR" and chain.names == ("j1", "j2", "j3")
    assert_allclose(chain.lower, [-3, -0.5, -np.pi])
    _check_against_pinocchio(pin, pin.buildModelFromUrdf(str(path)), chain, seed=5)


def test_prismatic_by_hand(tmp_path):
    """One prismatic joint along the base z axis: τ = m (q̈ + g) (m column only)."""
    path = tmp_path / "slide.urdf"
    path.write_text('<robot name="s"><link name="a"/><link name="b"/>'
                    '<joint name="z" type="prismatic"><parent link="a"/>'
                    '<child link="b"/><axis xyz="0 0 1"/></joint></robot>')
    chain = SerialChain.from_urdf(path)
    q, qd, qdd = np.array([[0.3]]), np.array([[1.5]]), np.array([[-2.0]])
    Y = joint_torque_regressor(chain, q, qd, qdd)[0, 0]
    assert_allclose(Y, [-2.0 + 9.81, 0, 0, 0, 0, 0, 0, 0, 0, 0], atol=1e-12)


@pytest.mark.parametrize("mutate, message", [
    (lambda p: p.with_name("missing.urdf"), "URDF not found"),
    (lambda p: (p.write_text("<robot"), p)[1], "not a readable URDF"),
])
def test_from_urdf_file_errors(tmp_path, mutate, message):
    path = mutate(_tiny_urdf(tmp_path))
    with pytest.raises(PwmpError, match=message) as err:
        SerialChain.from_urdf(path)
    assert "\n" not in str(err.value)


@pytest.mark.parametrize("kwargs, message", [
    ({"second": "floating"}, "type 'floating'"),
    ({"second": "planar"}, "type 'planar'"),
    ({"axis2": "0 0 0"}, "axis of zero length"),
    ({"axis2": "1 0"}, "expected 3 numbers"),
])
def test_from_urdf_bad_joints(tmp_path, kwargs, message):
    with pytest.raises(PwmpError, match=message) as err:
        SerialChain.from_urdf(_tiny_urdf(tmp_path, **kwargs))
    assert "\n" not in str(err.value)


def test_from_urdf_selection_errors(tmp_path):
    path = _tiny_urdf(tmp_path)
    with pytest.raises(PwmpError, match="no joint named 'nope'"):
        SerialChain.from_urdf(path, joints=["j1", "nope"])
    with pytest.raises(PwmpError, match="2 joints named for 3 axes"):
        SerialChain.from_urdf(path, joints=["j1", "j2"], n_axes=3)
    assert SerialChain.from_urdf(path, joints=["j1", "j3"], n_axes=2).kinds == "RR"
    with pytest.raises(PwmpError, match="not in order"):
        SerialChain.from_urdf(path, joints=["j3", "j1"])
    with pytest.raises(PwmpError, match="only 3 movable joints"):
        SerialChain.from_urdf(path, n_axes=4)
    mimic = ('<link name="l4"/><joint name="j4" type="revolute"><parent link="l3"/>'
             '<child link="l4"/><mimic joint="j3"/></joint>')
    with pytest.raises(PwmpError, match="mimic"):
        SerialChain.from_urdf(_tiny_urdf(tmp_path, extra=mimic))
    assert SerialChain.from_urdf(path, n_axes=2).names == ("j1", "j2")


def test_chain_round_trip_is_plain_data(tmp_path):
    chain = SerialChain.from_urdf(_tiny_urdf(tmp_path))
    d = msgpack.unpackb(msgpack.packb(chain.to_dict()))
    back = SerialChain.from_dict(d)
    states = _states(3, 4, 1)
    assert_allclose(joint_torque_regressor(back, *states),
                    joint_torque_regressor(chain, *states), rtol=0, atol=0)
    with pytest.raises(PwmpError, match="not a serial chain"):
        SerialChain.from_dict({"names": ["a"]})


def test_regressor_rows_do_not_depend_on_chunking(tmp_path):
    chain = SerialChain.from_urdf(_tiny_urdf(tmp_path))
    q, qd, qdd = _states(3, CHUNK_ROWS + 7, 2)
    Y = joint_torque_regressor(chain, q, qd, qdd)
    small = joint_torque_regressor(chain, q, qd, qdd, chunk_rows=5)
    one = joint_torque_regressor(chain, q[-1:], qd[-1:], qdd[-1:])
    assert_allclose(small, Y, rtol=0, atol=0)
    assert_allclose(one[0], Y[-1], rtol=0, atol=0)
