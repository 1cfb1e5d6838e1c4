"""Configuration: the paper's default, TOML round trip, overrides and refusals."""

import tomllib
from pathlib import Path

import pytest

from dilic.agents import config
from dilic.agents.errors import ConfigError, GraphError
from dilic.agents.core.graph import make_graph


def test_default_is_the_paper():
    e = config.Experiment()
    assert e.name == "paper" and e.samples == 12000 and e.dt == 0.001 and e.iterations == 50
    assert [a.offset for a in e.agents] == [[0.1, 0.1], [0.2, 0.2]]
    assert e.leaders == [1] and e.edges == [(1, 2, 1.0)]
    g = e.gains_at(1)
    assert g.lam == pytest.approx((15.0, 15.0)) and g.gam == pytest.approx((0.5, 0.5))
    assert e.reference.value(0.0) == pytest.approx([0.27, 0.54])


def test_toml_round_trip():
    e = config.load(None, ["gains.P=[12.0, 14.0]", "agents.2.arm.m=1.7", 'trial_length={kind="uniform", low=3.0, high=9.0}'])
    again = config.parse(tomllib.loads(e.to_toml()))
    assert again == e
    assert again.to_toml() == e.to_toml()


def test_the_toml_prints_the_ramp_in_force_only():
    # the default has no P_final: P = 10 throughout, and a printed P_ramp = 20 would act on nothing
    gains = tomllib.loads(config.Experiment().to_toml())["gains"]
    assert gains["P"] == 10.0 and "P_final" not in gains and "P_ramp" not in gains
    assert config.parse(tomllib.loads(config.Experiment().to_toml())) == config.Experiment()
    # a ramp is printed whole, and the exact law's constant P as what it is
    ramp = config.load(None, ["gains.P_final=30", "gains.P_ramp=5"])
    assert {k: tomllib.loads(ramp.to_toml())["gains"][k] for k in ("P", "P_final", "P_ramp")} == \
        {"P": 10.0, "P_final": 30.0, "P_ramp": 5}
    assert config.parse(tomllib.loads(ramp.to_toml())) == ramp
    exact = tomllib.loads(config.load(None, exact=True).to_toml())["gains"]
    assert (exact["P_final"], exact["P_ramp"]) == (10.0, 0)
    # a P_ramp changed without a P_final stays, so that the text loads back to the same experiment
    odd = config.load(None, ["gains.P_ramp=7"])
    assert config.parse(tomllib.loads(odd.to_toml())) == odd


def test_overrides_of_any_field():
    e = config.load(None, ["gains.P=20", "iterations=7", "agents.2.offset=[0.3, 0.4]", "name=mine"])
    assert e.gains.P == 20 and e.iterations == 7 and e.agent(2).offset == [0.3, 0.4] and e.name == "mine"


def test_an_agent_is_addressed_by_its_id_whatever_its_place_in_the_list():
    e = config.load(None, ["agents=[{id=7, offset=[0.1, 0.1]}, {id=3, offset=[0.2, 0.2]}]", "edges=[[7, 3]]",
                           "leaders=[7]", "agents.3.offset=[0.5, 0.6]"])
    assert e.agent(3).offset == [0.5, 0.6] and e.agent(7).offset == [0.1, 0.1]
    with pytest.raises(ConfigError, match=r"no agent with id 1; the agents are \[7, 3\]"):
        config.load(None, ["agents=[{id=7, offset=[0.1, 0.1]}, {id=3, offset=[0.2, 0.2]}]", "edges=[[7, 3]]",
                           "leaders=[7]", "agents.1.offset=[0.5, 0.6]"])
    with pytest.raises(ConfigError, match=r"agents\.3\.offset"):  # errors name the agent by id too
        config.load(None, ["agents=[{id=7, offset=[0.1, 0.1]}, {id=3, offset=[0.2, 0.2]}]", "edges=[[7, 3]]",
                           "leaders=[7]", "agents.3.offset=0.5"])


def test_edges_without_weights_get_weight_one():
    e = config.load(None, ["agents=[{id=1, offset=[0,0]}, {id=2, offset=[0,0]}, {id=3, offset=[0,0]}]",
                           "edges=[[1, 2], [2, 3, 0.5]]"])
    assert e.edges == [(1, 2, 1.0), (2, 3, 0.5)]


