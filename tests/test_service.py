"""Agents and coordinator over the in-memory bus."""

import dataclasses
import math

import numpy as np
import pytest

from dilic.agents.transport.bus import InMemoryBus
from dilic.agents.services.coordinator import agent_slice
from dilic.agents.results import read
from dilic.agents.services.simulate import simulate
from dilic.protocol.messages import AgentConfig, AgentState, LeaderSlice

from .conftest import as_stored, experiment


def _numbers(obj):
    """Every number and field name reachable from a message."""
    if dataclasses.is_dataclass(obj):
        for k in obj.__dataclass_fields__:
            yield k
            yield from _numbers(getattr(obj, k))
    elif hasattr(obj, "model_dump"):
        yield from _numbers(obj.model_dump())
    elif isinstance(obj, dict):
        for k, v in obj.items():
            yield k
            yield from _numbers(v)
    elif isinstance(obj, (list, tuple, np.ndarray)):
        for v in obj:
            yield from _numbers(v)
    else:
        yield obj


def test_a_follower_never_receives_the_reference_or_its_offset():
    exp = experiment("iterations=2", "dt=0.002", "agents.2.offset=[0.237, 0.419]")
    log = []
    simulate(experiment=exp, bus=InMemoryBus(log=log), engine="services")
    delivered_to_2 = [m for key, m in log
                      if key.startswith("dilic/paper/agent/2/config") or key.startswith("dilic/paper/trial")
                      or key == "dilic/paper/agent/1/state"]
    assert any(isinstance(m, AgentConfig) for m in delivered_to_2)
    for m in delivered_to_2:
        if isinstance(m, AgentConfig):
            assert m.leader is None
        seen = set(_numbers(m))
        assert "reference" not in seen
        assert 0.237 not in seen and 0.419 not in seen  # eps_20 (eps_21 = eps_20 - eps_10 is allowed)
    # and the leader does get what it needs
    lead = agent_slice(exp, 1)
    assert isinstance(lead.leader, LeaderSlice) and lead.leader.eps == [0.1, 0.1]


def test_neighbours_exchange_states_of_every_sample_only_through_the_bus():
    exp = experiment("iterations=1", "dt=0.002", 'trial_length={kind="fixed", length=0.4}')
    log = []
    simulate(experiment=exp, bus=InMemoryBus(log=log), engine="services")
    for i in (1, 2):
        states = [m for k, m in log if k == f"dilic/paper/agent/{i}/state"]
        assert [m.sample for m in states] == list(range(200))
        assert all(isinstance(m, AgentState) and m.agent == i for m in states)


def test_a_short_run_reduces_the_error():
    rows = simulate(experiment=experiment("iterations=6", "dt=0.002"))
    for i in (1, 2):
        rms = [r["gamma_rms"] for r in rows if r["agent"] == i]
        assert rms[-1] < 0.25 * rms[0]
        assert all(r["status"] == "complete" for r in rows)


def test_four_agent_ring_with_different_arms_learns():
    exp = experiment(
        "agents=[{id=1, offset=[0.1, 0.1]}, {id=2, offset=[0.2, 0.2], arm={m=1.3, I=0.4}},"
        " {id=3, offset=[0.0, 0.3]}, {id=4, offset=[0.3, 0.0], arm={l=0.8, lc=0.4}}]",
        "edges=[[1, 2], [2, 3], [3, 4], [4, 1]]", "iterations=5", "T=4.0",
        'trial_length={kind="uniform", low=2.0, high=4.0}',
    )
    rows = simulate(experiment=exp)
    for i in (1, 2, 3, 4):
        rms = [r["gamma_rms"] for r in rows if r["agent"] == i]
        assert rms[-1] < 0.5 * rms[0], i


