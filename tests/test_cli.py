"""The dilic command through typer's CliRunner."""

import tomllib
from pathlib import Path

import pytest
from typer.testing import CliRunner

from dilic.agents import config
from dilic.cli.main import app
from dilic.protocol.messages import PROTOCOL_VERSION

runner = CliRunner()
SHORT = ["--iterations", "2", "--dt", "0.002", "--set", "T=2.0", "--set", 'trial_length={kind="uniform", low=1.0, high=2.0}']


def test_config_show_prints_the_paper_as_toml_that_loads_back():
    res = runner.invoke(app, ["config", "show"])
    assert res.exit_code == 0, res.output
    assert config.parse(tomllib.loads(res.output)) == config.Experiment()


def test_config_show_applies_overrides_and_a_file(tmp_path):
    p = tmp_path / "exp.toml"
    p.write_text(config.Experiment(name="lab").to_toml())
    res = runner.invoke(app, ["config", "show", str(p), "--set", "gains.P=20", "--seed", "4", "--dt", "0.002"])
    assert res.exit_code == 0, res.output
    e = config.parse(tomllib.loads(res.output))
    assert (e.name, e.gains.P, e.seed, e.dt) == ("lab", 20, 4, 0.002)


def test_simulate_writes_the_results_folder_and_report_reads_it(tmp_path):
    out = tmp_path / "run"
    res = runner.invoke(app, ["simulate", *SHORT, "--out", str(out)])
    assert res.exit_code == 0, res.output
    assert "Impedance error gamma_rms per agent" in res.output
    for f in ("config.toml", "metrics.csv", "trials/trial-0002.zip", "checkpoints/agent-1.npz",
              "plots/error_per_iteration.png", "plots/error_per_iteration.pdf", "plots/gamma_agent2.png",
              "plots/torque_agent1.pdf", "plots/trial_lengths.png"):
        assert (out / f).is_file(), f
    assert len((out / "metrics.csv").read_text().splitlines()) == 1 + 2 * 2
    (out / "plots" / "gamma_agent1.png").unlink()
    res = runner.invoke(app, ["report", str(out)])
    assert res.exit_code == 0, res.output
    assert (out / "plots" / "gamma_agent1.png").is_file()
    assert "(k=1)" in res.output and "(k=2)" in res.output
    assert "every one of the 2 trials ran its full drawn length" in res.output


RING = ["--set", "agents=[{id=1, offset=[0.1, 0.1], arm={m=1.4, I=0.4}}, {id=2, offset=[0.2, 0.2]},"
        " {id=3, offset=[0.0, 0.3], arm={m=0.7, l=0.9, lc=0.45}}, {id=4, offset=[0.3, 0.0]}]",
        "--set", "edges=[[1, 2], [2, 3], [3, 4], [4, 1]]", "--set", "leaders=[2]"]


def test_a_run_that_ends_on_safety_stops_says_so_first_and_exits_non_zero(tmp_path):
    # a ring of mixed arms at dt = 2 ms with the exact law: every trial ends on a safety stop
    out = tmp_path / "run"
    res = runner.invoke(app, ["simulate", "--iterations", "3", "--dt", "0.002", "--seed", "3", "--exact-law", *RING,
                              "--no-plots", "--out", str(out)])
    assert res.exit_code == 3, res.output
    assert "early ends: 3 of 3 trials (safety stop 3)" in res.output
    assert "ended on a safety stop or a divergence, the first at k = 1: safety stop: agent" in res.output
    assert res.output.index("early ends") < res.output.index("Impedance error")
    assert "over the 0 complete trials of 3" in res.output and "no complete trial" in res.output
    res = runner.invoke(app, ["report", str(out), "--no-plots"])
    assert res.exit_code == 3 and "early ends: 3 of 3 trials" in res.output


def test_learning_ratios_use_complete_trials_only():
    from dilic.agents.results import early_ends, summarise

    row = lambda k, rms, status="complete": dict(iteration=k, agent=1, gamma_rms=rms, status=status)  # noqa: E731
    rows = [row(1, 1.0), row(2, 0.01, "stopped: stop requested"), row(3, 0.5), row(4, 0.001, "safety stop: agent 1"),
            row(5, 0.2)]
    (s,) = summarise(rows)
    assert (s.first, s.last, s.ratio, s.below_5pc) == (1, 5, 0.2, None)
    early = early_ends(rows)
    assert early.by_kind == {"stopped": 1, "safety stop": 1} and early.failures == 1 and early.failing