def test_file_loading(tmp_path):
    p = tmp_path / "exp.toml"
    p.write_text(config.Experiment(name="from-file", iterations=3).to_toml())
    assert config.load(p).name == "from-file"
    with pytest.raises(ConfigError, match="no such configuration file"):
        config.load(tmp_path / "missing.toml")
    (tmp_path / "bad.toml").write_text("name = ")
    with pytest.raises(ConfigError, match="not valid TOML"):
        config.load(tmp_path / "bad.toml")


@pytest.mark.parametrize("override, field, fix", [
    ("leaders=[]", "leaders", "has no leader"),
    ("impedance.C_d.value=[1.0, 15.4]", "impedance", "C_d is too small for K_d"),
    ("dt=0", "dt", "must be > 0"),
    ("dt=-0.001", "dt", "must be > 0"),
    ("T=12.0005", "T = 12.0005", "choose T as a multiple of dt"),
    ("agents.1.offset=[0.1]", "agents.1.offset", "give 2"),
    ("gains.P=[1.0, 2.0, 3.0]", "gains.P", "give 2"),
    ("impedance.K_d.per_k=[1.5]", "impedance.K_d.per_k", "give 2"),
    ("colour=3", "colour", "unknown field"),
    ("gains.P_gain=3", "gains.P_gain", "unknown field"),
    ("q_filter.f_q=600", "q_filter.f_q", "Nyquist"),
    ("edges=[[1, 3]]", "edges", "not in agents"),
    ("edges=[[1, 1]]", "edges", "self-loop"),
    ("iterations=0", "iterations", "greater than or equal to 1"),
    ('trial_length={kind="uniform", low=3.0, high=13.0}', "trial_length", "give high <= T"),
    ('trial_length={kind="poisson"}', "trial_length", "give kind ="),
    ("name=a/b", "name", "should match pattern"),
    ("agents.1.arm.q_min=[4.0, -3.0]", "joint 1", "q_min = 4.0 is not below q_max"),
    ("agents.1.arm.qd_max=[10.0]", "qd_max", "give 2"),
    ("agents.2.arm.qd_max=[10.0, 0.0]", "qd_max", "give speed limits > 0"),
    ("agents.2.arm.q_max=[0.1, 3.0]", "agents.2: joint 1 starts at", "widen agents.2.arm.q_min/q_max/qd_max"),
    ('reference={joints=[{offset=0.1}]}', "reference.joints", "give 2"),
    ('arm.ros2={namespace="/arm1"}', "ros2", 'set plant = "ros2" or remove it'),
    ('arm.plant="ros2"', "", ""),  # the defaults: accepted
])
def test_bad_config_is_refused_naming_field_and_fix(override, field, fix):
    if not field:
        config.load(None, [override])
        return
    with pytest.raises(ConfigError) as info:
        config.load(None, [override])
    assert field in str(info.value) and fix in str(info.value)


def test_graph_error_names_the_component_without_leader():
    with pytest.raises(GraphError, match=r"component \[3, 4\] has no leader"):
        make_graph([1, 2, 3, 4], [(1, 2, 1.0), (3, 4, 1.0)], [1])
    g = make_graph([1, 2, 3, 4], [(1, 2, 1.0), (3, 4, 1.0)], [1, 4])
    assert g.components() == [[1, 2], [3, 4]]


def test_graph_refusals():
    with pytest.raises(GraphError, match="given twice"):
        make_graph([1, 2], [(1, 2, 1.0), (2, 1, 1.0)], [1])
    with pytest.raises(GraphError, match="weights must be > 0"):
        make_graph([1, 2], [(1, 2, 0.0)], [1])
    with pytest.raises(GraphError, match="leaders: agent 5"):
        make_graph([1, 2], [(1, 2, 1.0)], [5])


def test_bad_override_syntax():
    with pytest.raises(ConfigError, match="expected FIELD=VALUE"):
        config.load(None, ["gains.P"])
    with pytest.raises(ConfigError, match="no agent with id 5"):
        config.load(None, ["agents.5.offset=[0, 0]"])
    with pytest.raises(ConfigError, match="not an entry of a list of 1"):
        config.load(None, ["edges.3=[1, 2]"])


