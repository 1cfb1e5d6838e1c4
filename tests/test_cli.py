"""The dilic command through typer's CliRunner."""

import tomllib

from typer.testing import CliRunner

from dilic.agents import config
from dilic.cli.main import app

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
    for f in ("config.toml", "metrics.csv", "trials/trial-0002.npz", "checkpoints/agent-1.npz",
              "plots/error_per_iteration.png", "plots/error_per_iteration.pdf", "plots/gamma_agent2.png",
              "plots/torque_agent1.pdf", "plots/trial_lengths.png"):
        assert (out / f).is_file(), f
    assert len((out / "metrics.csv").read_text().splitlines()) == 1 + 2 * 2
    (out / "plots" / "gamma_agent1.png").unlink()
    res = runner.invoke(app, ["report", str(out)])
    assert res.exit_code == 0, res.output
    assert (out / "plots" / "gamma_agent1.png").is_file()
    assert "rms k=1" in res.output and "rms k=2" in res.output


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
