"""Arms beyond the paper's: URDF models through Pinocchio, MuJoCo as the plant, and the
seam that lets the agent step any of them (docs/plants.md)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from dilic.agents import config
from dilic.agents.config import model_files
from dilic.agents.core import arms, kernels, tables
from dilic.agents.services.coordinator import agent_slice
from dilic.agents.errors import ConfigError, DilicError
from dilic.agents.core.impedance import split
from dilic.agents.core.law import Profiles
from dilic.agents.services.simulate import simulate

pin = pytest.importorskip("pinocchio")
mujoco = pytest.importorskip("mujoco")

ROOT = Path(__file__).parent.parent
EXAMPLES = ROOT / "examples"
THREE_LINK = (EXAMPLES / "arms" / "three_link.urdf").read_text()
PANDA_JOINTS = tuple(f"panda_joint{i}" for i in range(1, 8))
PANDA = Path(model_files.resolve("example-robot-data:panda_description/urdf/panda.urdf", None)).read_text()
# short trials: the examples' numbers in seconds, not minutes
SHORT = ["T=1.0", 'trial_length={kind="uniform", low=0.5, high=1.0}']


def urdf_models():
    return [arms.UrdfModel(THREE_LINK), arms.UrdfModel(PANDA, PANDA_JOINTS)]


@pytest.mark.parametrize("model", urdf_models(), ids=["three_link", "panda"])
def test_the_base_parameter_regressor_gives_coriolis_plus_gravity(model, rng):
    Psi = np.zeros((model.n, model.p))
    lo, hi, _ = model.limits()
    for _ in range(50):
        q, qd = rng.uniform(lo, hi), rng.uniform(-2, 2, model.n)
        model.regressor(q, qd, Psi)
        np.testing.assert_allclose(Psi @ model.theta, pin.nonLinearEffects(model.model, model.data, q, qd),
                                   rtol=1e-10, atol=1e-10)


@pytest.mark.parametrize("model", urdf_models(), ids=["three_link", "panda"])
def test_the_base_parameters_are_as_many_as_the_regressor_has_independent_columns(model, rng):
    # stacked full regressors at random states have the rank p of the base parameters
    Y = np.vstack([pin.computeJointTorqueRegressor(model.model, model.data, rng.uniform(-1, 1, model.n),
                                                   rng.uniform(-2, 2, model.n), np.zeros(model.n))
                   for _ in range(40)])
    assert np.linalg.matrix_rank(Y) == model.p < Y.shape[1]
    assert np.linalg.matrix_rank(Y[:, model.columns]) == model.p


def test_scaled_columns_scale_theta_and_keep_psi_theta(rng):
    plain = arms.UrdfModel(PANDA, PANDA_JOINTS)
    scale = plain.column_scale([0.5] * 7)
    scaled = arms.UrdfModel(PANDA, PANDA_JOINTS, columns=list(plain.columns), column_scale=scale)
    np.testing.assert_allclose(scaled.theta, plain.theta * np.array(scale), rtol=1e-12)
    P1, P2 = np.zeros((7, plain.p)), np.zeros((7, plain.p))
    q, qd = rng.uniform(-1, 1, 7), rng.uniform(-1, 1, 7)
    plain.regressor(q, qd, P1)
    scaled.regressor(q, qd, P2)
    np.testing.assert_allclose(P2 @ scaled.theta, P1 @ plain.theta, rtol=1e-10, atol=1e-12)


def test_the_urdf_plant_is_rk4_of_the_urdf_dynamics(rng):
    model = arms.UrdfModel(THREE_LINK)
    dt, S = 0.001, 3
    tab = rng.uniform(-1, 1, (2 * S + 1, 2, 3))
    plant = arms.UrdfPlant(model, dt, tab)

    def acc(q, v, u):  # M^-1 (u - C q' - G), written independently of ABA
        M = pin.crba(model.model, model.data, q)
        M = np.triu(M) + np.triu(M, 1).T
        return np.linalg.solve(M, u - pin.nonLinearEffects(model.model, model.data, q, v))

    q, v, tau = rng.uniform(-1, 1, 3), rng.uniform(-1, 1, 3), rng.uniform(-5, 5, 3)
    s, h = 1, dt / 2
    k1q, k1v = v, acc(q, v, tau + tab[2 * s, 1])
    k2q, k2v = v + h * k1v, acc(q + h * k1q, v + h * k1v, tau + tab[2 * s + 1, 1])
    k3q, k3v = v + h * k2v, acc(q + h * k2q, v + h * k2v, tau + tab[2 * s + 1, 1])
    k4q, k4v = v + dt * k3v, acc(q + dt * k3q, v + dt * k3v, tau + tab[2 * s + 2, 1])
    qn, vn = np.zeros(3), np.zeros(3)
    plant.step(s, q, v, tau, qn, vn)
    np.testing.assert_allclose(qn, q + dt / 6 * (k1q + 2 * k2q + 2 * k3q + k4q), rtol=0, atol=1e-13)
    np.testing.assert_allclose(vn, v + dt / 6 * (k1v + 2 * k2v + 2 * k3v + k4v), rtol=0, atol=1e-11)


def test_the_paper_arm_through_the_seam_gives_the_fused_kernel_bits(rng):
    """The generic per-sample path (model regressor, compiled law, plant step) with the
    two-link arm is the fused two-link kernel, bit for bit."""
    e = config.load(None, ["agents=[{id=1, offset=[0.1, 0.1]}, {id=2, offset=[0.2, 0.2]}, {id=3, offset=[0.0, 0.3]}]",
                           "edges=[[1, 2], [2, 3]]", "T=0.05", "trial_length={kind=\"fixed\"}"])
    for i in (1, 3):
        c = agent_slice(e, i)
        tb = tables.build(c)
        model, plant = arms.build(c.arm, c.dt, tb.tab)
        g = tables.gains_array(split([1.0, 1.0], [15.5, 15.5], [7.5, 7.5]), [10.0, 10.0])
        m = len(tb.neighbours)
        for s in range(0, 40, 7):
            X = rng.uniform(-1, 1, (1 + m, 4, 2))
            prof = [Profiles.initial(tb.samples, 2, 3) for _ in range(2)]
            for p in prof:  # the same random previous profiles for both paths
                r = np.random.default_rng(s)
                for arr in p.arrays().values():
                    arr[:] = r.uniform(-1, 1, arr.shape)
            traj, out = [np.zeros((tb.samples, 5, 2)) for _ in range(2)], [np.zeros((4, 2)) for _ in range(2)]
            nbr, ref = np.arange(1, 1 + m, dtype=np.int64), tb.ref(split([1.0, 1.0], [15.5, 15.5], [7.5, 7.5]))
            kernels.two_link_sample(s, X, 0, nbr, tb.w, tb.wg, tb.eps, tb.lead, ref, tb.tab, g, tb.rates, tb.arm, tb.dt,
                                    *prof[0].arrays().values(), traj[0], out[0], np.zeros((5, 3)))
            Psi = np.zeros((2, 3))
            model.regressor(X[0, 0], X[0, 1], Psi)
            kernels.law_filter_sample(s, X, 0, nbr, tb.w, tb.wg, tb.eps, tb.lead, ref, tb.tab, g, tb.rates, tb.dt, Psi,
                                      *prof[1].arrays().values(), traj[1], out[1], np.zeros((3, 2)))
            plant.step(s, X[0, 0], X[0, 1], traj[1][s, 3], out[1][0], out[1][1])
            assert out[0].tobytes() == out[1].tobytes()
            assert traj[0].tobytes() == traj[1].tobytes()
            for a, b in zip(prof[0].arrays().values(), prof[1].arrays().values()):
                assert a.tobytes() == b.tobytes()


def test_the_mujoco_two_link_has_the_papers_coriolis_and_gravity_and_a_larger_m11(rng):
    from dilic.agents.core.plant import TwoLink, coriolis, gravity, mass_matrix

    m = mujoco.MjModel.from_xml_path(str(EXAMPLES / "arms" / "two_link.xml"))
    d = mujoco.MjData(m)
    arm = TwoLink()
    for _ in range(20):
        q, v = rng.uniform(-2, 2, 2), rng.uniform(-2, 2, 2)
        d.qpos[:], d.qvel[:] = q, v
        mujoco.mj_forward(m, d)
        np.testing.assert_allclose(d.qfrc_bias, np.array(coriolis(arm, list(q), list(v))) @ v
                                   + np.array(gravity(arm, list(q))), rtol=1e-9, atol=1e-9)
        M = np.zeros((2, 2))
        mujoco.mj_fullM(m, d, M)
        np.testing.assert_allclose(M - np.array(mass_matrix(arm, list(q))), [[arm.a, 0], [0, 0]], atol=1e-9)


def test_the_mujoco_plant_holds_the_arm_still_under_its_gravity_torque():
    text = (EXAMPLES / "arms" / "two_link.xml").read_text()
    plant = arms.MujocoPlant(text, arms.TWO_LINK_JOINTS, 0.001, np.zeros((21, 2, 2)))
    from dilic.agents.core.plant import TwoLink, gravity

    q, v = np.array([0.3, 0.5]), np.zeros(2)
    qn, vn = np.zeros(2), np.zeros(2)
    for s in range(10):
        plant.step(s, q, v, np.array(gravity(TwoLink(), list(q))), qn, vn)
        q, v = qn.copy(), vn.copy()
    np.testing.assert_allclose(q, [0.3, 0.5], atol=1e-9)


# the examples


def example(name: str, *overrides: str) -> config.Experiment:
    return config.load(EXAMPLES / f"{name}.toml", [*SHORT, *overrides])


@pytest.mark.parametrize("name", ["three_link", "panda", "paper_mujoco"])
def test_each_example_runs_its_trials_to_the_end_and_learns(name):
    rows = simulate(experiment=example(name, "iterations=4"))
    assert {r["status"] for r in rows} == {"complete"}
    first = {r["agent"]: r["gamma_rms"] for r in rows if r["iteration"] == 1}
    last = {r["agent"]: r["gamma_rms"] for r in rows if r["iteration"] == 4}
    assert all(last[i] < 0.5 * first[i] for i in first), (first, last)


def test_mujoco_runs_a_urdf_arm_from_the_same_urdf():
    e = example("three_link", "iterations=3", 'arm.plant="mujoco"')
    assert e.arm.mjcf == e.arm.urdf
    rows = simulate(experiment=e)
    assert {r["status"] for r in rows} == {"complete"}
    assert all(r["gamma_rms"] < 0.5 * f["gamma_rms"] for r in rows if r["iteration"] == 3
               for f in rows if f["iteration"] == 1 and f["agent"] == r["agent"])


def test_an_example_reads_its_arm_files_from_any_working_directory(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    e = config.load(EXAMPLES / "three_link.toml")
    assert e.n == 3 and Path(e.arm.urdf) == EXAMPLES / "arms" / "three_link.urdf"


def test_the_team_engine_says_why_it_cannot_run_a_mujoco_plant():
    with pytest.raises(DilicError, match="--engine services"):
        simulate(experiment=example("paper_mujoco", "iterations=1"), engine="team")


def test_a_urdf_arm_on_its_model_runs_in_the_team_engine_by_default():
    from dilic.agents.services.team import uncompiled

    assert uncompiled(example("three_link")) == [] and uncompiled(example("panda")) == []
    assert uncompiled(example("paper_mujoco")) == [1, 2]


def test_the_slice_carries_the_urdf_text_and_its_columns():
    e = example("three_link")
    c = agent_slice(e, 2)
    assert c.arm.urdf == THREE_LINK and c.arm.columns == [int(x) for x in arms.UrdfModel(THREE_LINK).columns]
    assert len(c.input_scale) == 3 and len(c.arm.column_scale) == len(c.arm.columns)


def test_the_exact_law_drives_a_urdf_arm_with_unit_scale():
    e = config.load(EXAMPLES / "three_link.toml", SHORT, exact=True)
    assert agent_slice(e, 1).input_scale is None


# bad input, refused before anything starts


def write(tmp_path, urdf: str | None = THREE_LINK, **arm: str) -> Path:
    if urdf is not None:
        (tmp_path / "arm.urdf").write_text(urdf)
    src = (EXAMPLES / "three_link.toml").read_text().replace('urdf = "arms/three_link.urdf"', 'urdf = "arm.urdf"')
    for k, v in arm.items():
        src = src.replace("[arm]\n", f"[arm]\n{k} = {v}\n")
    (tmp_path / "e.toml").write_text(src)
    return tmp_path / "e.toml"


@pytest.mark.parametrize("case, words", [
    ("missing", ["arm.urdf", "no such file"]),
    ("malformed", ["arm.urdf", "not valid XML (line 1"]),
    ("xacro", ["arm.urdf", "<xacro", "not <robot>", "xacro arm.urdf.xacro > arm.urdf"]),
    ("joints", ["arm.joints", "['elbow']", "name no movable joint", "joint1"]),
    ("order", ["arm.joints", "from the base outwards", "['joint1', 'joint2']"]),
    ("base", ["arm.base", "'hand'", "is no link"]),
    ("tip", ["arm.tip", "not below arm.base", "'link2'"]),
    ("two-link-fields", ["m, lc", "parameters of the two-link arm", "remove them"]),
    ("offsets", ["agents.1.offset has 2 entries", "n = 3"]),
    ("limits", ["q_max has 2 entries", "give 3"]),
    ("mujoco-joints", ["arm.mjcf", "['joint1', 'joint2']", "['joint1', 'joint2', 'joint3']"]),
    ("mujoco-missing", ["needs mjcf"]),
    ("two-link-urdf", ["urdf: for model = \"urdf\""]),
])
def test_a_bad_arm_is_refused_naming_the_field_and_the_fix(case, words, tmp_path):
    if case == "missing":
        path = write(tmp_path, urdf=None)
    elif case == "malformed":
        path = write(tmp_path, urdf="<robot name='x'><link name='a'></robot")
    elif case == "xacro":
        path = write(tmp_path, urdf="<xacro:robot xmlns:xacro='http://ros.org/wiki/xacro'/>")
    elif case == "base":
        path = write(tmp_path, base='"hand"')
    elif case == "tip":
        path = write(tmp_path, base='"link2"', tip='"link1"')
    elif case == "two-link-fields":
        path = write(tmp_path, m="2.0", lc="0.3")
    elif case == "joints":
        path = write(tmp_path, joints='["elbow"]')
    elif case == "order":
        path = write(tmp_path, joints='["joint2", "joint1"]')
    elif case == "offsets":
        path = write(tmp_path)
        path.write_text(path.read_text().replace("offset = [0.1, 0.1, 0.1]", "offset = [0.1, 0.1]"))
    elif case == "limits":
        path = write(tmp_path, q_max="[1.0, 1.0]")
    elif case == "mujoco-joints":
        (tmp_path / "two.xml").write_text((EXAMPLES / "arms" / "two_link.xml").read_text())
        path = write(tmp_path, plant='"mujoco"', mjcf='"two.xml"')
    elif case == "mujoco-missing":  # the two-link arm has no file MuJoCo could read
        path = tmp_path / "e.toml"
        path.write_text('[arm]\nplant = "mujoco"\n')
    else:
        path = write(tmp_path, model='"two_link"')
        path.write_text(path.read_text().replace('model = "urdf"\n', ""))
    with pytest.raises(ConfigError) as err:
        config.load(path)
    for w in words:
        assert w in str(err.value), str(err.value)


def test_a_plant_adapter_of_the_paper_arm_gives_the_built_in_bytes(tmp_path, monkeypatch):
    monkeypatch.syspath_prepend(str(EXAMPLES / "adapters"))
    over = ["iterations=2", *SHORT]
    simulate(experiment=config.load(None, over), out=tmp_path / "own", engine="services")
    simulate(experiment=config.load(None, [*over, 'arm.plant="adapter"', 'arm.adapter="plain_floats:connect"']),
             out=tmp_path / "adapter")
    assert (tmp_path / "own" / "metrics.csv").read_text() == (tmp_path / "adapter" / "metrics.csv").read_text()


def test_an_adapter_that_cannot_be_imported_is_named():
    e = config.load(None, ['arm.plant="adapter"', 'arm.adapter="no_such_lab.arm:connect"'])
    with pytest.raises(ConfigError, match="no_such_lab.arm:connect.*cannot import it on this host"):
        simulate(experiment=e)


class _FailingArm:
    """The paper's arm (the built-in plant) whose driver fails at one sample of one trial."""

    armed = True  # fail once, in the first arm made (agent 1's)

    def __init__(self, joints, dt, net):
        import numpy as np

        from dilic.agents.core import arms as a
        from dilic.agents.config import Arm

        self.n, self.fails = 2, type(self).armed
        type(self).armed = False
        self._own = a.TwoLinkPlant(a.two_link_constants(Arm()), dt, np.stack([np.zeros_like(net), net], axis=1))

    def step(self, s, q, qd, tau, qn, qdn):
        if s == 300 and self.fails:  # sample 300 of the first trial
            self.fails = False
            raise RuntimeError("the robot's driver lost its connection")
        self._own.step(s, q, qd, tau, qn, qdn)