def test_toml_writer_round_trips_awkward_values():
    import math

    from dilic.agents.config import tomlout
    data = {"s": 'a "quoted"\\ line\nnext \u00e9', "weird key": 1, "f": [0.1, 1e-300, -2.5e17, 3.0],
            "b": True, "t": {"x": {"y": [1, 2]}}, "arr": [{"a": 1}, {"a": 2, "b": "x" * 120}],
            "inf": math.inf}
    assert tomllib.loads(tomlout.dumps(data)) == data


def test_default_gain_a_ramp_on_request_and_the_exact_law():
    e = config.Experiment()
    assert {e.gains.P_at(k, 2)[0] for k in (1, 2, 11, 21, 22, 300)} == {10.0}
    r = config.load(None, ["gains.P_final=30", "gains.P_ramp=20"])
    assert [r.gains.P_at(k, 2)[0] for k in (1, 2, 11, 21, 22, 300)] == [10.0, 11.0, 20.0, 30.0, 30.0, 30.0]
    assert r.gains.P_at(21, 2, dt=0.002)[0] == 30.0  # as given at any dt by default
    tied = config.load(None, ["gains.P_final=30", "gains.dt_ref=0.001"])
    assert tied.gains.P_at(21, 2, dt=0.002)[0] == 15.0  # tied to dt: dt_ref / dt = 0.5
    assert tied.gains.rates_at(0.002)["eta_r"] == 5.0
    x = config.load(None, ["gains.P=12"], exact=True)
    assert x.q_filter.f_q == 0.0
    assert {x.gains.P_at(k, 2)[0] for k in (1, 5, 50)} == {12.0}


def test_eta_sigma_f_q_and_loop_gain_default_by_the_teams_arms_and_say_what_is_in_force(tmp_path):
    """Two-link teams: eta_sigma 1, f_q 10 Hz, loop_gain 0.11 at any dt; a team with a
    URDF arm: 4, 40 Hz and 110 /s, within the per-sample values measured (0.11 and
    40 Hz at 1 ms, 0.22 and 40 Hz at 2 ms, 0.22 and 20 Hz at 4 ms, 0.11 and 80 Hz at
    0.5 ms: the real-arm suite's screens, docs/learning.md). config show prints the
    values in force, which load back; a value given is kept; --exact-law is the
    paper's (0.1, no filter, no bound), from a results folder's config.toml too, where
    the defaults stand written out."""
    from dilic.agents.services.coordinator import agent_slice

    three = Path(__file__).parent.parent / "examples" / "three_link.toml"
    two, urdf = config.load(None), config.load(three)
    assert (two.gains.eta_sigma, two.q_filter.f_q) == (1.0, 10.0)
    assert (urdf.gains.eta_sigma, urdf.q_filter.f_q) == (4.0, 40.0)  # the example's dt, 1 ms
    text = urdf.to_toml()
    assert 'eta_sigma = 4.0' in text and 'f_q = 40.0' in text
    assert config.parse(tomllib.loads(text)) == urdf
    assert urdf.gains.loop_gain == 0.11 and 'loop_gain = 0.11' in text
    at = lambda dt, base=three: config.load(base, [f"dt={dt}"])  # noqa: E731
    assert [(at(dt).q_filter.f_q, at(dt).gains.loop_gain) for dt in (0.0005, 0.001, 0.002, 0.004)] == [
        (80.0, 0.11), (40.0, 0.11), (40.0, 0.22), (20.0, 0.22)]
    assert at(0.002).gains.eta_sigma == 4.0
    assert [(at(dt, None).q_filter.f_q, at(dt, None).gains.loop_gain) for dt in (0.001, 0.002)] == [
        (10.0, 0.11), (10.0, 0.11)]
    given = config.load(three, ["gains.eta_sigma=2", "q_filter.f_q=15", "dt=0.002", "gains.loop_gain=0.15"])
    assert (given.gains.eta_sigma, given.q_filter.f_q, given.gains.loop_gain) == (2.0, 15.0, 0.15)
    for exp in (config.load(three, exact=True), config.load(None, exact=True)):
        assert (exp.gains.eta_sigma, exp.q_filter.f_q, exp.gains.loop_gain) == (0.1, 0.0, 0.0)
    (tmp_path / "shown.toml").write_text(text)  # the defaults written out, as in a results folder
    assert config.load(tmp_path / "shown.toml") == urdf
    shown = config.load(tmp_path / "shown.toml", exact=True)
    assert (shown.gains.eta_sigma, shown.q_filter.f_q) == (0.1, 0.0)
    c = agent_slice(urdf, 1)
    assert (c.eta_sigma, c.q_filter.f_q) == (4.0, 40.0)
    assert agent_slice(two, 1).eta_sigma == 1.0


