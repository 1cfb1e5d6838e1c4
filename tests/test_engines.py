"""The two in-process engines (the compiled team loop and the agent services on an
in-memory bus) write the same bytes, early ends included; a trial has one length."""

import random

import numpy as np
import pytest

from dilic.agents.core import ends
from dilic.agents.transport.bus import InMemoryBus
from dilic.agents.results import read
from dilic.agents.services.simulate import simulate

from .conftest import experiment

UNSTABILISED = ["gains.normalise=false", "gains.dt_ref=0", "gains.loop_gain=0", "gains.revert=false", "gains.backoff=1",
                "gains.estimate=false", "gains.hold_start=false", "gains.eta_theta=0.1", "gains.eta_sigma=0.1",
                "gains.P_final=30"]
MIXED = ("agents=[{id=1, offset=[0.1, 0.1], arm={m=1.4, I=0.4}}, {id=2, offset=[0.2, 0.2]},"
         " {id=3, offset=[0.0, 0.3], arm={m=0.7, l=0.9, lc=0.45}}, {id=4, offset=[0.3, 0.0]}]")
TEAMS = {
    "paper": ["iterations=3", "dt=0.002", "seed=7"],
    # a ring of mixed arms at dt = 2 ms under the law without its stabilisers (the Q-filter and
    # the gain ramp kept): every trial ends on a safety stop (issue 12's case)
    "ring4-breaching": ["iterations=3", "dt=0.002", "seed=3", MIXED, "edges=[[1, 2], [2, 3], [3, 4], [4, 1]]",
                        "leaders=[2]", *UNSTABILISED],
    "line5": ["iterations=2", "dt=0.002", "T=4.0", 'trial_length={kind="uniform", low=2.0, high=4.0}',
              "agents=[{id=1, offset=[0.1, 0.1]}, {id=2, offset=[0.2, 0.2]}, {id=3, offset=[0.0, 0.3]},"
              " {id=4, offset=[0.3, 0.0]}, {id=5, offset=[0.1, 0.2]}]",
              "edges=[[1, 2], [2, 3], [3, 4], [4, 5]]", "leaders=[3]"],
    # the two-link arm with its input scale along its path (the fused kernel, a D per sample)
    "paper-path": ["iterations=3", "dt=0.002", "seed=5", "T=4.0", 'trial_length={kind="uniform", low=2.0, high=4.0}',
                   'gains.input_scale="full"', "gains.input_path=true"],
}


EXAMPLES = __import__("pathlib").Path(__file__).parent.parent / "examples"
ARMS = __import__("pathlib").Path(__file__).parent.parent / "docs" / "learning" / "arms"
SHORT = ["iterations=3", "T=1.0", 'trial_length={kind="uniform", low=0.5, high=1.0}']
# URDF teams: the 3-link example; a mixed team of arms with different p (URs and a Z1 32,
# a Kinova 33 parameters); a Panda star that ends its trials on safety stops with the diagonal scale
# (without loop_total: with it, the lambda_i of the diagonal D holds it)
URDF_TEAMS = {
    "three-link": (EXAMPLES / "three_link.toml", SHORT),
    "mixed-six": (ARMS / "05-six6-mixed-random-N5.toml", SHORT),
    "panda-breaching": (ARMS / "10-seven3-panda-star-N4.toml", [*SHORT, 'gains.input_scale="inertia"', "gains.loop_total=0"]),
    # D along each agent's path (gains.input_path): the full M, and its diagonal
    "mixed-six-path": (ARMS / "05-six6-mixed-random-N5.toml", [*SHORT, "gains.input_path=true"]),
    # a leader's D along its nominal path, the followers' at their start pose
    "mixed-five-leaders": (ARMS / "19-five4-mixed-tree-N5.toml", [*SHORT, 'gains.input_path="leaders"']),
    "three-link-diagonal-path": (EXAMPLES / "three_link.toml",
                                 [*SHORT, 'gains.input_scale="inertia"', "gains.input_path=true"]),
}