def failing_arm(joints, dt, net):
    return _FailingArm(joints, dt, net)


def test_a_plant_that_raises_ends_the_trial_as_an_error_naming_it_and_learning_goes_on():
    e = config.load(None, ["iterations=2", *SHORT, 'arm.plant="adapter"', 'arm.adapter="tests.test_arms:failing_arm"'])
    _FailingArm.armed = True
    rows = simulate(experiment=e)
    first = [r for r in rows if r["iteration"] == 1]
    assert {r["status"] for r in first} == {
        "error: agent 1 at sample 300: RuntimeError: the robot's driver lost its connection"}
    assert {r["samples"] for r in first} == {300}
    assert {r["status"] for r in rows if r["iteration"] == 2} == {"complete"}


def test_the_loop_gain_bound_with_the_arms_inertia_divides_it_by_the_largest_gain_along_the_path():
    """gains.loop_inertia: lambda_i = max over the nominal path q_0(t) + eps_i0 of the largest
    eigenvalue of M(q)^-1 D (D = M at the start pose), so the slice's loop_gain is the
    bound over lambda_i: below it where the arm's M moves away from D, never above."""
    from dilic.agents.services.coordinator import INERTIA_STEP

    exp = config.load(EXAMPLES / "panda.toml", ["T=2.0", 'trial_length={kind="fixed"}', "gains.loop_inertia=true"])
    for a in exp.agents:
        c = agent_slice(exp, a.id)
        D = np.array(c.input_matrix[:7])
        worst = 1.0
        for t in np.arange(0.0, exp.T + 1e-12, INERTIA_STEP):
            q = np.array(exp.reference.value(float(t), 0)) + np.array(a.offset)
            M = np.array(arms.inertia_matrix(c.arm, list(q)))
            worst = max(worst, np.linalg.eigvals(np.linalg.solve(M, D)).real.max())
        assert worst > 1.01  # the Panda's M moves along the path: the bound is lower than without
        np.testing.assert_allclose(c.loop_gain, exp.gains.loop_gain / worst, rtol=1e-9)
    # off, or with D = 1 (the two-link default) or the exact law: the bound as given
    plain = config.load(EXAMPLES / "panda.toml", ["T=2.0", 'trial_length={kind="fixed"}'])
    assert {agent_slice(plain, a.id).loop_gain for a in plain.agents} == {plain.gains.loop_gain}
    two, without = config.load(None, ["gains.loop_inertia=true"]), config.load(None)
    assert [agent_slice(two, a.id) for a in two.agents] == [agent_slice(without, a.id) for a in without.agents]
    exact = config.load(EXAMPLES / "panda.toml", ["gains.loop_inertia=true"], exact=True)
    assert not exact.gains.loop_inertia and {agent_slice(exact, a.id).loop_gain for a in exact.agents} == {0.0}


