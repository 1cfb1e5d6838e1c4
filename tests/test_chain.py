"""The compiled chain kernels (agents/core/chain.py) against Pinocchio, on the arms of
example-robot-data (the Panda reduced as dilic reduces it, the UR5, the UR10, the
xArm7), the repo's example arms and chains built here: a tree with prismatic and
revolute joints about every kind of axis, a URDF with a prismatic joint, planar arms
(the planar kernels) and a nearly planar one (not taken for planar).

Every comparison is to 1e-12 of the norm of Pinocchio's result, at random states.
Nothing is skipped: a robot that does not load fails its tests."""

from __future__ import annotations

import sysconfig
from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest

from dilic.agents.core import arms, chain, kernels
from dilic.agents.errors import ConfigError

ROOT = Path(__file__).resolve().parent.parent
EXAMPLES = sorted((ROOT / "examples" / "arms").glob("*.urdf"))
PANDA_JOINTS = tuple(f"panda_joint{i}" for i in range(1, 8))
STOCK = {  # example-robot-data's file and the joints dilic keeps (None: all)
    "panda": ("panda_description/urdf/panda.urdf", PANDA_JOINTS),
    "ur5": ("ur_description/urdf/ur5_robot.urdf", None),
    "ur10": ("ur_description/urdf/ur10_robot.urdf", None),
    "xarm7": ("xarm_description/urdf/xarm7.urdf", None),
}
REL = 1e-12
STATES = 6


def robots() -> Path:
    """example-robot-data's robots/ folder: its module's getModelPath, or (the package
    6.x installs its files only) the folder it installs them to."""
    try:
        import example_robot_data
    except ImportError:
        return Path(sysconfig.get_paths()["purelib"]) / "cmeel.prefix" / "share" / "example-robot-data" / "robots"
    return Path(example_robot_data.getModelPath(STOCK["panda"][0]))


def _rotation(rng) -> np.ndarray:
    return pin.Quaternion(rng.normal(size=4)).normalized().toRotationMatrix()


def _inertia(rng) -> pin.Inertia:
    A = rng.normal(size=(3, 3))
    return pin.Inertia(rng.uniform(0.5, 3.0), rng.normal(0.0, 0.2, 3), 0.05 * (A @ A.T) + 0.01 * np.eye(3))


def _add(model, rng, parent, joint, placement, name) -> int:
    i = model.addJoint(parent, joint, placement, name)
    model.appendBodyToJoint(i, _inertia(rng), pin.SE3.Identity())
    return i


def prismatic_tree() -> pin.Model:
    """A tree of eight joints, of every 1-dof revolute and prismatic kind Pinocchio builds
    from a URDF, random placements and inertias, and an armature."""
    rng = np.random.default_rng(7)
    axis = lambda: (lambda a: a / np.linalg.norm(a))(rng.normal(size=3))  # noqa: E731
    model = pin.Model()
    # depth first, as Pinocchio's parsers order a tree (its crba needs each subtree's joints together)
    specs = [(0, pin.JointModelRZ()), (1, pin.JointModelPX()), (2, pin.JointModelRevoluteUnaligned(axis())),
             (3, pin.JointModelPrismaticUnaligned(axis())), (2, pin.JointModelRY()), (1, pin.JointModelPY()),
             (6, pin.JointModelRX()), (7, pin.JointModelPZ())]
    for k, (parent, joint) in enumerate(specs):
        _add(model, rng, parent, joint, pin.SE3(_rotation(rng), rng.normal(0.0, 0.3, 3)), f"j{k + 1}")
    model.armature[:] = rng.uniform(0.0, 0.2, model.nv)
    return model


