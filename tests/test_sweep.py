"""dilic sweep: the grid, points run as processes, failures reported, resume, the summary."""

import csv
import json
import sys

import pytest
from typer.testing import CliRunner

from dilic.agents.studies import sweep
from dilic.agents.errors import ConfigError
from dilic.cli.main import app

SMALL = ["iterations=2", "T=1.0", 'trial_length={kind="fixed"}']


def test_values_split_on_top_level_commas_only():
    assert sweep.split_values("0.001,0.002") == ["0.001", "0.002"]
    assert sweep.split_values("[0.1, 0.2],[0.3, 0.4]") == ["[0.1, 0.2]", "[0.3, 0.4]"]
    assert sweep.split_values('{kind="fixed"},{kind="uniform", low=1.0, high=2.0}') == [
        '{kind="fixed"}', '{kind="uniform", low=1.0, high=2.0}']
    assert sweep.parse_seeds("0-3") == [0, 1, 2, 3] and sweep.parse_seeds("0-1,5") == [0, 1, 5]


def test_the_grid_is_every_combination(tmp_path):
    points = sweep.grid(configs=[], sets=["dt=0.001,0.002", "gains.P=10,20,30"], seeds=[0, 1], extra=SMALL)
    assert len(points) == 12 and len({p.name for p in points}) == 12
    assert points[0].name == "paper-dt=0.001-gains.P=10-seed=0"
    assert points[0].overrides == (*SMALL, "dt=0.001", "gains.P=10", "seed=0")


@pytest.mark.parametrize("sets, seeds, match", [
    (["dt=0.001,abc"], None, "point paper-dt=abc: invalid configuration"),
    (["gains.Q=1,2"], None, "unknown field 'Q'"),
    (["dt0.001"], None, "expected FIELD=V1,V2"),
    (["dt=0.001,"], None, "an empty value"),
    (["dt=0.001", "dt=0.002"], None, "given twice"),
    (["seed=1,2"], [0], "--seeds and --set seed"),
])
def test_a_bad_grid_is_refused_naming_the_field(sets, seeds, match):
    with pytest.raises(ConfigError, match=match):
        sweep.grid(configs=[], sets=sets, seeds=seeds, extra=SMALL)


def test_the_cli_refuses_a_bad_grid_before_anything_starts(tmp_path):
    out = tmp_path / "never"
    res = CliRunner().invoke(app, ["sweep", "--set", "dt=0.001,0", "--out", str(out)])
    assert res.exit_code == 2 and "dt = 0.0: the sample time must be > 0" in res.output
    assert not out.exists()


def test_a_killed_point_is_reported_the_others_go_on_and_resume_runs_only_it(tmp_path, monkeypatch):
    points = sweep.grid(configs=[], sets=["dt=0.001,0.002", "seed=0,1"], extra=SMALL)
    victim = points[1].name
    real = sweep._command

    def command(p, folder, keep):  # this point's process is killed (SIGKILL) as it starts
        if p.name == victim:
            return [sys.executable, "-c", "import os, signal; os.kill(os.getpid(), signal.SIGKILL)"]
        return real(p, folder, keep)

    monkeypatch.setattr(sweep, "_command", command)
    out = tmp_path / "sw"
    outcomes = sweep.run_sweep(points=points, out=out, jobs=2)
    by = {o.name: o for o in outcomes}
    assert by[victim].status == "killed" and "SIGKILL" in by[victim].reason
    assert all(o.status == "done" for n, o in by.items() if n != victim)
    rows = sweep.summarise(out, outcomes)
    assert [r["status"] for r in rows].count("done") == 3
    done_files = {n: (out / n / "metrics.csv").stat().st_mtime_ns for n in by if n != victim}

    monkeypatch.setattr(sweep, "_command", real)
    again = sweep.run_sweep(points=sweep.load_points(out), out=out, jobs=2)
    assert all(o.status == "done" for o in again)
    assert {n: (out / n / "metrics.csv").stat().st_mtime_ns for n in done_files} == done_files  # not run again
    assert (out / victim / "metrics.csv").is_file()


def test_the_cli_sweep_writes_its_summary_and_exits_non_zero_on_a_failing_point(tmp_path):
    out = tmp_path / "sw"
    # dt = 10 ms: every trial of the paper's law ends on a safety stop (the point is "failing")
    res = CliRunner().invoke(app, ["sweep", "--set", "dt=0.002,0.01", *[a for s in SMALL for a in ("--fix", s)],
                                   "--fix", "gains.dt_ref=0", "--fix", "gains.loop_gain=0", "--fix", "gains.normalise=false", "--fix", "gains.revert=false", "--fix", "gains.backoff=1", "--fix", "gains.P_final=30",
                                   "-j", "2", "--out", str(out)])
    assert res.exit_code == 1, res.output
    rows = {r["point"]: r for r in csv.DictReader(open(out / "summary.csv"))}
    assert rows["paper-dt=0.002"]["status"] == "done" and rows["paper-dt=0.002"]["early_ends"] == "0"
    bad = rows["paper-dt=0.01"]
    assert bad["status"] == "failing" and bad["failures"] == "2" and "safety_stop=2" in bad["early_by_kind"]
    assert "2 of 2 trials ended on a safety stop" in bad["reason"]
    assert (out / "comparison.png").stat().st_size > 0
    assert json.loads((out / "paper-dt=0.002" / "sweep-status.json").read_text())["status"] == "done"


def test_once_the_kernels_are_compiled_a_sweep_needs_no_warm_up_before_its_parallel_points():
    from dilic.agents.studies.sweep import cache_is_warm, warm_cache

    warm_cache()  # what a sweep does when the cache is cold
    assert cache_is_warm()  # then every later sweep starts -j points at once


def test_ctrl_c_on_a_sweep_says_how_to_resume_and_ends_its_points(procs, tmp_path):
    import signal

    from .procs import wait_until

    out = tmp_path / "sw"
    p = procs.start("sweep", "--set", "dt=0.001,0.002", "--fix", "iterations=50", "-j", "1", "--out", str(out),
                    name="sweep")
    wait_until(lambda: any(out.glob("paper-dt=*/metrics.csv")), 120, "the first point to record a trial")
    p.send_signal(signal.SIGINT)
    assert procs.wait(p, 30) == 130
    text = " ".join(procs.log(p).split())
    assert f"the points done are kept: run the others with dilic sweep --resume {out}" in text, text
    point = next(out.glob("paper-dt=*/metrics.csv")).parent
    assert not (point / "sweep-status.json").exists() or \
        json.loads((point / "sweep-status.json").read_text())["status"] != "done"