def test_the_loop_total_bound_counts_the_learnings_own_feedback_and_the_arms_gain_along_its_path():
    """gains.loop_total (a URDF team's default 1.15): sigma_hat and r_hat learn from this
    trial's e at the same sample, so alpha_max^k also keeps alpha (K_i + eta_sigma + eta_r)
    lambda_i dt within it, K_i = max_j (P_j + Lambda_j), eta_r for a follower only, lambda_i
    the arm's largest gain M(q)^-1 D along its nominal path. On the real-arm suite's SO-101
    line at 2 ms it lowers the follower whose loop diverged (agent 5, lambda 4.1), and at
    1 ms no agent's: there loop_gain's bound is the lower one."""
    from dilic.agents.services.coordinator import inertia_ratio

    def alpha_max(exp, i):
        c = agent_slice(exp, i)
        gains = split(*exp.impedance.at(1))
        P = exp.gains.P_at(1, len(c.initial_q))
        K = max(p + lam for p, lam in zip(P, gains.lam))
        return tables.trial_rates(c, tables.build(c), gains, P)[5], K, c

    three = EXAMPLES / "three_link.toml"
    exp = config.load(three, ["dt=0.002"])
    assert exp.gains.loop_total == 1.15 and "loop_total = 1.15" in exp.to_toml()
    for i in (1, 2):  # the slice's bound is over lambda_i
        c = agent_slice(exp, i)
        model = arms.urdf_model(c.arm)
        ratio = inertia_ratio(exp, c.arm, model, exp.agent(i).offset, np.array(c.input_matrix))
        assert c.loop_total == pytest.approx(1.15 / ratio, rel=1e-12)
    # where it binds (a value given that binds on the 3-link pair): the trial's alpha_max
    for dt in (0.001, 0.002):
        for value in (0.3, 0.0):
            given = config.load(three, [f"dt={dt}", f"gains.loop_total={value}"])
            for i in (1, 2):  # agent 1 leads, agent 2 follows
                got, K, c = alpha_max(given, i)
                learn = given.gains.eta_sigma + (0.0 if i in given.leaders else given.gains.eta_r)
                loop = given.gains.loop_gain / (K * dt)
                bound = min(loop, c.loop_total / ((K + learn) * dt)) if value else loop
                assert got == pytest.approx(bound, rel=1e-12)
                assert (got < loop) == (value > 0 and dt == 0.002)  # 0.3 binds at 2 ms only
    team = Path(__file__).parent.parent / "docs" / "learning" / "arms" / "16-five1-mixed-line-N5.toml"
    for dt in (0.001, 0.002):
        on, off = config.load(team, [f"dt={dt}"]), config.load(team, [f"dt={dt}", "gains.loop_total=0"])
        lowered = {i for i in (a.id for a in on.agents) if alpha_max(on, i)[0] < alpha_max(off, i)[0]}
        assert lowered == ({5} if dt == 0.002 else set())
    # two-link teams and the exact law: off
    assert config.load(None).gains.loop_total == 0.0
    assert config.load(three, exact=True).gains.loop_total == 0.0
    assert agent_slice(config.load(three, ["dt=0.002"], exact=True), 2).loop_total == 0.0