def test_same_seed_same_bytes(tmp_path):
    exp = experiment("iterations=3", "dt=0.002", "T=4.0", 'trial_length={kind="uniform", low=1.0, high=4.0}')
    simulate(experiment=exp, out=tmp_path / "a")
    simulate(experiment=exp, out=tmp_path / "b")
    files = sorted(p.relative_to(tmp_path / "a") for p in (tmp_path / "a").rglob("*") if p.is_file())
    assert {"metrics.csv", "config.toml", "trials/trial-0003.zip", "checkpoints/agent-2.npz"} <= {str(f) for f in files}
    for f in files:
        assert (tmp_path / "a" / f).read_bytes() == (tmp_path / "b" / f).read_bytes(), f
    other = exp.model_copy(update={"seed": 1})
    simulate(experiment=other, out=tmp_path / "c")
    assert (tmp_path / "c" / "metrics.csv").read_bytes() != (tmp_path / "a" / "metrics.csv").read_bytes()


def test_results_folder_contents(tmp_path):
    exp = experiment("iterations=2", "dt=0.002", "T=4.0", 'trial_length={kind="uniform", low=1.0, high=4.0}')
    rows = simulate(experiment=exp, out=tmp_path)
    header = (tmp_path / "metrics.csv").read_text().splitlines()[0]
    assert header.startswith("iteration,agent,samples,trial_length,gamma_l2,gamma_rms,gamma_mean,gamma_max,tau_l2,status")
    res = read(tmp_path)
    assert res.experiment == exp
    assert res.rows == rows  # repr-written floats read back exactly
    trial = res.trial(2)
    S_k = rows[-1]["samples"]
    for name in ("q", "qd", "gamma", "delta", "tau", "tau_l"):
        assert trial[f"agent2/{name}"].shape == (S_k, 2)
    assert trial["agent2/theta"].shape == (exp.samples, 3)
    np.testing.assert_array_equal(trial["t"], np.arange(S_k) * exp.dt)
    with np.load(tmp_path / "checkpoints" / "agent-1.npz") as z:
        assert int(z["iteration"]) == 2
        # the trial file holds the float32 nearest each number of the profile
        np.testing.assert_array_equal(as_stored(z["alpha"]), trial["agent1/alpha"])
        assert not np.array_equal(z["alpha"], trial["agent1/alpha"])  # (and not the number itself)


def test_a_restarted_agent_resumes_its_profiles_from_its_checkpoint(tmp_path):
    exp = experiment("iterations=2", "dt=0.002", "T=2.0", 'trial_length={kind="fixed"}')
    simulate(experiment=exp, out=tmp_path)
    from dilic.agents.services.service import AgentService
    bus = InMemoryBus()
    from dilic.agents.services.coordinator import config_run_id

    a = AgentService(config=agent_slice(exp, 2, run=config_run_id(exp)), bus=bus,
                     checkpoint=tmp_path / "checkpoints" / "agent-2.npz")
    assert a.last_iteration == 2
    np.testing.assert_array_equal(as_stored(a.profiles.alpha), read(tmp_path).trial(2)["agent2/alpha"])


LIFTED = [f"agents.{i}.arm.{f}={v}" for i in (1, 2) for f, v in
          (("q_min", "[-1e300, -1e300]"), ("q_max", "[1e300, 1e300]"), ("qd_max", "[1e300, 1e300]"))]


@pytest.mark.parametrize("engine", ["team", "services"])
@pytest.mark.parametrize("limits, reason", [([], "safety stop: agent "), (LIFTED, "diverged: agent ")],
                         ids=["joint limits", "no limits"])
def test_a_diverging_plant_ends_the_trial_for_everyone_and_learning_goes_on(limits, reason, engine):
    # dt = 10 ms is too coarse for the paper's gains unless they are tied to dt: the plant
    # diverges within samples. The joint limits stop it first; without them it runs until a
    # number is not finite.
    unstabilised = ["gains.normalise=false", "gains.dt_ref=0", "gains.loop_gain=0", "gains.revert=false", "gains.backoff=1", "gains.P_final=30"]
    rows = simulate(experiment=experiment("iterations=2", "dt=0.01", *unstabilised, *limits), engine=engine)
    assert len(rows) == 4
    for k in (1, 2):
        trial = [r for r in rows if r["iteration"] == k]
        assert len({(r["status"], r["samples"]) for r in trial}) == 1, trial  # one end for the team
        assert trial[0]["status"].startswith(reason), trial
        assert trial[0]["status"].endswith(f"at sample {trial[0]['samples']}"), trial
    for r in rows:
        assert r["samples"] < 20 and np.isfinite(r["gamma_rms"]) and np.isfinite(r["tau_l2"])


