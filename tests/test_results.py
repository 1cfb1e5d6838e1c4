"""The results folder's manifest, and resuming a run from it."""

from __future__ import annotations

import json

import pytest

from dilic.agents.transport.bus import InMemoryBus
from dilic.agents.services.coordinator import Coordinator, config_run_id
from dilic.agents.errors import ConfigError
from dilic.agents.results import ResultsWriter, checkpoint_file, read
from dilic.agents.services.service import AgentService, fetch_config
from dilic.agents.services.simulate import simulate
from dilic.agents.results.storage import Manifest

from .conftest import experiment


def test_a_torn_last_manifest_line_is_cut_off_and_the_records_before_it_kept(tmp_path):
    m = Manifest(tmp_path / "manifest.jsonl")
    m.append({"record": "run", "x": 1.5})
    m.append({"record": "trial", "iteration": 1, "v": float("nan")})
    with open(m.path, "ab") as f:
        f.write(b'{"record": "tri')  # the process died while writing
    records = m.read()
    assert [r["record"] for r in records] == ["run", "trial"]
    m.append({"record": "resume"})  # appends after the cut, not onto the torn bytes
    assert [r["record"] for r in m.read()] == ["run", "trial", "resume"]


def test_a_manifest_edited_in_the_middle_is_refused(tmp_path):
    m = Manifest(tmp_path / "manifest.jsonl")
    m.append({"record": "run"})
    with open(m.path, "ab") as f:
        f.write(b"not json\n")
    m.append({"record": "trial"})
    with pytest.raises(ValueError, match="line 2 is not a manifest record"):
        m.read()


def _folder(tmp_path, iterations=3):
    exp = experiment(f"iterations={iterations}", "dt=0.002", "T=1.0", "trial_length.T_min=0.5")
    out = tmp_path / "run"
    simulate(experiment=exp, out=out)
    return exp, out


def test_resume_takes_the_recorded_trials_from_the_manifest_and_rewrites_metrics(tmp_path):
    exp, out = _folder(tmp_path)
    full = read(out).rows
    lines = (out / "manifest.jsonl").read_text().splitlines(keepends=True)
    (out / "manifest.jsonl").write_text("".join(lines[:2]))  # the run and trial 1: the rest was never recorded
    w = ResultsWriter.resume(out)
    assert w.recorded == 1 and w.run == config_run_id(exp) and w.exp == exp
    assert read(out).rows == [r for r in full if r["iteration"] == 1]
    assert json.loads((out / "manifest.jsonl").read_text().splitlines()[-1]) == {"record": "resume", "next": 2}


def test_resume_refuses_a_changed_config_and_a_new_run_refuses_the_folder(tmp_path):
    exp, out = _folder(tmp_path, iterations=1)
    with pytest.raises(ConfigError, match="continue that run with --resume"):
        ResultsWriter(out, exp)
    (out / "config.toml").write_text((out / "config.toml").read_text().replace("iterations = 1", "iterations = 2"))
    with pytest.raises(ConfigError, match="config.toml was changed after the run started"):
        ResultsWriter.resume(out)


def test_an_unrecorded_trial_run_again_from_the_checkpoints_gives_the_same_numbers(tmp_path):
    # Agents that start from their checkpoints of trial 2, asked by a resumed
    # coordinator to run trial 2 again, learn it from the profiles before it.
    exp, out = _folder(tmp_path, iterations=2)
    recorded = [r for r in read(out).rows if r["iteration"] == 2]
    bus = InMemoryBus()
    co = Coordinator(experiment=exp, bus=bus, run=config_run_id(exp))
    co.serve()
    agents = [AgentService(config=fetch_config(bus, exp.name, a.id, 0.0), bus=bus, checkpoint=checkpoint_file(out, a.id))
              for a in exp.agents]
    for a in agents:
        assert a.last_iteration == 2
    co.start(2)
    bus.poll()
    assert co.complete()
    assert co.result().rows(exp.dt) == recorded