def test_a_graph_deeper_than_depth_ref_hops_caps_its_loop_rate_and_its_line_keeps_its_trials():
    """gains.depth_ref (6 hops) and depth_rate (20 /s): a follower's gamma_hat forwards a
    neighbour's one-sample jump to the next hop as it is, and the follower's own answer
    adds to it, so along a line a pulse grows with the depth. For a graph deeper than
    depth_ref hops every agent's loop_gain is at most depth_rate dt, and loop_total is
    lowered in the same ratio, where its input scale D is not from the inertia. The suite's deepest team (6 hops) keeps its bounds; a
    line of 16 two-link arms (15 hops) ended every trial at 2 ms within 25 samples
    without the cap (docs/learning.md, "Deep graphs"), and runs its trial with it."""
    docs = Path(__file__).parent.parent / "docs" / "learning"
    six, deep = docs / "teams" / "01-line1-N7.toml", docs / "teams-wide" / "07-deep-line2-N16.toml"
    # (gains.loop_arm lowers some of these agents' loop_gain on its own: off here, the
    # depth cap alone; loop_arm alone also keeps trial 1 of the line below)
    exp = config.load(six, ["dt=0.002", "gains.loop_arm=0"])
    assert (exp.gains.depth_ref, exp.gains.depth_rate) == (6, 20.0) and "depth_ref = 6" in exp.to_toml()
    assert max(exp.graph.hops().values()) == 6
    assert {agent_slice(exp, a.id).loop_gain for a in exp.agents} == {exp.gains.loop_gain}
    for dt, over, gain in ((0.002, [], 0.04), (0.001, [], 0.02), (0.002, ["gains.depth_rate=10"], 0.02),
                           (0.002, ["gains.depth_rate=100"], 0.11), (0.002, ["gains.depth_ref=15"], 0.11),
                           (0.002, ["gains.depth_ref=0"], 0.11)):
        e = config.load(deep, [f"dt={dt}", "gains.loop_total=0.5", "gains.loop_arm=0", *over])
        assert max(e.graph.hops().values()) == 15 and e.gains.loop_gain == 0.11
        for a in e.agents:
            c = agent_slice(e, a.id)
            assert c.loop_gain == pytest.approx(gain, rel=1e-12)
            assert c.loop_total == pytest.approx(0.5 * gain / 0.11, rel=1e-12)  # unit D: lambda_i = 1
    # with D from the inertia (a URDF arm's default) the arm's gain is the law's already:
    # no cap (a UR5 line of 12 learned worse under it); with D = 1 the cap again
    ur5 = docs / "deep" / "ur5-line-N12.toml"
    for dt, over, gain in ((0.001, [], 0.11), (0.002, [], 0.22), (0.002, ['gains.input_scale="unit"'], 0.04)):
        e = config.load(ur5, [f"dt={dt}", *over])
        assert max(e.graph.hops().values()) == 11
        assert [agent_slice(e, a.id).loop_gain for a in e.agents] == pytest.approx([gain] * 12, rel=1e-12)
    assert config.load(deep, exact=True).gains.depth_ref == 0
    for bad in ("gains.depth_ref=-1", "gains.depth_rate=0", "gains.depth_rate=inf"):
        with pytest.raises(ConfigError, match="depth_r"):
            config.load(deep, [bad])
    ends = {}
    for ref in (6, 0):
        e = config.load(deep, ["dt=0.002", "iterations=1", f"gains.depth_ref={ref}", "gains.loop_arm=0"])
        ends[ref] = simulate(experiment=e)[0]["status"]
    assert ends[6] == "complete"
    assert ends[0].startswith("safety stop: agent 15") and "at sample 23" in ends[0], ends[0]


