"""Any URDF Pinocchio reads: stock arms, arms cut out of larger robots, and the
results of a URDF run that read on their own."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest

from dilic.agents import config, results
from dilic.agents.config import model_files
from dilic.agents.core import arms, urdf
from dilic.agents.errors import ConfigError
from dilic.agents.services.simulate import simulate

import pinocchio as pin  # noqa: E402 (make install brings it: no skip)

EXAMPLES = Path(__file__).parent.parent / "examples"


def robot(path: str) -> str:
    return model_files.read(model_files.resolve(model_files.ROBOTS_PREFIX + path, None), "urdf")


# (file, joints, base, tip) -> the joints the arm drives
STOCK = {
    "so100": ("so_arm_description/urdf/so100.urdf",
              ("shoulder_pan", "shoulder_lift", "elbow_flex", "wrist_flex", "wrist_roll"), None, None),
    "so101": ("so_arm_description/urdf/so101.urdf",
              ("shoulder_pan", "shoulder_lift", "elbow_flex", "wrist_flex", "wrist_roll"), None, None),
    "xarm7": ("xarm_description/urdf/xarm7.urdf", None, None, None),
    "ur3": ("ur_description/urdf/ur3_robot.urdf", None, None, None),
    "ur5": ("ur_description/urdf/ur5_robot.urdf", None, None, None),
    "ur10": ("ur_description/urdf/ur10_robot.urdf", None, None, None),
    "panda": ("panda_description/urdf/panda.urdf", tuple(f"panda_joint{i}" for i in range(1, 8)), None, None),
    "z1": ("z1_description/urdf/z1.urdf", tuple(f"joint{i}" for i in range(1, 7)), None, None),
    "kinova": ("kinova_description/robots/kinova.urdf", None, None, None),
    "tiago-arm": ("tiago_description/robots/tiago_no_hand.urdf", None, "torso_lift_link", "arm_7_link"),
    "talos-left-arm": ("talos_data/robots/talos_reduced.urdf", None, "torso_2_link", "arm_left_7_link"),
}
JOINTS = {"xarm7": 7, "ur3": 6, "ur5": 6, "ur10": 6, "kinova": 6, "tiago-arm": 7, "talos-left-arm": 7}


@pytest.mark.parametrize("name", STOCK)
def test_every_stock_serial_arm_loads(name):
    path, joints, base, tip = STOCK[name]
    m = arms.UrdfModel(robot(path), joints, base=base, tip=tip)
    assert m.n == (len(joints) if joints else JOINTS[name])
    if joints:
        assert m.joints == joints
    assert 0 < m.p <= 10 * m.n and np.all(np.isfinite(m.theta))
    lo, hi, v = m.limits()
    assert all(a < b for a, b in zip(lo, hi)) and all(x > 0 for x in v)


@pytest.mark.parametrize("name", ["tiago-arm", "talos-left-arm"])
def test_an_arm_cut_out_of_a_robot_feels_the_torques_it_feels_on_the_robot(name, rng):
    """The arm below ``base`` up to ``tip``, every other joint locked at 0: at any pose
    its joint torques (gravity, speeds, accelerations) equal the whole robot's on those
    joints with the others at 0 and still; gravity is the world's, seen from the base."""
    path, _, base, tip = STOCK[name]
    text = robot(path)
    arm = arms.UrdfModel(text, base=base, tip=tip)
    full = pin.buildModelFromXML(text)
    idx = [full.idx_vs[full.getJointId(j)] for j in arm.joints]
    qi = [full.idx_qs[full.getJointId(j)] for j in arm.joints]
    fd, ad = full.createData(), arm.model.createData()
    for _ in range(5):
        q, v, a = rng.uniform(-1, 1, arm.n), rng.uniform(-1, 1, arm.n), rng.uniform(-1, 1, arm.n)
        Q, V, A = pin.neutral(full), np.zeros(full.nv), np.zeros(full.nv)
        Q[qi], V[idx], A[idx] = q, v, a
        want = pin.rnea(full, fd, Q, V, A)[idx]
        np.testing.assert_allclose(pin.rnea(arm.model, ad, q, v, a), want, rtol=1e-10, atol=1e-10 * np.abs(want).max())