PRISMATIC_URDF = """<?xml version="1.0"?>
<robot name="slider">
  <link name="base"/>
  <joint name="swing" type="revolute">
    <parent link="base"/><child link="l1"/>
    <origin xyz="0 0 0.2" rpy="0.1 0 0.3"/><axis xyz="0 0 1"/>
    <limit lower="-3" upper="3" velocity="5" effort="50"/>
  </joint>
  <link name="l1">
    <inertial><origin xyz="0.1 0.02 0" rpy="0 0 0"/><mass value="2"/>
      <inertia ixx="0.02" ixy="0.001" ixz="0" iyy="0.03" iyz="0" izz="0.04"/></inertial>
  </link>
  <joint name="slide" type="prismatic">
    <parent link="l1"/><child link="l2"/>
    <origin xyz="0.3 0 0" rpy="0 0.4 0"/><axis xyz="0.6 0 0.8"/>
    <limit lower="-0.5" upper="0.5" velocity="1" effort="100"/>
  </joint>
  <link name="l2">
    <inertial><origin xyz="0 0.05 0.1" rpy="0.2 0 0"/><mass value="1.5"/>
      <inertia ixx="0.01" ixy="0" ixz="0.002" iyy="0.02" iyz="0" izz="0.015"/></inertial>
  </link>
  <joint name="lift" type="prismatic">
    <parent link="l2"/><child link="l3"/>
    <origin xyz="0 0 0.1" rpy="0 0 0"/><axis xyz="0 -1 0"/>
    <limit lower="-0.3" upper="0.3" velocity="1" effort="100"/>
  </joint>
  <link name="l3">
    <inertial><origin xyz="0 0 0.05" rpy="0 0 0"/><mass value="0.7"/>
      <inertia ixx="0.003" ixy="0" ixz="0" iyy="0.004" iyz="0" izz="0.002"/></inertial>
  </link>
  <joint name="wrist" type="revolute">
    <parent link="l3"/><child link="l4"/>
    <origin xyz="0 0.1 0" rpy="0 0 0"/><axis xyz="1 0 0"/>
    <limit lower="-3" upper="3" velocity="5" effort="50"/>
  </joint>
  <link name="l4">
    <inertial><origin xyz="0.02 0 0" rpy="0 0 0"/><mass value="0.4"/>
      <inertia ixx="0.001" ixy="0" ixz="0" iyy="0.002" iyz="0" izz="0.002"/></inertial>
  </link>
</robot>"""


def planar_arm(tilt: float = 0.0) -> pin.Model:
    """Six revolute joints whose axes are parallel (a chain of five and a branch), turned
    as a whole by a random base placement: placements rotated about the axis or flipped
    (axes of both signs), offsets and centres of mass off the plane, products of inertia,
    and gravity with a component along the axes. ``tilt`` turns the fifth joint's
    placement off the plane."""
    rng = np.random.default_rng(3)
    model = pin.Model()
    parent = _add(model, rng, 0, pin.JointModelRZ(), pin.SE3(_rotation(rng), rng.normal(0.0, 0.3, 3)), "j1")
    for k in range(2, 6):
        rot = pin.utils.rotate("z", rng.uniform(-np.pi, np.pi))
        if k in (3, 5):
            rot = rot @ pin.utils.rotate("x", np.pi)
        if k == 5:
            rot = rot @ pin.utils.rotate("y", tilt)
        joint = pin.JointModelRZ() if k != 4 else pin.JointModelRevoluteUnaligned(np.array([0.0, 0.0, -1.0]))
        parent = _add(model, rng, parent, joint, pin.SE3(rot, rng.normal(0.0, 0.4, 3)), f"j{k}")
    # and a branch on the second joint (a planar tree)
    _add(model, rng, 2, pin.JointModelRZ(), pin.SE3(pin.utils.rotate("z", 0.7), rng.normal(0.0, 0.4, 3)), "j6")
    model.gravity.linear = np.array([1.0, -2.0, -9.0])
    model.armature[:] = 0.05
    return model


def stock(name: str) -> pin.Model:
    path, joints = STOCK[name]
    return arms._urdf_model((robots() / path).read_text(), joints)[0]


def example(path: Path) -> pin.Model:
    return arms._urdf_model(path.read_text(), None)[0]