def test_a_follower_beyond_hold_hops_holds_its_first_h_samples_and_a_deep_line_learns_its_start(tmp_path):
    """gains.hold_hops (6): after each trial a follower more than 6 hops from a leader
    gives its profiles' first h samples (h its hops) the values of sample h, where its
    gamma_hat held no leader's error yet. The slice carries h; the nearer followers,
    the leaders, a graph of 6 hops (the two-link suite's deepest) and the exact law
    carry 0. On the extension's line 08 (12 hops) at 2 ms the worst agent's max |gamma|
    at k = 50 is 1.74 % of k = 1 without it and 0.536 % with it (docs/learning.md,
    "Deep graphs"), and the profiles the run keeps hold those samples as written."""
    from dilic.agents.results import read

    docs = Path(__file__).parent.parent / "docs" / "learning"
    six, deep = docs / "teams" / "01-line1-N7.toml", docs / "teams-wide" / "08-deep-line3-N13.toml"
    exp = config.load(six)
    assert exp.gains.hold_hops == 6 and "hold_hops = 6" in exp.to_toml()
    assert max(exp.graph.hops().values()) == 6
    assert {agent_slice(exp, a.id).hold_hops for a in exp.agents} == {0}
    hops = config.load(deep).graph.hops()
    assert max(hops.values()) == 12
    for over, beyond in (([], 6), (["gains.hold_hops=9"], 9), (["gains.hold_hops=0"], None)):
        x = config.load(deep, over)
        got = {a.id: agent_slice(x, a.id).hold_hops for a in x.agents}
        assert got == {i: h if beyond is not None and h > beyond else 0 for i, h in hops.items()}, over
    exact = config.load(deep, exact=True)
    assert exact.gains.hold_hops == 0 and {agent_slice(exact, i).hold_hops for i in hops} == {0}
    from typer.testing import CliRunner

    from dilic.cli.main import app

    said = CliRunner().invoke(app, ["config", "check", str(deep), "--no-dry-run"])
    assert said.exit_code == 0 and "agents 8, 9, 10, 11, 12, 13 are more than gains.hold_hops = 6" in said.output
    said = CliRunner().invoke(app, ["config", "check", str(six), "--no-dry-run"])
    assert said.exit_code == 0 and "hold_hops" not in said.output
    with pytest.raises(ConfigError, match="hold_hops"):
        config.load(deep, ["gains.hold_hops=-1"])
    worst = {}
    for hold in (6, 0):
        x = config.load(deep, ["dt=0.002", "iterations=50", f"gains.hold_hops={hold}"])
        rows = simulate(experiment=x, out=tmp_path / str(hold))
        ratio = {(r["iteration"], r["agent"]): r["gamma_max"] for r in rows}
        worst[hold] = max(ratio[50, a] / ratio[1, a] for a in hops)
    assert worst[6] < 0.01 < 0.015 < worst[0], worst  # the target of 1 %: met with the hold only
    kept = read(tmp_path / "6").trial(50)
    for i, h in hops.items():
        if h < 2:  # a leader has no samples to hold; at 1 hop hold_start holds sample 0 already
            continue
        for name in ("alpha", "theta", "sigma", "r"):
            arr = kept[f"agent{i}/{name}"]
            assert np.all(arr[:h] == arr[h]) == (h > 6), (i, name)