@pytest.mark.parametrize("engine", ["team", "services"])
def test_a_joint_beyond_its_limit_ends_the_trial_for_everyone_at_that_sample(engine):
    # agent 2's second joint may not pass 0.78 rad (it starts at 0.74); the paper's reference takes it to about 0.82 rad
    exp = experiment("iterations=2", "dt=0.002", "agents.2.arm.q_max=[3.0, 0.78]")
    rows = simulate(experiment=exp, engine=engine)
    for k in (1, 2):
        st = {r["agent"]: (r["status"], r["samples"]) for r in rows if r["iteration"] == k}
        status, samples = st[2]
        assert status.startswith("safety stop: agent 2, q2 = 0.78"), st
        assert status.endswith(f"rad outside [-3.142, 0.78] at sample {samples}"), st
        assert st[1] == st[2], st
        assert 0 < samples < exp.samples


def test_a_state_that_leaves_the_reals_counts_as_divergence():
    from dilic.agents.core import kernels

    # a state this large overflows inside an RK4 stage: the compiled step gives inf or nan, it does not raise
    q, qd = np.zeros(2), np.zeros(2)
    kernels.two_link_rk4(np.array([0.75, 0.5, 1.0, 14.7, 4.9, 9.81]), 0.001, 0, np.array([0.1, 0.2]),
                         np.array([1e200, 1e200]), np.zeros(2), np.zeros((3, 2, 2)), q, qd)
    assert not np.isfinite(np.concatenate([q, qd])).all()
    lim = np.full(2, 1e300)
    assert kernels.breach(q, qd, np.zeros(2), -lim, lim, lim) == 1
    assert kernels.breach(np.zeros(2), np.zeros(2), np.array([np.inf, 0.0]), -lim, lim, lim) == 1
    assert kernels.breach(np.zeros(2), np.array([0.0, 2e300]), np.zeros(2), -lim, lim, lim) == 2
    assert kernels.breach(np.zeros(2), np.zeros(2), np.zeros(2), -lim, lim, lim) == 0


def test_a_checkpoint_of_another_run_is_not_resumed(tmp_path):
    exp = experiment("iterations=1", "dt=0.002", "T=2.0", 'trial_length={kind="fixed"}')
    simulate(experiment=exp, out=tmp_path)
    from dilic.agents.services.service import AgentService
    a = AgentService(config=agent_slice(exp, 2, run="another-run"), bus=InMemoryBus(),
                     checkpoint=tmp_path / "checkpoints" / "agent-2.npz")
    assert a.last_iteration == 0 and np.all(a.profiles.alpha == 1.0)


def test_a_results_folder_is_never_overwritten(tmp_path):
    from dilic.agents.errors import ConfigError
    exp = experiment("iterations=1", "dt=0.002", "T=1.0", 'trial_length={kind="fixed"}')
    simulate(experiment=exp, out=tmp_path)
    before = (tmp_path / "metrics.csv").read_bytes()
    with pytest.raises(ConfigError, match="already holds a run"):
        simulate(experiment=exp, out=tmp_path)
    assert (tmp_path / "metrics.csv").read_bytes() == before