MODELS = {
    **{name: (lambda name=name: stock(name)) for name in STOCK},
    **{f"example_{p.stem}": (lambda p=p: example(p)) for p in EXAMPLES},
    "prismatic_tree": prismatic_tree,
    "prismatic_urdf": lambda: pin.buildModelFromXML(PRISMATIC_URDF),
    "planar": planar_arm,
    "nearly_planar": lambda: planar_arm(tilt=1e-6),
}
PLANAR = {"planar", "example_three_link"}


@pytest.fixture(scope="module", params=sorted(MODELS))
def arm(request):
    """(name, Pinocchio model and data, its ChainArrays, a work array)."""
    model = MODELS[request.param]()
    ca = chain.chain_arrays(model)
    return request.param, model, model.createData(), ca, chain.chain_work(ca)


def states(model, seed: int = 0):
    """Random (q, q', q'', tau): q across the limits (-pi..pi where there are none), speeds,
    accelerations and torques."""
    rng = np.random.default_rng(seed)
    n = model.nv
    lo = np.where(np.abs(model.lowerPositionLimit) < 100.0, model.lowerPositionLimit, -np.pi)
    hi = np.where(np.abs(model.upperPositionLimit) < 100.0, model.upperPositionLimit, np.pi)
    for _ in range(STATES):
        yield rng.uniform(lo, hi), rng.normal(0.0, 2.0, n), rng.normal(0.0, 5.0, n), rng.normal(0.0, 10.0, n)


def close(actual, reference) -> None:
    np.testing.assert_allclose(actual, reference, rtol=0, atol=REL * np.linalg.norm(reference))


def test_the_examples_and_the_stock_arms_are_all_there():
    assert [p.name for p in EXAMPLES] == ["three_link.urdf"]
    for path, _ in STOCK.values():
        assert (robots() / path).is_file(), robots() / path


def test_the_chain_is_the_models(arm):
    name, model, _, ca, _ = arm
    n = model.nv
    assert ca.n == n and ca.packed.shape == (n + 1, chain.CHAIN_COLS)
    np.testing.assert_array_equal(ca.parents, list(model.parents)[1:])
    for k in range(n):
        M = model.jointPlacements[k + 1]
        np.testing.assert_array_equal(ca.rotations[k], M.rotation)
        np.testing.assert_array_equal(ca.translations[k], M.translation)
        np.testing.assert_array_equal(ca.inertias[k], model.inertias[k + 1].toDynamicParameters())
    np.testing.assert_array_equal(ca.gravity, model.gravity.linear)
    for field, attr in [("armature", "armature"), ("damping", "damping"), ("friction", "friction"),
                        ("rotor_inertia", "rotorInertia"), ("rotor_gear_ratio", "rotorGearRatio"),
                        ("effort_limit", "effortLimit"), ("velocity_limit", "velocityLimit"),
                        ("lower_position_limit", "lowerPositionLimit"),
                        ("upper_position_limit", "upperPositionLimit")]:
        np.testing.assert_array_equal(getattr(ca, field), getattr(model, attr))
    assert chain.is_planar(ca) == (name in PLANAR)


def test_the_joint_torque_regressor_is_pinocchios_and_gives_its_rnea(arm):
    _, model, data, ca, work = arm
    n = model.nv
    pi = ca.inertias.reshape(-1)
    Y = np.full((n, 10 * n), np.nan)
    for q, qd, qdd, _ in states(model):
        chain.joint_torque_regressor(ca.packed, q, qd, qdd, Y, work)
        close(Y, pin.computeJointTorqueRegressor(model, data, q, qd, qdd))
        # Pinocchio's rnea adds armature q'', which the regressor has no column for
        close(Y @ pi + ca.armature * qdd, pin.rnea(model, data, q, qd, qdd))


def test_rnea_is_pinocchios(arm):
    _, model, data, ca, work = arm
    tau = np.zeros(model.nv)
    for q, qd, qdd, _ in states(model, 1):
        chain.rnea(ca.packed, q, qd, qdd, tau, work)
        close(tau, pin.rnea(model, data, q, qd, qdd))