def test_gravity_is_seen_from_a_tilted_base():
    """A base link turned 90 degrees about x on its robot: the arm's gravity is -9.81 along its y."""
    text = """<robot name="r">
      <link name="world"/>
      <link name="mount"><inertial><mass value="1"/><inertia ixx="1" iyy="1" izz="1" ixy="0" ixz="0" iyz="0"/></inertial></link>
      <link name="l1"><inertial><origin xyz="0 0 0.5"/><mass value="2"/><inertia ixx="0.1" iyy="0.1" izz="0.1" ixy="0" ixz="0" iyz="0"/></inertial></link>
      <joint name="fix" type="fixed"><parent link="world"/><child link="mount"/><origin rpy="1.5707963267948966 0 0"/></joint>
      <joint name="j1" type="revolute"><parent link="mount"/><child link="l1"/><axis xyz="1 0 0"/>
        <limit lower="-3" upper="3" effort="10" velocity="5"/></joint>
    </robot>"""
    m = arms.UrdfModel(text, base="mount")
    np.testing.assert_allclose(m.model.gravity.linear, [0, -9.81, 0], atol=1e-12)
    whole = arms.UrdfModel(text)
    q = np.array([0.3])
    tau = pin.rnea(m.model, m.model.createData(), q, np.zeros(1), np.zeros(1))
    np.testing.assert_allclose(tau, pin.rnea(whole.model, whole.model.createData(), q, np.zeros(1), np.zeros(1)))


def test_a_link_and_a_joint_of_one_name_load():
    """The SO-100's "gripper" is a link and a joint (Pinocchio's reduction refused it)."""
    text = robot(STOCK["so100"][0])
    assert 'link name="gripper"' in text and 'joint name="gripper"' in text
    m = arms.UrdfModel(text, STOCK["so100"][1])
    assert m.n == 5


def test_a_continuous_joint_is_one_angle_with_limits_of_pi():
    text = (EXAMPLES / "arms" / "three_link.urdf").read_text().replace('type="revolute"', 'type="continuous"', 1)
    m = arms.UrdfModel(text)
    assert m.n == 3 and m.model.nq == 3
    lo, hi, _ = m.limits()
    assert lo[0] == -np.pi and hi[0] == np.pi


def test_the_arm_of_a_urdf_keeps_what_hangs_on_it_and_drops_what_is_behind_its_base():
    text = robot(STOCK["tiago-arm"][0])
    chain = urdf.arm_urdf(text, None, "torso_lift_link", "arm_7_link")
    assert chain.joints == tuple(f"arm_{i}_joint" for i in range(1, 8))
    assert "base_footprint" in text and "base_footprint" not in chain.text  # behind the base: dropped
    assert 'name="head_1_link"' in chain.text  # below the base, not on the arm: kept, locked


def test_a_joint_outside_the_base_tip_path_is_refused():
    with pytest.raises(ConfigError, match=r"arm.joints: \['head_1_joint'\] name no movable joint between"):
        urdf.arm_urdf(robot(STOCK["tiago-arm"][0]), ("head_1_joint",), "torso_lift_link", "arm_7_link")


# the results of a URDF run read on their own


def test_a_urdf_runs_folder_holds_its_arm_and_runs_again_anywhere(tmp_path):
    exp = config.load(EXAMPLES / "three_link.toml", ["iterations=2", "T=1.0",
                                                      'trial_length={kind="uniform", low=0.5, high=1.0}'])
    simulate(experiment=exp, out=tmp_path / "a")
    folder = tmp_path / "a"
    text = (folder / "config.toml").read_text()
    assert 'urdf = "arms/three_link.urdf"' in text and str(EXAMPLES) not in text
    assert (folder / "arms" / "three_link.urdf").read_text() == (EXAMPLES / "arms" / "three_link.urdf").read_text()
    arm_table = text.split("[arm]")[1].split("\n[")[0]
    assert not any(line.split("=")[0].strip() in ("m", "l", "lc", "I", "g") for line in arm_table.splitlines())
    import json

    info = json.loads((folder / "arms" / "agent-1.json").read_text())
    model = arms.UrdfModel((EXAMPLES / "arms" / "three_link.urdf").read_text(), tuple(info["joints"]))
    assert info["columns"] == [int(c) for c in model.columns] and len(info["column_scale"]) == len(info["columns"])
    assert len(info["theta_model"]) == len(info["columns"]) and len(info["input_scale"]) == 3
    # moved elsewhere, the folder reads, and its config.toml runs the same experiment
    moved = tmp_path / "elsewhere" / "b"
    shutil.copytree(folder, moved)
    shutil.rmtree(folder)
    assert results.read(moved).experiment.arm.urdf == str(moved / "arms" / "three_link.urdf")
    simulate(experiment=config.load(moved / "config.toml"), out=tmp_path / "again")
    assert (tmp_path / "again" / "metrics.csv").read_bytes() == (moved / "metrics.csv").read_bytes()