def test_start_line_is_6_ms_for_a_team_with_a_urdf_arm_0_for_two_link_arms_and_off_in_the_exact_law(tmp_path):
    """gains.start_line: theta's first 6 ms continue the line after them, for a team
    with a URDF arm (the real-arm suite's screen, docs/learning.md); two-link teams
    keep the law of before. It reaches the agents (and so every engine) as seconds;
    a value under half a sample is refused, naming what to give."""
    from dilic.agents.services.coordinator import agent_slice

    three = Path(__file__).parent.parent / "examples" / "three_link.toml"
    urdf, two = config.load(three), config.load(None)
    assert (urdf.gains.start_line, two.gains.start_line) == (0.006, 0.0)
    assert 'start_line = 0.006' in urdf.to_toml()
    assert config.load(three, ["dt=0.002"]).gains.start_line == 0.006  # a time: 3 samples at 2 ms, 6 at 1 ms
    assert agent_slice(urdf, 1).start_line == 0.006 and agent_slice(two, 1).start_line == 0.0
    assert config.load(None, ["gains.start_line=0.004"]).gains.start_line == 0.004  # given: kept
    assert config.load(three, exact=True).gains.start_line == 0.0
    with pytest.raises(ConfigError, match=r"start_line = 0.0004 s is less than half a sample at dt = 0.001 s"):
        config.load(three, ["gains.start_line=0.0004"])
    for bad in ("inf", "nan", "-0.001"):
        with pytest.raises(ConfigError, match=r"gains\.start_line"):
            config.load(three, [f"gains.start_line={bad}"])


def test_the_input_scale_along_the_path_is_kept_as_given_and_off_in_the_exact_law():
    """gains.input_path: INPUT_PATH_URDF for a team with a URDF arm, off for two-link
    teams; config.toml prints the value in force; true and false (results folders of
    before "leaders") read as "own" and "off"; the agents get it where D is from the
    inertia, and with "leaders" only a leader follows a path, its nominal one."""
    from dilic.agents.config.experiment import INPUT_PATH_URDF
    from dilic.agents.services.coordinator import agent_slice

    three = Path(__file__).parent.parent / "examples" / "three_link.toml"  # agent 1 leads agent 2
    urdf, two = config.load(three), config.load(None)
    assert (urdf.gains.input_path, two.gains.input_path) == (INPUT_PATH_URDF, "off")
    assert f'input_path = "{INPUT_PATH_URDF}"' in urdf.to_toml() and 'input_path = "off"' in two.to_toml()
    for given, mode in (("true", "own"), ("false", "off"), ('"own"', "own"), ('"leaders"', "leaders")):
        exp = config.load(three, [f"gains.input_path={given}"])
        assert exp.gains.input_path == mode and f'input_path = "{mode}"' in exp.to_toml()
        assert config.load(three, [f"gains.input_path={given}"], exact=True).gains.input_path == "off"
    with pytest.raises(ConfigError, match="input_path"):
        config.load(three, ['gains.input_path="nominal"'])
    own, leaders = (config.load(three, [f'gains.input_path="{m}"']) for m in ("own", "leaders"))
    off = config.load(three, ['gains.input_path="off"'])
    assert [(agent_slice(own, i).input_path, agent_slice(own, i).path_nominal) for i in (1, 2)] == [(True, False)] * 2
    assert [(agent_slice(leaders, i).input_path, agent_slice(leaders, i).path_nominal) for i in (1, 2)] \
        == [(True, True), (False, False)]
    assert not any(agent_slice(off, i).input_path or agent_slice(off, i).path_nominal for i in (1, 2))
    # D = 1 (or given values) has no inertia to follow
    for mode in ("own", "leaders"):
        assert not agent_slice(config.load(None, [f'gains.input_path="{mode}"']), 1).input_path
        assert not agent_slice(config.load(three, ['gains.input_scale="unit"', f'gains.input_path="{mode}"']), 1).input_path
        assert agent_slice(config.load(three, ['gains.input_scale="inertia"', f'gains.input_path="{mode}"']), 1).input_path