@pytest.mark.parametrize("team", URDF_TEAMS)
def test_urdf_arms_run_in_the_team_engine_to_the_services_bytes(team, tmp_path):
    from dilic.agents import config

    path, over = URDF_TEAMS[team]
    exp = config.load(path, over)
    simulate(experiment=exp, out=tmp_path / "team", engine="team")
    simulate(experiment=exp, out=tmp_path / "services", engine="services")
    a, b = files(tmp_path / "team"), files(tmp_path / "services")
    assert a.keys() == b.keys()
    for name in a:
        assert a[name] == b[name], name
    rows = read(tmp_path / "team").rows
    if team == "panda-breaching":  # the breach path of the compiled loop, taken
        assert any(r["status"].startswith("safety stop") for r in rows), [r["status"] for r in rows]
    else:
        assert all(r["status"] == "complete" for r in rows)
    if team == "mixed-six":
        import json

        ps = {len(json.loads(f.read_text())["columns"]) for f in (tmp_path / "team" / "arms").glob("agent-*.json")}
        assert len(ps) > 1, ps  # arms of different p in one compiled loop


def files(folder):
    return {str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


@pytest.mark.parametrize("team", TEAMS)
def test_team_and_services_engines_write_the_same_bytes(team, tmp_path):
    exp = experiment(*TEAMS[team])
    simulate(experiment=exp, out=tmp_path / "team", engine="team")
    simulate(experiment=exp, out=tmp_path / "services", engine="services")
    a, b = files(tmp_path / "team"), files(tmp_path / "services")
    assert a.keys() == b.keys()
    assert {"metrics.csv", "trials/trial-0001.zip", "checkpoints/agent-2.npz"} <= a.keys()
    for name in a:
        assert a[name] == b[name], name


def test_a_breach_gives_the_team_one_length_and_names_where_it_started(tmp_path):
    exp = experiment(*TEAMS["ring4-breaching"])
    simulate(experiment=exp, out=tmp_path)
    res = read(tmp_path)
    prev = None
    for k in res.iterations:
        rows = [r for r in res.rows if r["iteration"] == k]
        assert len({r["samples"] for r in rows}) == 1 and len({r["status"] for r in rows}) == 1, rows
        status, S_k = rows[0]["status"], rows[0]["samples"]
        assert ends.kind_of(status) == ends.SAFETY and status.endswith(f"at sample {S_k}"), status
        trial = res.trial(k)
        for i in (1, 2, 3, 4):
            assert trial[f"agent{i}/q"].shape == (S_k, 2)
            if prev is not None:  # beyond S_k, each agent's profiles are those it started the trial from
                for name in ("alpha", "theta", "sigma", "r"):
                    np.testing.assert_array_equal(trial[f"agent{i}/{name}"][S_k:], prev[f"agent{i}/{name}"][S_k:])
        prev = trial


@pytest.mark.parametrize("engine", ["team", "services"])
def test_a_stop_at_a_given_sample_ends_the_trial_there(engine, tmp_path):
    exp = experiment("iterations=3", "dt=0.002", 'trial_length={kind="fixed"}')
    rows = simulate(experiment=exp, engine=engine, stop_at=lambda k: 700 if k == 2 else None)
    by_k = {k: {(r["samples"], r["status"]) for r in rows if r["iteration"] == k} for k in (1, 2, 3)}
    assert by_k[1] == by_k[3] == {(exp.samples, "complete")}
    assert by_k[2] == {(700, "stopped: stop requested at sample 700")}


def test_a_plant_whose_way_to_the_start_fails_ends_that_trial_as_an_error_and_the_run_goes_on(monkeypatch):
    """A plant that moves to each trial's start itself (``prepare``, a robot behind ROS 2)
    and fails there with any error: the next trial ends at sample 0 as an error that
    names it, the report still goes out, and the trials after a good move complete."""
    from dilic.agents import config
    from dilic.agents.core import arms

    real = arms.build

    class Moving:  # fails on its 1st and 3rd way to a start: before trials 1 and 3
        def __init__(self, inner):
            self.inner, self.calls = inner, 0

        def prepare(self, q, qd):
            self.calls += 1
            if self.calls in (1, 3):
                raise RuntimeError("the driver's socket closed")

        def step(self, *args):
            self.inner.step(*args)

    def build(arm, dt, tab):
        model, plant = real(arm, dt, tab)
        return model, Moving(plant)

    monkeypatch.setattr(arms, "build", build)
    exp = config.load(EXAMPLES / "three_link.toml", ["iterations=4", "T=0.5", 'trial_length={kind="fixed"}'])
    rows = simulate(experiment=exp, engine="services")
    by_k = {k: {(r["samples"], r["status"]) for r in rows if r["iteration"] == k} for k in (1, 2, 3, 4)}
    assert by_k[2] == by_k[4] == {(exp.samples, "complete")}
    for k in (1, 3):
        ((samples, status),) = by_k[k]
        assert samples == 0 and status.startswith("error") and "RuntimeError: the driver's socket closed" in status


@pytest.mark.parametrize("engine", ["team", "services"])
def test_after_a_failed_trial_agents_keep_their_profiles_and_p_backs_off(engine, tmp_path):
    from dilic.protocol.messages import TrialStart

    # agent 2's second joint may not pass 0.78 rad, which the reference reaches: every trial fails
    exp = experiment("iterations=3", "dt=0.002", "agents.2.arm.q_max=[3.0, 0.78]", "gains.revert=true",
                     "gains.backoff=0.5")
    log = []
    rows = simulate(experiment=exp, out=tmp_path, engine=engine, bus=InMemoryBus(log=log))
    assert all(r["status"].startswith("safety stop: agent 2") for r in rows)
    starts = {m.iteration: m.P for _, m in log if isinstance(m, TrialStart)}
    for k in (1, 2, 3):
        assert starts[k] == [0.5 ** (k - 1) * p for p in exp.gains.P_at(k, 2, exp.dt)], k
    res = read(tmp_path)
    for k in (1, 2, 3):  # nothing learned from a failed trial: the initial profiles throughout
        trial = res.trial(k)
        np.testing.assert_array_equal(trial["agent1/alpha"], np.ones(exp.samples))
        np.testing.assert_array_equal(trial["agent2/r"], np.zeros((exp.samples, 2)))


class InterleavedBus(InMemoryBus):
    """Delivery in a seeded random interleaving of the senders, as a network does it:
    each sender's messages to each receiver stay in order (Zenoh's per-session FIFO),
    but which sender's message comes next is drawn at random."""

    def __init__(self, seed: int) -> None:
        super().__init__()
        self._rng = random.Random(seed)

    def poll(self, timeout: float = 0.0) -> bool:
        q, delivered = self._queue, bool(self._queue)
        while q:
            heads, seen = [], set()
            for n, (h, key, _) in enumerate(q):
                lane = (sender(key), getattr(h, "__self__", h))
                if lane not in seen:
                    seen.add(lane)
                    heads.append(n)
            n = self._rng.choice(heads)
            h, key, msg = q[n]
            del q[n]
            h(key, msg)
        return delivered


def sender(key: str) -> str:
    parts = key.split("/")
    return "/".join(parts[2:4]) if parts[2] == "agent" else "coordinator"


TIED_TRIAL = 2  # the trial of ring4-breaching at whose end several arms are past a limit at once


@pytest.fixture(scope="module")
def tie(tmp_path_factory):
    """Trial 2 of ring4-breaching, seen past its end: the status it ends on, and the
    agents past a limit at that sample with their states, from the trial files of a run
    whose limits are out of reach (so the trial goes on beyond the breach) and whose
    trial 1 is stopped where the real one ended (with revert and backoff off, a stop
    and a safety stop at one sample learn the same)."""
    out = tmp_path_factory.mktemp("tie")
    exp = experiment(*TEAMS["ring4-breaching"])
    simulate(experiment=exp, out=out / "limited", engine="team")
    limited = read(out / "limited")
    ended = {r["iteration"]: r for r in limited.rows if r["agent"] == 1}
    S1, S_k = ended[1]["samples"], ended[TIED_TRIAL]["samples"]
    assert not exp.gains.revert and exp.gains.backoff == 1.0
    free = experiment(*TEAMS["ring4-breaching"], f"iterations={TIED_TRIAL}", "arm.qd_max=[1e9, 1e9]",
                      "arm.q_min=[-1e9, -1e9]", "arm.q_max=[1e9, 1e9]")
    simulate(experiment=free, out=out / "free", engine="team", stop_at=lambda k: S1 if k == 1 else S_k + 2)
    real, past = limited.trial(TIED_TRIAL), read(out / "free").trial(TIED_TRIAL)
    states = {}
    for a in exp.agents:
        for name in ("q", "qd", "tau"):  # the same trial up to its end: the free run shows what came next
            assert np.array_equal(real[f"agent{a.id}/{name}"], past[f"agent{a.id}/{name}"][:S_k]), (a.id, name)
        # sample S_k's step gives the state at S_k + 1, the one found beyond the limits
        states[a.id] = [(past[f"agent{a.id}/q"][s], past[f"agent{a.id}/qd"][s]) for s in range(S_k + 2)]
    arms = {a.id: exp.arm_of(a.id) for a in exp.agents}

    def beyond(i, s):
        q, qd = states[i][s]
        arm = arms[i]
        return not (all(lo <= x <= hi for lo, x, hi in zip(arm.q_min, q, arm.q_max))
                    and all(abs(v) <= m for v, m in zip(qd, arm.qd_max)))

    assert not any(beyond(i, s) for i in states for s in range(S_k + 1)), "a limit was passed before the end"
    return dict(status=ended[TIED_TRIAL]["status"], S_k=S_k, past=[i for i in sorted(states) if beyond(i, S_k + 1)],
                state={i: states[i][S_k + 1] for i in states}, arms=arms)


def test_the_tie_is_there_and_the_lowest_agent_id_is_named(tie):
    # several agents past a limit after one sample's step: the tie the interleaving test exists for
    assert len(tie["past"]) >= 2, tie["past"]
    # the rule (ALGORITHM.md section 7, coordinator._first): the earliest sample, then the lowest
    # agent id; within an agent, an angle outside its range first, else the joint speed with the
    # largest |q_j'| / qd_max_j, written to 4 significant digits
    i = min(tie["past"])
    q, qd = tie["state"][i]
    arm = tie["arms"][i]
    assert all(lo <= x <= hi for lo, x, hi in zip(arm.q_min, q, arm.q_max))  # here a speed, not an angle
    j = max(range(len(qd)), key=lambda j: abs(qd[j]) / arm.qd_max[j])
    assert tie["status"] == (f"safety stop: agent {i}, |q{j + 1}'| = {abs(qd[j]):.4g} rad/s above "
                             f"{arm.qd_max[j]:.4g} at sample {tie['S_k']}")


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_the_services_give_the_team_engines_bytes_whatever_order_messages_arrive_in(seed, tie, tmp_path):
    # Several arms breach at the same sample (the fixture shows it): the one named must not
    # depend on which one's word reached the coordinator first (CI once saw agent 2 named over
    # Zenoh, agent 1 in process): the agents told to stop at that sample step it too, to see.
    exp = experiment(*TEAMS["ring4-breaching"])
    simulate(experiment=exp, out=tmp_path / "team", engine="team")
    simulate(experiment=exp, out=tmp_path / "services", engine="services", bus=InterleavedBus(seed))
    tied = {r["status"] for r in read(tmp_path / "services").rows if r["iteration"] == TIED_TRIAL}
    assert tied == {tie["status"]}
    a, b = files(tmp_path / "team"), files(tmp_path / "services")
    assert a.keys() == b.keys()
    for name in a:
        assert a[name] == b[name], name


def test_the_input_scale_along_the_path_is_m_at_the_pose_of_the_last_trial_that_reached_each_sample(tmp_path):
    """gains.input_path (an option): trial 1 is D = M at the start pose's, bit for bit;
    after each trial the agent keeps its own pose of the samples it ran (its checkpoint
    holds it), and the next trial's D at each sample is M there, taken every 10 ms."""
    from dilic.agents import config
    from dilic.agents.core import arms, tables
    from dilic.agents.core.impedance import split
    from dilic.agents.results.storage import load_checkpoint
    from dilic.agents.services.coordinator import agent_slice

    over = ["iterations=2", "T=1.0", 'trial_length={kind="uniform", low=0.5, high=1.0}', "seed=4"]
    path = config.load(EXAMPLES / "three_link.toml", [*over, "gains.input_path=true"])
    full = config.load(EXAMPLES / "three_link.toml", [*over, 'gains.input_path="off"'])
    assert (path.gains.input_path, full.gains.input_path) == ("own", "off")
    for name, exp in (("path", path), ("full", full)):
        simulate(experiment=exp, out=tmp_path / name, keep_trials=2, trial_dtype="float64")
    p, f = read(tmp_path / "path"), read(tmp_path / "full")
    assert [r["samples"] for r in p.rows] == [r["samples"] for r in f.rows]
    one, two = p.trial(1), p.trial(2)
    assert all(np.array_equal(one[k], f.trial(1)[k]) for k in one), "trial 1 is full's"
    assert not np.array_equal(two["agent1/tau"], f.trial(2)["agent1/tau"])
    c = agent_slice(path, 1)
    S1, S2 = len(one["agent1/q"]), len(two["agent1/q"])
    assert S2 < S1 < c.samples  # the seed's lengths: each sample's pose is of the last trial that reached it
    pose = load_checkpoint(tmp_path / "path" / "checkpoints" / "agent-1.npz").profiles.pose
    np.testing.assert_array_equal(pose[:S2], two["agent1/q"])
    np.testing.assert_array_equal(pose[S2:S1], one["agent1/q"][S2:])
    np.testing.assert_array_equal(pose[S1:], np.tile(c.initial_q, (c.samples - S1, 1)))
    M = arms.inertia_function(c.arm)
    g = tables.gains_array(split([1.0] * 3, [15.5] * 3, [7.5] * 3), [10.0] * 3, c.input_scale,
                           tables.build(c).input_matrix)
    n, step = 3, tables.path_step(c.dt)
    table = tables.path_gains(g, tables.path_inertia(pose, M, step, True))
    assert step == 10 and table.shape == (-(-c.samples // step), 5 + 2 * n, n)
    for s in (0, 9, 10, 17, S2 - 1, S2, S1 + 3, c.samples - 1):
        s0 = s - s % step
        np.testing.assert_array_equal(table[s // step, :5], g[:5])
        np.testing.assert_array_equal(table[s // step, 5:5 + n], M(pose[s0]))
        np.testing.assert_allclose(table[s // step, 5 + n:] @ M(pose[s0]), np.eye(n), atol=1e-9)


def test_with_input_path_leaders_a_leaders_d_follows_its_nominal_path_from_trial_1_and_a_followers_stays(tmp_path):
    """gains.input_path = "leaders": a leader's pose is q_0(t_s) + eps_i0 at every sample
    before trial 1 and after every trial (not its measured q; its checkpoint holds it),
    so its D moves from trial 1 on; a follower keeps D at its start pose and no pose."""
    from dilic.agents import config
    from dilic.agents.core import arms, tables
    from dilic.agents.results.storage import load_checkpoint
    from dilic.agents.services.coordinator import agent_slice

    over = ["iterations=2", "T=1.0", 'trial_length={kind="uniform", low=0.5, high=1.0}', "seed=4"]
    lead = config.load(EXAMPLES / "three_link.toml", [*over, 'gains.input_path="leaders"'])  # agent 1 leads
    off = config.load(EXAMPLES / "three_link.toml", [*over, 'gains.input_path="off"'])
    for name, exp in (("leaders", lead), ("off", off)):
        simulate(experiment=exp, out=tmp_path / name, keep_trials=2, trial_dtype="float64")
    a, b = read(tmp_path / "leaders"), read(tmp_path / "off")
    assert [r["samples"] for r in a.rows] == [r["samples"] for r in b.rows]
    one = a.trial(1)
    assert not np.array_equal(one["agent1/tau"], b.trial(1)["agent1/tau"]), "the leader's D moves in trial 1"
    np.testing.assert_array_equal(one["agent1/tau"][0], b.trial(1)["agent1/tau"][0])  # from its start pose's
    c = agent_slice(lead, 1)
    t = np.arange(c.samples) * c.dt
    nominal = c.leader.reference.array(t, 0) + np.asarray(c.leader.eps)
    pose = load_checkpoint(tmp_path / "leaders" / "checkpoints" / "agent-1.npz").profiles.pose
    np.testing.assert_array_equal(pose, nominal)
    assert not np.allclose(pose[: len(one["agent1/q"])], one["agent1/q"], atol=1e-6)  # not what it measured
    assert load_checkpoint(tmp_path / "leaders" / "checkpoints" / "agent-2.npz").profiles.pose is None
    # its D at every sample: M there, not held over 10 ms as along an agent's own path
    M = arms.inertia_function(c.arm)
    assert tables.path_step(c.dt, c.path_nominal) == 1 and tables.path_step(c.dt) == 10
    D = tables.path_inertia(pose, M, 1, True)
    assert D.shape == (c.samples, 6, 3)
    for s in (0, 1, 9, 10, 11, c.samples - 1):
        np.testing.assert_array_equal(D[s, :3], M(nominal[s]))


def test_a_follower_given_a_nominal_path_is_refused_by_name():
    """path_nominal needs a leader's reference: the coordinator gives it to leaders only,
    and an agent given it without one says so instead of failing on a missing table."""
    import dataclasses

    from dilic.agents import config
    from dilic.agents.core import arms, tables
    from dilic.agents.services.coordinator import agent_slice
    from dilic.agents.services.runner import PathScale

    exp = config.load(EXAMPLES / "three_link.toml", ['gains.input_path="leaders"'])
    follower = agent_slice(exp, 2)
    assert not follower.path_nominal
    bad = dataclasses.replace(follower, input_path=True, path_nominal=True)
    with pytest.raises(ValueError, match="agent 2: path_nominal needs input_path and a leader's reference"):
        PathScale(bad, tables.build(bad), arms.inertia_function(bad.arm))