def test_an_agent_without_its_checkpoint_is_named_and_its_trial_records_what_it_learned_from(tmp_path, caplog):
    # A resumed run whose agents lost their checkpoints: they start trial 2 from the
    # initial profiles, and both the agent and the coordinator say so.
    exp, out = _folder(tmp_path, iterations=2)
    bus = InMemoryBus()
    co = Coordinator(experiment=exp, bus=bus, run=config_run_id(exp))
    co.serve()
    for a in exp.agents:
        AgentService(config=fetch_config(bus, exp.name, a.id, 0.0), bus=bus, checkpoint=tmp_path / f"lost-{a.id}.npz")
    co.start(2)
    bus.poll()
    with caplog.at_level("WARNING"):
        result = co.result()
    assert {i: a.report.base for i, a in result.agents.items()} == {1: 0, 2: 0}
    assert "trial 2: agent 1 learned from the profiles of trial 0, not 1" in caplog.text
    assert "agent 2: trial 2 starts from the profiles of trial 0" in caplog.text
    assert read(out).trial(2)["agent1/base"] == 1  # the recorded run learned trial 2 from trial 1


# path: each agent's pose, resumed from its checkpoint; leaders: a leader's nominal path
@pytest.mark.parametrize("scale", ["default", "path", "leaders"])
@pytest.mark.parametrize("engine", ["team", "services"])
def test_an_interrupted_simulation_resumed_writes_the_bytes_of_one_uninterrupted(engine, scale, tmp_path):
    from dilic.agents.results import ResultsWriter

    exp = experiment("iterations=4", "dt=0.002", "T=2.0", 'trial_length={kind="uniform", low=1.0, high=2.0}',
                     *(['gains.input_scale="full"', "gains.input_path=true"] if scale == "path" else []),
                     *(['gains.input_scale="full"', 'gains.input_path="leaders"'] if scale == "leaders" else []))
    simulate(experiment=exp, out=tmp_path / "whole", engine=engine)

    def interrupt(result, rows):
        if result.iteration == 2:
            raise KeyboardInterrupt  # Ctrl-C after trial 2 was recorded

    with pytest.raises(KeyboardInterrupt):
        simulate(experiment=exp, out=tmp_path / "cut", engine=engine, on_trial=interrupt)
    rows = simulate(experiment=exp, engine=engine, resume=ResultsWriter.resume(tmp_path / "cut"))
    assert [r["iteration"] for r in rows] == [1, 1, 2, 2, 3, 3, 4, 4]
    for name in ("metrics.csv", "trials/trial-0004.zip", "checkpoints/agent-2.npz"):
        assert (tmp_path / "cut" / name).read_bytes() == (tmp_path / "whole" / name).read_bytes(), name


def test_a_paced_runs_timing_columns_read_back_and_sum_up_per_agent(tmp_path):
    """metrics.csv of a paced run: the timing columns after the fixed ones, read back as
    written (an unpaced trial of the same run has empty cells), summed per agent by
    results.timing, and in the MATLAB export."""
    from dilic.agents.core.metrics import COLUMNS, TIMING_COLUMNS
    from dilic.agents.results.export import mat_contents
    from dilic.agents.results import Results, metrics_csv, timing

    base = dict(samples=1000, trial_length=1.0, gamma_l2=0.5, gamma_rms=0.25, gamma_mean=0.2, gamma_max=0.4,
                tau_l2=3.0, status="complete")
    paced = [dict(iteration=k, agent=i, **base, periods=1000, missed_periods=k * i, lateness_p50_us=80.0 + i,
                  lateness_p99_us=400.0 * k, lateness_max_us=900.0 * k, clock_offset_us=float("nan") if i == 2 else -3.5)
             for k in (2, 3) for i in (1, 2)]
    rows = [dict(iteration=1, agent=i, **base) for i in (1, 2)] + paced  # trial 1 ran unpaced
    text = metrics_csv(rows)
    assert text.splitlines()[0].split(",") == list(COLUMNS + TIMING_COLUMNS)
    assert text.splitlines()[1].endswith("complete" + "," * len(TIMING_COLUMNS))
    exp = experiment("iterations=3")
    (tmp_path / "config.toml").write_text(exp.to_toml())
    (tmp_path / "metrics.csv").write_text(text)
    back = read(tmp_path).rows
    assert metrics_csv(back) == text
    t1, t2 = timing(back)
    assert (t1.agent, t1.trials, t1.periods, t1.missed) == (1, 2, 2000, 5)
    assert (t2.missed, t2.late_p99, t2.late_max) == (10, 1200.0, 2700.0)
    assert t1.late_p50 == 81.0 and t1.clock_offset == -3.5 and t2.clock_offset != t2.clock_offset  # nan
    assert t2.missed_share == 0.005
    mat = mat_contents(Results(out=tmp_path, experiment=exp, rows=back))["metrics"]
    assert list(mat["missed_periods"][2:]) == [2.0, 4.0, 3.0, 6.0]
    assert timing([dict(iteration=1, agent=1, **base)]) == []  # an unpaced run has no timing