def test_a_neighbours_first_state_of_a_trial_run_again_is_kept_when_it_comes_before_the_start(tmp_path):
    # A resumed coordinator runs an unrecorded trial again; a neighbour may start it (and send
    # its state 0) before this agent hears the start: that state must wait, not be refused.
    from dilic.agents.services.coordinator import Coordinator, config_run_id
    from dilic.agents.services.service import AgentService, fetch_config
    from dilic.protocol import keys

    exp = experiment("iterations=2", "dt=0.002", "T=1.0", 'trial_length={kind="fixed"}')
    simulate(experiment=exp, out=tmp_path, engine="services", trial_dtype="float64")  # compared exactly below
    bus = InMemoryBus()
    co = Coordinator(experiment=exp, bus=bus, run=config_run_id(exp))
    co.serve()
    agents = {i: AgentService(config=fetch_config(bus, "paper", i, 0.0), bus=bus,
                              checkpoint=tmp_path / "checkpoints" / f"agent-{i}.npz") for i in (1, 2)}
    for a in agents.values():
        assert a.last_iteration == 2
    start = co.start(2)  # on the bus, not delivered yet
    c1 = agent_slice(exp, 1)  # agent 1's state at sample 0: the aligned initial state

    def first_state(nonce, dq=0.0):
        return AgentState(experiment="paper", iteration=2, nonce=nonce, sample=0, agent=1,
                          q=[c1.initial_q[0] + dq, c1.initial_q[1]], qd=list(c1.initial_qd), tau_l=[0.0, 0.0],
                          gamma_hat=[0.0, 0.0])

    # first a state for the same trial and sample from a session that never saw this start
    # (a twin of agent 1's credential, or a replay): kept apart, it does not take the slot
    agents[2]._on_state(keys.agent_state("paper", 1), first_state((start.nonce + 1) % 2**53, dq=1e-3))
    agents[2]._on_state(keys.agent_state("paper", 1), first_state(start.nonce))
    assert agents[2].inbox.get(2, 0, start.nonce) and not agents[2].dropped
    bus.poll()
    assert co.complete()
    # (the real agent 1's state 0 comes too, after agent 2 stepped sample 0 with the copy given here: out of lock-step)
    assert agents[2].dropped["state not of this trial's start (its nonce: another session's, or a replay)"] == 1
    result = co.result()
    assert {r["status"] for r in result.rows(exp.dt)} == {"complete"}
    # run again from the profiles it started from, the trial gives the numbers recorded for it
    from dilic.agents.results import metrics_csv

    recorded = (tmp_path / "metrics.csv").read_text().splitlines(keepends=True)
    again = metrics_csv(result.rows(exp.dt)).splitlines(keepends=True)
    assert again[0] == recorded[0] and again[1:] == [ln for ln in recorded[1:] if ln.startswith("2,")]
    trial = read(tmp_path).trial(2)
    for i, a in result.agents.items():
        for name in ("q", "qd", "tau", "alpha", "theta", "sigma", "r"):
            np.testing.assert_array_equal(getattr(a.report, name), trial[f"agent{i}/{name}"], err_msg=(i, name))
        np.testing.assert_array_equal(a.gamma, trial[f"agent{i}/gamma"], err_msg=(i, "gamma"))


def pair_after_trial_1(iterations: int):
    """The paper's pair in memory (1 s trials at 2 ms): a coordinator and both agents on one
    bus, trial 1 run through. Returns (experiment, bus, coordinator, agents by id)."""
    from dilic.agents.services.coordinator import Coordinator
    from dilic.agents.services.service import AgentService, fetch_config

    exp = experiment(f"iterations={iterations}", "dt=0.002", "T=1.0", 'trial_length={kind="fixed"}')
    bus = InMemoryBus()
    co = Coordinator(experiment=exp, bus=bus)
    co.serve()
    agents = {i: AgentService(config=fetch_config(bus, "paper", i, 0.0), bus=bus) for i in (1, 2)}
    co.start(1)
    bus.poll()
    assert co.complete()
    return exp, bus, co, agents