def test_the_mat_export_says_what_theta_means(tmp_path):
    from scipy.io import loadmat

    from dilic.agents.results.export import write_mat

    exp = config.load(EXAMPLES / "three_link.toml", ["iterations=1", "T=0.5", 'trial_length={kind="fixed"}'])
    simulate(experiment=exp, out=tmp_path / "a")
    write_mat(results.read(tmp_path / "a"), tmp_path / "a.mat")
    m = loadmat(tmp_path / "a.mat", simplify_cells=True)["models"]["agent2"]
    import json

    info = json.loads((tmp_path / "a" / "arms" / "agent-2.json").read_text())
    np.testing.assert_array_equal(m["columns"], np.array(info["columns"]) + 1)
    np.testing.assert_array_equal(m["theta_model"], info["theta_model"])


def test_coulomb_friction_is_refused_with_the_fix_or_ignored_when_asked(tmp_path):
    """The xArm7's URDF gives every joint friction = 1 N m and damping 2-10 N m s/rad."""
    xarm = f'"{model_files.ROBOTS_PREFIX}{STOCK["xarm7"][0]}"'
    zero = "{ offset = 0.0, terms = [] }"
    sig = "{joints=[" + ", ".join([zero] * 7) + "]}"
    base = ['arm={model="urdf", urdf=' + xarm + '}', "agents=[{id=1, offset=[0, 0, 0, 0, 0, 0, 0]}]",
            "edges=[]", "leaders=[1]", f"reference={sig}", f"interaction_force={sig}", f"disturbance={sig}",
            "impedance.M_d={value=[1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0], per_k=[0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]}",
            "impedance.C_d={value=[15.4, 15.4, 15.4, 15.4, 15.4, 15.4, 15.4], per_k=[0.1, 0.1, 0.1, 0.1, 0.1, 0.1, 0.1]}",
            "impedance.K_d={value=[6.0, 6.0, 6.0, 6.0, 6.0, 6.0, 6.0], per_k=[1.5, 1.5, 1.5, 1.5, 1.5, 1.5, 1.5]}"]
    with pytest.raises(ConfigError) as err:
        config.load(None, base)
    for words in ("Coulomb friction (<dynamics friction>)", "'joint1'", 'arm.friction = "ignore"',
                  'arm.plant = "mujoco"'):
        assert words in str(err.value), str(err.value)
    exp = config.load(None, [*base[:1], 'arm.friction="ignore"', *base[1:]])
    assert exp.arm.friction == "ignore" and exp.n == 7


def _damped_three_link(damping: float) -> str:
    text = (EXAMPLES / "arms" / "three_link.urdf").read_text()
    return text.replace('<limit lower="-3.14159"', f'<dynamics damping="{damping}"/><limit lower="-3.14159"')


def test_the_plant_applies_the_urdfs_joint_damping(rng):
    """RK4 of M q'' = tau + net - B q' - C q' - G, the damping at each stage's speed;
    arm.friction = "ignore" runs the arm without it."""
    text = _damped_three_link(2.0)
    model = arms.UrdfModel(text)
    np.testing.assert_array_equal(model.model.damping, [2.0, 2.0, 2.0])
    dt, S = 0.001, 3
    tab = rng.uniform(-1, 1, (2 * S + 1, 2, 3))
    plant = arms.UrdfPlant(model, dt, tab)
    q, qd, tau = rng.uniform(-1, 1, 3), rng.uniform(-1, 1, 3), rng.uniform(-5, 5, 3)
    qn, qdn = np.zeros(3), np.zeros(3)
    plant.step(1, q, qd, tau, qn, qdn)
    data, B = model.model.createData(), np.full(3, 2.0)

    def acc(x, v, net):
        return pin.aba(model.model, data, x, v, tau + net - B * v)

    h = dt / 2
    k1v = acc(q, qd, tab[2, 1])
    k2v = acc(q + h * qd, qd + h * k1v, tab[3, 1])
    k3v = acc(q + h * (qd + h * k1v), qd + h * k2v, tab[3, 1])
    k4v = acc(q + dt * (qd + h * k2v), qd + dt * k3v, tab[4, 1])
    want_v = qd + dt / 6 * (k1v + 2 * k2v + 2 * k3v + k4v)
    np.testing.assert_allclose(qdn, want_v, rtol=1e-12, atol=1e-13)
    free = arms.UrdfPlant(arms.UrdfModel(text, damping=False), dt, tab)
    qn2, qdn2 = np.zeros(3), np.zeros(3)
    free.step(1, q, qd, tau, qn2, qdn2)
    assert np.abs(qdn2 - qdn).max() > 1e-6  # the damping acted