def test_the_regressor_columns_are_pinocchios_selected_and_scaled(arm):
    name, model, data, ca, work = arm
    n = model.nv
    rng = np.random.default_rng(2)
    if name in STOCK or name.startswith("example_"):  # the columns dilic uses
        cols = np.array(arms.base_columns(model, pin)[0], dtype=np.int64)
    else:  # any, in any order
        cols = rng.permutation(10 * n)[: 6 * n].astype(np.int64)
    inv = rng.uniform(0.1, 10.0, cols.shape[0])
    Psi = np.full((n, cols.shape[0]), np.nan)
    zero = np.zeros(n)
    for q, qd, _, _ in states(model, 2):
        chain.regressor_columns(ca.packed, q, qd, cols, inv, Psi, work)
        close(Psi, pin.computeJointTorqueRegressor(model, data, q, qd, zero)[:, cols] * inv)


def test_aba_is_pinocchios(arm):
    _, model, data, ca, work = arm
    qdd = np.zeros(model.nv)
    for q, qd, _, tau in states(model, 3):
        tau = tau + pin.rnea(model, data, q, qd, np.zeros(model.nv))  # about gravity's
        chain.aba(ca.packed, q, qd, tau, qdd, work)
        close(qdd, pin.aba(model, data, q, qd, tau))


def test_the_general_kernels_of_a_planar_chain_are_pinocchios_too(arm):
    name, model, data, ca, work = arm
    if name not in PLANAR:
        return
    packed = chain.pack(ca.parents, ca.types, ca.axes, ca.rotations, ca.translations, ca.inertias, ca.gravity,
                        ca.armature, planar=False)
    assert not chain.is_planar(packed)
    n = model.nv
    Y, tau, qdd = np.zeros((n, 10 * n)), np.zeros(n), np.zeros(n)
    for q, qd, a, t in states(model, 4):
        chain.joint_torque_regressor(packed, q, qd, a, Y, work)
        close(Y, pin.computeJointTorqueRegressor(model, data, q, qd, a))
        chain.rnea(packed, q, qd, a, tau, work)
        close(tau, pin.rnea(model, data, q, qd, a))
        chain.aba(packed, q, qd, t, qdd, work)
        close(qdd, pin.aba(model, data, q, qd, t))


def _rk4(acc, dt, s, q, qd, tau, tab, damping=None):
    # UrdfPlant.step's scheme (kernels.rk4_stage, kernels.rk4_combine) with the stage
    # accelerations from ``acc(q, q', u)``, and the URDF's joint damping in each stage's
    # torque, u - damping q' (as chain_rk4 applies it)
    n = q.shape[0]
    qs, vs, us = np.zeros(n), np.zeros(n), np.zeros(n)
    damped = damping is not None and np.any(damping != 0.0)

    def u():
        return us - damping * vs if damped else us

    kernels.rk4_stage(-1, dt, q, qd, qd, tau, tab[2 * s, 1], qs, vs, us)
    a1 = acc(qs, vs, u()).copy()
    kernels.rk4_stage(0, dt, q, qd, a1, tau, tab[2 * s + 1, 1], qs, vs, us)
    a2 = acc(qs, vs, u()).copy()
    kernels.rk4_stage(1, dt, q, qd, a2, tau, tab[2 * s + 1, 1], qs, vs, us)
    a3 = acc(qs, vs, u()).copy()
    kernels.rk4_stage(2, dt, q, qd, a3, tau, tab[2 * s + 2, 1], qs, vs, us)
    a4 = acc(qs, vs, u()).copy()
    qn, qdn = np.zeros(n), np.zeros(n)
    kernels.rk4_combine(dt, q, qd, a1, a2, a3, a4, qn, qdn)
    return qn, qdn