def test_the_exact_law_has_none_of_the_defaults_additions_and_the_papers_rates():
    d, x = config.load(None).gains, config.load(None, exact=True).gains
    assert d.estimate and d.hold_start and d.normalise and d.loop_gain > 0
    assert not (x.estimate or x.hold_start or x.normalise or x.revert) and x.loop_gain == 0 and x.dt_ref == 0
    assert (d.eta_theta, d.eta_sigma) == (0.5, 1.0)
    assert (x.eta_alpha, x.eta_theta, x.eta_sigma, x.eta_r) == (0.1, 0.1, 0.1, 10.0)  # ALGORITHM.md section 5
    # a rate the user chose is a parameter of the law, kept under --exact-law
    assert config.load(None, ["gains.eta_theta=0.3"], exact=True).gains.eta_theta == 0.3
    # the agents' slices carry the choice
    from dilic.agents.services.coordinator import agent_slice
    e = config.load(None, exact=True)
    assert not agent_slice(e, 2).estimate and not agent_slice(e, 2).hold_start
    assert agent_slice(config.load(None), 2).estimate


def test_a_bad_value_is_refused_in_dilics_words_not_pydantics():
    """The value given and what is wanted, one line per field: no branch names of
    pydantic's unions ('gains.P.float'), no regular expressions."""
    cases = {
        "gains.P=abc": "gains.P: 'abc' is not valid here; give a number or a list of numbers",
        'gains.input_scale="foo"': "gains.input_scale: 'foo' is not valid here; give one of 'unit', 'inertia', "
                                   "'full' or a list of numbers",
        "iterations=abc": "iterations: 'abc' is not a whole number",
        "gains.normalise=3": "gains.normalise: 3 is not true or false",
        'arm.model="x"': "arm.model: 'x' is not one of: 'two_link', 'urdf'",
        'disturbance.joints=[{terms=[{amplitude=1.0,freq_hz=1.0,fn="cosine"}]}]':
            "disturbance.joints.0.terms.0.fn: 'cosine' is not one of: sin, cos",
    }
    for override, line in cases.items():
        with pytest.raises(ConfigError) as err:
            config.load(None, [override])
        assert str(err.value) == f"invalid configuration:\n  {line}", (override, str(err.value))


@pytest.mark.parametrize("ros2, words", [
    ('{namespace="arm1"}', 'ros2.namespace = \'arm1\': give an absolute ROS 2 name, e.g. "/arm1"'),
    ('{command="effort controller/commands"}', "ros2.command = 'effort controller/commands' is not a ROS 2 topic"),
    ('{state="joint_states//x"}', "is not a ROS 2 topic name"),
    ('{start="2nd/start"}', "none led by a digit"),
    ('{state="effort_controller/commands"}', "command, state and start must be three topics"),
    ('{timeout=0}', "timeout"),
    ('{reliability="sometimes"}', "reliability"),
])
def test_a_ros2_plants_topics_are_checked_before_anything_starts(ros2, words):
    with pytest.raises(ConfigError) as info:
        config.load(None, ['arm.plant="ros2"', f"arm.ros2={ros2}"])
    assert words in str(info.value), str(info.value)


def test_an_agents_own_ros2_table_keeps_the_teams_other_fields(tmp_path):
    path = tmp_path / "team.toml"
    path.write_text('[arm]\nplant = "ros2"\n[arm.ros2]\ntimeout = 0.25\nstate = "robot/joint_states"\n'
                    '[[agents]]\nid = 1\noffset = [0.1, 0.1]\n[agents.arm.ros2]\nnamespace = "/arm1"\n'
                    '[[agents]]\nid = 2\noffset = [0.2, 0.2]\n')
    e = config.load(path)
    one, two = e.arm_of(1).ros2, e.arm_of(2).ros2
    assert (one.namespace, one.timeout, one.state) == ("/arm1", 0.25, "robot/joint_states")
    assert (two.namespace, two.timeout, two.state) == ("", 0.25, "robot/joint_states")
    assert one.command == "effort_controller/commands"