def test_damping_too_stiff_for_rk4_at_this_dt_is_refused_with_the_fixes(tmp_path):
    (tmp_path / "arm.urdf").write_text(_damped_three_link(5000.0))
    src = (EXAMPLES / "three_link.toml").read_text().replace('urdf = "arms/three_link.urdf"', 'urdf = "arm.urdf"')
    (tmp_path / "e.toml").write_text(src)
    with pytest.raises(ConfigError) as err:
        config.load(tmp_path / "e.toml")
    for words in ("agents.1.arm", "joint damping", "per sample at dt = 0.001", "use dt <=",
                  'arm.friction = \\"ignore\\"'.replace("\\", ""), 'arm.plant = "mujoco"'):
        assert words in str(err.value), str(err.value)
    assert config.load(tmp_path / "e.toml", ['arm.friction="ignore"']).arm.friction == "ignore"
    (tmp_path / "arm.urdf").write_text(_damped_three_link(2.0))  # integrable: accepted, applied
    assert config.load(tmp_path / "e.toml").n == 3


def test_theta0_model_starts_the_first_trial_from_the_urdfs_parameters(tmp_path):
    from dilic.agents.services.coordinator import agent_slice

    over = ["iterations=1", "T=0.5", 'trial_length={kind="fixed"}']
    exp = config.load(EXAMPLES / "three_link.toml", [*over, 'gains.theta0="model"'])
    c = agent_slice(exp, 2)
    model = arms.urdf_model(c.arm)
    assert c.theta0 == [float(x) for x in model.theta] and any(c.theta0)
    assert agent_slice(config.load(EXAMPLES / "three_link.toml", over), 2).theta0 is None
    assert config.load(EXAMPLES / "three_link.toml", [*over, 'gains.theta0="model"'], exact=True).gains.theta0 == "zero"
    for engine in ("team", "services"):
        simulate(experiment=exp, out=tmp_path / engine, engine=engine)
    assert (tmp_path / "team" / "metrics.csv").read_bytes() == (tmp_path / "services" / "metrics.csv").read_bytes()
    plain = config.load(EXAMPLES / "three_link.toml", over)
    simulate(experiment=plain, out=tmp_path / "zero")
    first = lambda d: results.read(d).rows[0]["gamma_rms"]  # noqa: E731
    assert first(tmp_path / "team") < first(tmp_path / "zero")  # the model's prior helps the first trial


def test_theta0_model_beyond_the_theta_bound_is_refused_before_anything_starts(tmp_path):
    """The Panda's own theta reaches 21.1 in the law's units: under bounds.theta = 20 the
    law's first update would clip the prior, so the first trial would not start from the
    URDF's parameters, and nothing would say so. Its slice is refused, naming the bound
    it needs, and so is the command, before it makes a results folder; with that bound
    the slice carries the prior unclipped."""
    from typer.testing import CliRunner

    from dilic.agents.services.coordinator import agent_slice
    from dilic.cli.main import app

    over = ['gains.theta0="model"', "iterations=1", "T=0.1", 'trial_length={kind="fixed"}']
    with pytest.raises(ConfigError) as err:
        agent_slice(config.load(EXAMPLES / "panda.toml", over), 1)
    for words in ('gains.theta0 = "model"', "beyond bounds.theta = 20", "set bounds.theta to at least 22",
                  'theta0 = "zero"'):
        assert words in str(err.value), str(err.value)
    args = ["simulate", str(EXAMPLES / "panda.toml"), "--out", str(tmp_path / "run")]
    for o in over:
        args += ["--set", o]
    res = CliRunner().invoke(app, args)
    assert res.exit_code == 2 and "set bounds.theta to at least 22" in res.output, res.output
    assert not (tmp_path / "run").exists()
    with pytest.raises(ConfigError):  # from Python too, before the results folder is written
        simulate(experiment=config.load(EXAMPLES / "panda.toml", over), out=tmp_path / "api")
    assert not (tmp_path / "api").exists()
    c = agent_slice(config.load(EXAMPLES / "panda.toml", [*over, "bounds.theta=22"]), 1)
    assert 21 < max(abs(x) for x in c.theta0) <= 22
    assert config.load(EXAMPLES / "panda.toml", ["iterations=1"]).gains.theta0 == "zero"  # the default: no prior