def test_loop_arm_lowers_the_loop_gain_of_a_light_two_link_arm_and_its_star_keeps_its_trials():
    """gains.loop_arm (2): a two-link agent whose D is 1 gets loop_gain = loop_arm K_i / X_i
    where that is below the team's, X_i the largest eigenvalue of M^-1 S over its nominal
    path (coordinator.arm_loop; tests/test_reference.py computes it on its own). The
    bound is per sample and does not depend on dt. The extension's star of 7 (a leader of
    I = 0.16 kg m^2, a follower of 0.53 kg) ended 99 of 100 trials at 2 ms without it, trial 1
    at sample 606 on the leader; with it trial 1 runs whole."""
    from dilic.agents.services.coordinator import arm_loop, arm_slice

    star = Path(__file__).parent.parent / "docs" / "learning" / "teams-wide" / "02-wide-star3-N7.toml"
    got = {}
    for dt in (0.001, 0.002):
        e = config.load(star, [f"dt={dt}", "gains.loop_total=0.5"])
        assert e.gains.loop_arm == 2.0 and e.gains.loop_gain == 0.11
        got[dt] = []
        for a in e.agents:
            c = agent_slice(e, a.id)
            X, K = arm_loop(e, a.id, arm_slice(e.arm_of(a.id)), a.offset)
            assert c.loop_gain == pytest.approx(min(0.11, 2.0 * K / X), rel=1e-12)
            assert c.loop_total == pytest.approx(0.5 * c.loop_gain / 0.11, rel=1e-12)  # the same ratio
            got[dt].append(c.loop_gain)
    assert got[0.001] == got[0.002]
    assert [i + 1 for i, g in enumerate(got[0.002]) if g < 0.11] == [3, 4]
    assert got[0.002][2] == pytest.approx(0.0701, abs=5e-5) and got[0.002][3] == pytest.approx(0.0675, abs=5e-5)
    off = config.load(star, ["gains.loop_arm=0"])
    assert {agent_slice(off, a.id).loop_gain for a in off.agents} == {0.11}
    assert config.load(star, exact=True).gains.loop_arm == 0.0
    for bad in ("gains.loop_arm=-1", "gains.loop_arm=inf"):
        with pytest.raises(ConfigError, match="loop_arm"):
            config.load(star, [bad])
    # a URDF arm (D = M) and a two-link arm with a D given are not its (without loop_arm_all)
    panda = config.load(EXAMPLES / "panda.toml")
    assert [agent_slice(panda, a.id) for a in panda.agents] == [
        agent_slice(config.load(EXAMPLES / "panda.toml", ["gains.loop_arm=0"]), a.id) for a in panda.agents]
    given = config.load(star, ["gains.input_scale=[1.0, 1.0]"])
    assert {agent_slice(given, a.id).loop_gain for a in given.agents} == {0.11}
    ends = {}
    for arm_bound in (2, 0):
        e = config.load(star, ["dt=0.002", "iterations=1", f"gains.loop_arm={arm_bound}"])
        ends[arm_bound] = simulate(experiment=e)[0]["status"]
    assert ends[2] == "complete"
    assert ends[0].startswith("safety stop: agent 3") and "at sample 606" in ends[0], ends[0]