def test_a_folder_written_before_start_line_resumes_with_the_law_it_ran_not_todays_default(tmp_path):
    """A results folder's config.toml holds every value in force; one written before
    gains.start_line (whose default changed a URDF team's law), gains.input_path and
    gains.loop_total (and gains.depth_ref, gains.loop_arm, gains.hold_hops) lacks them. Resumed, it goes on without the
    line, with D at the start pose and without the second bound or the depth's, as it
    ran, where today's default would give 6 ms, 1.15 and 6 hops."""
    import hashlib
    from pathlib import Path

    from dilic.agents import config
    from dilic.agents.config.experiment import INPUT_PATH_URDF

    three = Path(__file__).parent.parent / "examples" / "three_link.toml"
    exp = config.load(three, ["iterations=2", "T=0.2", "trial_length={kind=\"uniform\", low=0.1, high=0.2}"])
    assert exp.gains.start_line == 0.006 and exp.gains.input_path == INPUT_PATH_URDF and exp.gains.loop_total == 1.15
    assert exp.gains.depth_ref == 6 and "depth_ref = 6" in exp.to_toml() and "loop_arm = 2.0" in exp.to_toml()
    assert exp.gains.hold_hops == 6 and "hold_hops = 6" in exp.to_toml()
    out = tmp_path / "run"
    simulate(experiment=exp, out=out)
    lines = (out / "manifest.jsonl").read_text().splitlines(keepends=True)
    (out / "manifest.jsonl").write_text("".join(lines[:2]))  # trial 2 not recorded
    today = ResultsWriter.resume(out).exp.gains
    assert today.start_line == 0.006 and f'input_path = "{INPUT_PATH_URDF}"' in (out / "config.toml").read_text()
    text = (out / "config.toml").read_text()
    old = "".join(line for line in text.splitlines(keepends=True)
                  if not line.startswith(("start_line", "input_path", "loop_total", "depth_ref", "loop_arm",
                                          "hold_hops")))
    assert old != text
    (out / "config.toml").write_text(old)  # as a dilic of before start_line wrote it
    head = json.loads(lines[0])
    head["config_sha256"] = hashlib.sha256(old.encode()).hexdigest()
    (out / "manifest.jsonl").write_text(json.dumps(head) + "\n" + lines[1])
    w = ResultsWriter.resume(out)
    for gains in (w.exp.gains, read(out).experiment.gains):
        assert gains.start_line == 0.0 and gains.input_path == "off" and gains.loop_total == 0.0
        assert gains.depth_ref == 0 and gains.loop_arm == 0.0 and gains.hold_hops == 0
    today = {"start_line": 0.006, "loop_total": 1.15, "input_path": INPUT_PATH_URDF, "depth_ref": 6, "loop_arm": 2.0,
             "hold_hops": 6}
    assert w.exp.gains.model_copy(update=today) == exp.gains  # nothing else differs