def test_armature_is_on_the_diagonal_of_the_model_and_the_plant_in_both_engines(tmp_path, rng):
    """arm.armature, each joint's reflected motor inertia, is M's diagonal's in the
    model (the input scale D = M(q0)) and in the plant (Pinocchio's aba with it), not in
    the regressor; both engines write the same bytes with it."""
    from dilic.agents.services.coordinator import agent_slice

    over = ["iterations=2", "T=0.5", 'trial_length={kind="fixed"}']
    plain = config.load(EXAMPLES / "three_link.toml", over)
    exp = config.load(EXAMPLES / "three_link.toml", [*over, "arm.armature=[0.1, 0.2, 0.3]"])
    assert exp.arm.armature == [0.1, 0.2, 0.3]
    assert config.load(EXAMPLES / "three_link.toml", [*over, "arm.armature=0.05"]).arm.armature == [0.05] * 3
    c, c0 = agent_slice(exp, 2), agent_slice(plain, 2)
    assert c.arm.armature == [0.1, 0.2, 0.3] and c0.arm.armature == []
    model, model0 = arms.urdf_model(c.arm), arms.urdf_model(c0.arm)
    q = list(rng.uniform(-1, 1, 3))
    np.testing.assert_allclose(np.array(model.inertia_matrix(q)) - np.array(model0.inertia_matrix(q)),
                               np.diag([0.1, 0.2, 0.3]), atol=1e-12)
    np.testing.assert_allclose(np.diag(c.input_matrix) - np.diag(c0.input_matrix), [0.1, 0.2, 0.3], atol=1e-12)
    assert c.arm.columns == c0.arm.columns  # the regressor has no column for it
    assert not np.any(arms.urdf_model(c0.arm).model.armature)  # the cached file's model is untouched
    # the plant: one RK4 step with Pinocchio's aba on the model with the armature
    dt, tab = 0.001, rng.uniform(-1, 1, (7, 2, 3))
    plant = arms.UrdfPlant(model, dt, tab)
    x, v, tau = rng.uniform(-1, 1, 3), rng.uniform(-1, 1, 3), rng.uniform(-5, 5, 3)
    qn, qdn = np.zeros(3), np.zeros(3)
    plant.step(1, x, v, tau, qn, qdn)
    data = model.model.createData()
    acc = lambda a, b, net: pin.aba(model.model, data, a, b, tau + net)  # noqa: E731
    h = dt / 2
    k1 = acc(x, v, tab[2, 1])
    k2 = acc(x + h * v, v + h * k1, tab[3, 1])
    k3 = acc(x + h * (v + h * k1), v + h * k2, tab[3, 1])
    k4 = acc(x + dt * (v + h * k2), v + dt * k3, tab[4, 1])
    np.testing.assert_allclose(qdn, v + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4), rtol=1e-12, atol=1e-13)
    for engine in ("team", "services"):
        simulate(experiment=exp, out=tmp_path / engine, engine=engine)
    assert (tmp_path / "team" / "metrics.csv").read_bytes() == (tmp_path / "services" / "metrics.csv").read_bytes()
    simulate(experiment=plain, out=tmp_path / "plain")
    assert (tmp_path / "plain" / "metrics.csv").read_bytes() != (tmp_path / "team" / "metrics.csv").read_bytes()


@pytest.mark.parametrize("setting, words", [
    ("arm.armature=[0.1, 0.2]", "give one value >= 0 [kg m^2] for every joint, or one per joint (3:"),
    ("arm.armature=[0.1, -0.2, 0.3]", "give one value >= 0"),
    ('arm.plant="mujoco"', "MuJoCo takes it from its model"),
])
def test_an_armature_that_does_not_fit_is_refused_with_the_fix(setting, words):
    over = ["arm.armature=0.1"] if "plant" in setting else []
    with pytest.raises(ConfigError) as err:
        config.load(EXAMPLES / "three_link.toml", [*over, setting])
    assert words in str(err.value), str(err.value)


def test_armature_is_refused_on_the_two_link_arm():
    with pytest.raises(ConfigError) as err:
        config.load(None, ["arm.armature=0.1"])
    assert 'armature: for model = "urdf"' in str(err.value), str(err.value)