def test_loop_arm_all_bounds_a_urdf_arms_fastest_loop_as_written_and_is_off_by_default():
    """gains.loop_arm_all (an option, default false): loop_arm's bound for a URDF arm
    too, with S = s_i D + w eta_theta Psi Psi^T D^-1 through M(q)^-1, D the law's at each
    pose (a leader's along its nominal path under input_path "leaders") and Psi the
    gravity columns in the law's units. X_i is computed here on its own, from
    Pinocchio's regressor and inertia, for a line of four SO-101 arms drawn after the
    default was chosen. Off, the slices are those of before; a two-link arm given
    D = [1, 1] gets the loop_gain of the default D = 1 to the last digit."""
    line = ROOT / "docs" / "learning" / "held-out" / "so101-line-N4.toml"
    full = pin.buildModelFromXML(Path(model_files.resolve(
        "example-robot-data:so_arm_description/urdf/so101.urdf", None)).read_text())
    model = pin.buildReducedModel(full, [full.getJointId("gripper")], pin.neutral(full))
    data = model.createData()

    def inertia(q):
        M = pin.crba(model, data, q)
        return np.triu(M) + np.triu(M, 1).T

    lowered = {}
    for dt in (0.001, 0.002):
        e = config.load(line, [f"dt={dt}", "gains.loop_arm_all=true"])
        off = config.load(line, [f"dt={dt}"])
        assert not off.gains.loop_arm_all and e.gains.loop_arm == 2.0
        lam = split(*e.impedance.at(1)).lam
        team = 110 * dt
        lowered[dt] = []
        for a in e.agents:
            c, before = agent_slice(e, a.id), agent_slice(off, a.id)
            assert before.loop_gain == team
            leader = c.leader is not None
            w = 1.0 if leader else 2.0
            d = sum(nb.weight for nb in c.neighbours)
            share = 1.0 + d / (d + leader)  # c_i (d_i + l_i) + c_i d_i, normalised
            s = max(10.0 * share + la for la in lam) + w * (c.eta_sigma + (0.0 if leader else c.eta_r))
            K = max(10.0 + la for la in lam)
            start = inertia(np.array(e.reference.value(0.0, 0)) + a.offset)
            X = 0.0
            for t in np.arange(0.0, e.T + 1e-12, 0.01):
                q = np.array(e.reference.value(float(t), 0)) + a.offset
                M = inertia(q)
                D = M if leader else start
                Y = pin.computeJointTorqueRegressor(model, data, q, np.zeros(5), np.zeros(5))
                Psi = Y[:, c.arm.columns] / np.array(c.arm.column_scale)
                S = s * D + w * c.eta_theta * Psi @ Psi.T @ np.linalg.inv(D)
                X = max(X, np.max(np.abs(np.linalg.eigvals(np.linalg.solve(M, S)))))
            assert c.loop_gain == pytest.approx(min(team, 2.0 * K / X), rel=1e-9)
            assert c.loop_total == pytest.approx(before.loop_total * c.loop_gain / team, rel=1e-12)
            if c.loop_gain < team:
                lowered[dt].append(a.id)
    assert lowered == {0.001: [1], 0.002: [1, 3]}
    star = ROOT / "docs" / "learning" / "teams-wide" / "02-wide-star3-N7.toml"
    unit = config.load(star, ["dt=0.002"])
    given = config.load(star, ["dt=0.002", "gains.input_scale=[1.0, 1.0]", "gains.loop_arm_all=true"])
    assert [agent_slice(given, a.id).loop_gain for a in given.agents] == [
        agent_slice(unit, a.id).loop_gain for a in unit.agents]