def test_simulate_default_folder_is_under_runs(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    res = runner.invoke(app, ["simulate", *SHORT, "--no-plots"])
    assert res.exit_code == 0, res.output
    (folder,) = (tmp_path / "runs").iterdir()
    assert folder.name.endswith("-paper") and (folder / "metrics.csv").is_file()


def test_a_bad_config_is_refused_before_anything_runs(tmp_path):
    out = tmp_path / "never"
    res = runner.invoke(app, ["simulate", "--set", "leaders=[]", "--out", str(out)])
    assert res.exit_code == 2
    assert "has no leader" in res.output
    assert not out.exists()
    res = runner.invoke(app, ["simulate", "--dt", "0", "--out", str(out)])
    assert res.exit_code == 2 and "dt" in res.output and not out.exists()


def test_report_of_a_folder_that_is_not_a_run(tmp_path):
    res = runner.invoke(app, ["report", str(tmp_path)])
    assert res.exit_code == 2
    assert "config.toml: not found" in res.output and "a dilic results folder?" in res.output


def test_a_folder_given_as_config_or_an_out_that_cannot_be_made_is_one_line_error_not_a_traceback(tmp_path):
    (tmp_path / "afile").write_text("x")
    (tmp_path / "binary.toml").write_bytes(b"\xff\xfe\x00bad")
    cases = [
        (["simulate", str(tmp_path)], "a folder, not an experiment file"),
        (["config", "show", str(tmp_path)], "a folder, not an experiment file"),
        (["simulate", str(tmp_path / "binary.toml")], "not a text file"),
        (["simulate", *SHORT, "--out", str(tmp_path / "afile" / "run")], "cannot create this folder"),
        (["simulate", *SHORT, "--out", str(tmp_path / "afile")], "a file of that name exists"),
        (["sweep", "--fix", "iterations=2", "--out", str(tmp_path / "afile")], "a file of that name exists"),
    ]
    for args, words in cases:
        res = runner.invoke(app, args)
        assert res.exit_code == 2, (args, res.output)
        assert words in res.output and "Traceback" not in res.output, (args, res.output)
        assert res.exception is None or isinstance(res.exception, SystemExit), (args, repr(res.exception))


def test_an_out_that_holds_a_run_is_refused_before_anything_starts_with_the_commands_own_resume(tmp_path):
    out = tmp_path / "run"
    assert runner.invoke(app, ["simulate", *SHORT, "--iterations", "1", "--out", str(out), "--no-plots"]).exit_code == 0
    before = (out / "metrics.csv").read_text()
    res = runner.invoke(app, ["simulate", *SHORT, "--out", str(out), "--no-plots"])
    assert res.exit_code == 2, res.output
    text = " ".join(res.output.split())
    assert f"continue that run with `dilic simulate --resume {out}`" in text, text
    assert "experiment" not in text and "coordinator" not in text, text  # no header, no progress: refused first
    assert (out / "metrics.csv").read_text() == before
    res = runner.invoke(app, ["simulate", "--resume", str(tmp_path)])
    text = " ".join(res.output.split())
    assert res.exit_code == 2 and "`dilic simulate`, `dilic run` or `dilic coordinator`" in text, text


def test_a_recording_that_cannot_be_written_is_refused_before_anything_starts(tmp_path):
    (tmp_path / "afolder").mkdir()
    cases = [("/proc/1/x.mcap", "cannot write this file"), (str(tmp_path / "none" / "x.mcap"), "no folder"),
             (str(tmp_path / "afolder"), "a folder; give a file name")]
    for command in ("run", "coordinator"):
        for path, words in cases:
            out = tmp_path / f"{command}-out"
            res = runner.invoke(app, [command, *SHORT, "--record", path, "--out", str(out)])
            assert res.exit_code == 2 and words in " ".join(res.output.split()), (command, path, res.output)
            assert not out.exists(), (command, path)  # no empty results folder left behind
    res = runner.invoke(app, ["record", "--out", "/proc/1/x.mcap"])
    assert res.exit_code == 2 and "cannot write this file" in res.output, res.output


def test_the_team_engine_on_a_team_it_cannot_run_is_refused_before_a_results_folder_is_made(tmp_path):
    out = tmp_path / "run"
    res = runner.invoke(app, ["simulate", str(Path(__file__).parent.parent / "examples" / "paper_mujoco.toml"), "--engine", "team", "--out", str(out)])
    text = " ".join(res.output.split())
    assert res.exit_code == 2 and "run them with --engine services" in text, text
    assert "iterations" not in text and not out.exists(), text  # refused before the bar and the folder


def test_export_writes_a_mat_file_that_scipy_reads_back_with_the_npz_numbers(tmp_path):
    import numpy as np
    from scipy.io import loadmat

    from dilic.agents.results import read

    out, mat = tmp_path / "run", tmp_path / "run.mat"
    assert runner.invoke(app, ["simulate", *SHORT, "--out", str(out), "--no-plots"]).exit_code == 0
    res = runner.invoke(app, ["export", str(out), "--mat", str(mat)])
    assert res.exit_code == 0, res.output
    m = loadmat(mat, simplify_cells=True)
    r = read(out)
    assert m["config"] == (out / "config.toml").read_text()
    assert m["units"]["q"] == "rad" and m["units"]["gamma"] == "rad/s" and m["units"]["tau"] == "N m"
    assert list(m["metrics"]["gamma_rms"]) == [row["gamma_rms"] for row in r.rows]
    assert list(m["metrics"]["status"]) == [row["status"] for row in r.rows]
    for k in r.iterations:
        z, t = r.trial(k), m["trials"][f"k{k:04d}"]
        np.testing.assert_array_equal(t["t"], z["t"])
        for i in r.agents:
            for name in ("q", "qd", "tau", "tau_l", "gamma", "delta", "theta"):
                np.testing.assert_array_equal(t[f"agent{i}"][name], z[f"agent{i}/{name}"], err_msg=(k, i, name))
    assert runner.invoke(app, ["export", str(tmp_path / "nothing"), "--mat", str(mat)]).exit_code == 2
    assert runner.invoke(app, ["export", str(out), "--mat", str(tmp_path / "x.txt")]).exit_code == 2


def test_version_and_help_text_that_reads_right():
    res = runner.invoke(app, ["--version"])
    assert res.exit_code == 0 and res.output.startswith("dilic ") and f"protocol {PROTOCOL_VERSION}" in res.output, res.output
    res = runner.invoke(app, ["simulate", "--help"], env={"COLUMNS": "200"})
    assert "Sample time [s]" in res.output, res.output  # rich once ate "[s]" as markup
    res = runner.invoke(app, ["run", "--help"], env={"COLUMNS": "200"})
    assert "Log every join" in res.output, res.output


@pytest.mark.parametrize("every, kept", [(1, [1, 2, 3, 4, 5, 6, 7]), (3, [1, 4, 7]), (4, [1, 5, 7]), (0, [])])
def test_keep_trials_keeps_every_nth_trials_series_and_every_trials_metrics(every, kept, tmp_path):
    """`--keep-trials N`: trials/ holds trials 1, 1 + N, ... and the last; 0: none. metrics.csv,
    the checkpoints and the trials kept are those of a run that keeps every trial."""
    args = ["simulate", "--iterations", "7", *SHORT[2:], "--no-plots"]
    assert runner.invoke(app, [*args, "--out", str(tmp_path / "all")]).exit_code == 0
    res = runner.invoke(app, [*args, "--keep-trials", str(every), "--out", str(tmp_path / "some")])
    assert res.exit_code == 0, res.output
    some, everything = tmp_path / "some", tmp_path / "all"
    names = sorted(p.name for p in (some / "trials").glob("*")) if (some / "trials").exists() else []
    assert names == [f"trial-{k:04d}.zip" for k in kept]
    for name in names:
        assert (some / "trials" / name).read_bytes() == (everything / "trials" / name).read_bytes(), name
    assert (some / "metrics.csv").read_bytes() == (everything / "metrics.csv").read_bytes()
    assert files_of(some, "checkpoints") == files_of(everything, "checkpoints")
    if every == 0:  # the summary and the figures of metrics still come without any trial kept
        res = runner.invoke(app, ["report", str(some)])
        assert res.exit_code == 0, res.output
        assert (some / "plots" / "error_per_iteration.png").is_file()


def files_of(folder, *subfolders):
    return {str(p.relative_to(folder)): p.read_bytes()
            for sub in subfolders for p in sorted((folder / sub).glob("*")) if p.is_file()}


def test_ctrl_c_on_dilic_simulate_says_what_is_recorded_and_resume_finishes_the_run(tmp_path):
    """A real SIGINT in the middle of trial 3, then `simulate --resume`: the folder ends as an
    uninterrupted run's, byte for byte (metrics.csv, the trials, the agents' checkpoints)."""
    import signal
    import time

    import numpy as np

    from dilic.agents.results.folder import checkpoint_file, trial_file
    from dilic.agents.services.simulate import simulate

    from .conftest import cli_overrides, experiment
    from .procs import Procs, wait_until

    # long fixed trials (40000 samples, about 1.5 s each in the services engine): Ctrl-C half a
    # trial after trial 2 was recorded lands well inside trial 3
    args = ["--iterations", "5", "--set", "T=40.0", "--set", 'trial_length={kind="fixed"}']
    procs = Procs(tmp_path)
    try:
        out = tmp_path / "run"
        p = procs.start("simulate", *args, "--engine", "services", "--no-plots", "--out", str(out), name="sim")
        lines = lambda: len((out / "metrics.csv").read_text().splitlines()) if (out / "metrics.csv").exists() else 0  # noqa: E731
        wait_until(lambda: lines() >= 1 + 2, 120, "trial 1 to be recorded")
        t1 = time.monotonic()
        wait_until(lambda: lines() >= 1 + 4, 60, "trial 2 to be recorded")
        t2 = time.monotonic()
        assert lines() == 1 + 4, "trial 3 was recorded at once: the trials are too short for this test"
        time.sleep((t2 - t1) / 2)  # half a trial into trial 3 (where it landed is asserted below)
        p.send_signal(signal.SIGINT)
        assert procs.wait(p, 30) == 130
        log = procs.log(p)
        assert "interrupted: trials 1-2 of 5 are recorded" in log, log
        assert f"dilic simulate --resume {out}" in log.replace("\n", ""), log
        # where it landed: after trial 2 was recorded and the agents had checkpointed it, before
        # trial 3 ended (an agent checkpoints a trial as it ends, before it is recorded)
        assert lines() == 1 + 4 and not trial_file(out, 3).exists()
        for i in (1, 2):
            with np.load(checkpoint_file(out, i)) as z:
                assert int(z["iteration"]) == 2, i
        res = runner.invoke(app, ["simulate", "--resume", str(out), "--engine", "services", "--no-plots"])
        assert res.exit_code == 0, res.output
        assert "resuming" in res.output and "after trial 2 of 5" in " ".join(res.output.split())
        simulate(experiment=experiment(*cli_overrides(args)), out=tmp_path / "whole", engine="services")
        got, want = files_of(out, ".", "trials", "checkpoints"), files_of(tmp_path / "whole", ".", "trials",
                                                                         "checkpoints")
        for name in ("manifest.jsonl",):  # the journal holds the resume; the rest is the run's
            got.pop(name), want.pop(name)
        assert got.keys() == want.keys() and "trials/trial-0003.zip" in got
        for name in got:
            assert got[name] == want[name], name
        again = runner.invoke(app, ["simulate", "--resume", str(out), "--iterations", "5"])
        assert again.exit_code != 0 and "drop --iterations" in again.output
    finally:
        procs.close()


@pytest.mark.parametrize("command", ["run", "coordinator"])
def test_a_pace_given_twice_is_refused_before_a_results_folder_is_made(command, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    res = runner.invoke(app, [command, "--paced", "--rate", "500", "--iterations", "1"])
    assert res.exit_code == 2 and "give --rate HZ or --paced (the rate 1/dt), not both" in res.output
    assert not (tmp_path / "runs").exists()