@pytest.mark.parametrize("dt", [1e-3, 2e-2])
def test_chain_rk4_is_the_plants_step_with_pinocchios_aba_and_its_bits_with_this_aba(arm, dt):
    _, model, data, ca, work = arm
    n = model.nv
    rng = np.random.default_rng(5)
    S = 6
    tab = rng.normal(0.0, 2.0, (2 * S + 1, 2, n))
    qn, qdn = np.zeros(n), np.zeros(n)
    qdd, work2 = np.zeros(n), chain.chain_work(ca)

    def compiled(q, qd, u):
        chain.aba(ca.packed, q, qd, u, qdd, work2)
        return qdd

    # the plant applies the URDF's damping (the xArm7's: 2-10 N m s/rad); at dt = 20 ms it is far
    # too stiff for RK4 (the step grows a speed 1e9 times), a comparison of rounding only: without it
    packed, B = ca.packed.copy(), np.asarray(model.damping)
    if dt > 1e-3:
        packed[0, chain._DAMPED], B = 0.0, None
    for k, (q, qd, _, tau) in enumerate(states(model, 6)):
        s = k % S
        chain.chain_rk4(packed, dt, s, q, qd, tau, tab, qn, qdn, work)
        ref_q, ref_qd = _rk4(lambda a, b, c: pin.aba(model, data, a, b, c), dt, s, q, qd, tau, tab, B)
        close(qn, ref_q)
        close(qdn, ref_qd)
        same_q, same_qd = _rk4(compiled, dt, s, q, qd, tau, tab, B)
        np.testing.assert_array_equal(qn, same_q)
        np.testing.assert_array_equal(qdn, same_qd)


def test_pinocchio_puts_the_armature_on_m_and_leaves_damping_friction_and_rotors_out():
    """What chain.py reproduces: rnea returns M q'' + C q' + G + armature q'' and aba
    solves with M + diag(armature); damping, friction, rotorInertia and rotorGearRatio
    change neither."""
    model = prismatic_tree()
    data = model.createData()
    n = model.nv
    q, qd, qdd, tau = next(states(model, 8))
    M = pin.crba(model, data, q).copy()  # (Pinocchio returns its data's buffers)
    M = np.triu(M) + np.triu(M, 1).T
    bias = pin.rnea(model, data, q, qd, np.zeros(n)).copy()
    close(pin.rnea(model, data, q, qd, qdd), bias + M @ qdd)
    assert np.all(np.diag(M) > model.armature) and np.any(model.armature > 0)
    close(pin.aba(model, data, q, qd, tau), np.linalg.solve(M, tau - bias))
    rnea, aba = pin.rnea(model, data, q, qd, qdd).copy(), pin.aba(model, data, q, qd, tau).copy()
    model.damping[:] = 3.0
    model.friction[:] = 2.0
    model.rotorInertia[:] = 0.5
    model.rotorGearRatio[:] = 10.0
    np.testing.assert_array_equal(pin.rnea(model, data, q, qd, qdd), rnea)
    np.testing.assert_array_equal(pin.aba(model, data, q, qd, tau), aba)


def test_the_pandas_last_body_carries_its_hand_and_fingers():
    """Bodies hung on a joint by fixed joints, and the fingers locked out of the model,
    are merged into the joint's body: the Panda's columns 60-69 are link 7's, the
    flange's, the hand's and both fingers' together, about joint 7's frame."""
    import xml.etree.ElementTree as ET

    text = (robots() / STOCK["panda"][0]).read_text()
    masses = {link.get("name"): float(link.find("inertial/mass").get("value"))
              for link in ET.fromstring(text).iter("link") if link.find("inertial") is not None}
    carried = ["panda_link7", "panda_link8", "panda_hand", "panda_leftfinger", "panda_rightfinger"]
    ca = chain.chain_arrays(stock("panda"))
    assert ca.inertias[6, 0] == pytest.approx(sum(masses.get(k, 0.0) for k in carried), rel=1e-12)


def test_a_joint_the_kernels_do_not_know_is_refused():
    rng = np.random.default_rng(0)
    for joint in (pin.JointModelRUBZ(), pin.JointModelSpherical()):
        model = pin.Model()
        _add(model, rng, 0, joint, pin.SE3.Identity(), "j")
        with pytest.raises(ConfigError):
            chain.chain_arrays(model)