def test_a_neighbours_late_state_of_the_trial_that_just_ended_is_not_a_refusal():
    # Over a network a neighbour's last states of a trial that ended early here can still
    # arrive: expected, counted apart, and not shown as refused (issue 11's "reads like an error")
    from dilic.protocol import keys

    exp, bus, co, agents = pair_after_trial_1(iterations=1)
    assert agents[2].last_iteration == 1
    late = AgentState(experiment="paper", iteration=1, nonce=0, sample=499, agent=1, q=[0.1, 0.2], qd=[0.0, 0.0],
                      tau_l=[0.0, 0.0], gamma_hat=[0.0, 0.0])
    agents[2]._on_state(keys.agent_state("paper", 1), late)
    assert agents[2].stragglers == 1 and not agents[2].dropped and agents[2].status().refused == 0
    # a state of an older trial still is a refusal
    older = AgentState(experiment="paper", iteration=1, nonce=0, sample=3, agent=1, q=[0.1, 0.2], qd=[0.0, 0.0],
                       tau_l=[0.0, 0.0], gamma_hat=[0.0, 0.0])
    agents[2].last_iteration = 2
    agents[2]._on_state(keys.agent_state("paper", 1), older)
    assert agents[2].dropped == {"state of a finished trial": 1}


def test_an_agent_gone_after_the_trial_ended_but_before_its_report_leaves_a_trial_that_does_not_read_as_complete():
    # The team ran the trial through; agent 1's report never reached the coordinator
    # (its process ended, or its link dropped, in between). Its rows are empty: the
    # trial must say why, and must not count among the complete ones.
    from dilic.agents.services.coordinator import Coordinator
    from dilic.agents.results import early_ends
    from dilic.agents.services.service import AgentService, fetch_config
    from dilic.protocol import keys

    exp = experiment("iterations=1", "dt=0.002", "T=1.0", 'trial_length={kind="fixed"}')
    bus = InMemoryBus()
    co = Coordinator(experiment=exp, bus=bus)
    co.serve()
    publish = bus.publish
    bus.publish = lambda key, msg: None if key == keys.agent_report("paper", 1) else publish(key, msg)
    for i in (1, 2):
        AgentService(config=fetch_config(bus, "paper", i, 0.0), bus=bus)
    co.start(1)
    bus.poll()
    assert co.missing() == [1] and not co.complete()
    co.agent_lost(1, "its process ended")
    assert co.complete()
    rows = co.result().rows(exp.dt)
    assert {r["status"] for r in rows} == {
        "lost: agent 1's report never came (its process ended after the trial ended at sample 500)"}
    assert math.isnan(next(r for r in rows if r["agent"] == 1)["gamma_rms"])
    assert early_ends(rows).statuses == {1: rows[0]["status"]}


def test_an_agent_sends_its_report_again_while_no_trial_starts_and_the_coordinator_takes_one():
    """A report lost on the way (seen under load: a chunk of it did not come within 10 s)
    held the coordinator for good, since it starts no trial before it has every report.
    An agent whose report got no next trial start sends it again, after 5 s, then 10, 20,
    up to a minute; the coordinator takes the first that comes and ignores a repeat."""
    exp, bus, co, agents = pair_after_trial_1(iterations=2)
    co._reports.pop(2)  # agent 2's report lost on the way
    assert not co.complete()
    now = agents[2].runner.reported_at
    assert not agents[2].resend_report(now + 4.9)  # not yet
    assert agents[2].resend_report(now + 5.0)
    bus.poll()
    assert co.complete() and co.repeats == 0 and not co.refused
    assert not agents[2].resend_report(now + 5.0 + 9.9) and agents[2].resend_report(now + 15.0)  # then after 10 s
    bus.poll()
    assert co.repeats == 1 and not co.refused  # a repeat of a report it has: ignored, not a refusal
    result = co.result()
    assert {r["status"] for r in result.rows(exp.dt)} == {"complete"}
    # the result is taken and the next trial waits (for an agent that restarts, say): a
    # repeat that comes now is one too (it raised in the coordinator's handler before)
    assert agents[1].resend_report(agents[1].runner.reported_at + 5.0)
    bus.poll()
    assert co.repeats == 2 and not co.refused
    co.start(2)
    bus.poll()
    # trial 2 ran: its report is the one kept now, and sent again on the first delay
    assert agents[2].runner.report.iteration == 2 and agents[2].runner.resends == 0
    assert not agents[2].resend_report(agents[2].runner.reported_at + 4.9)
