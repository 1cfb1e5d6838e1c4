"""Integration: `dilic sweep --scheduler` on a Dask scheduler and two workers started
here on 127.0.0.1 writes the sweep of a local `-j 2` run, byte for byte, even when a
worker is killed in the middle of a point; an unreachable scheduler, or one with no
worker, is one clear line."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from .procs import free_port, wait_until

pytestmark = pytest.mark.integration
psutil = pytest.importorskip("psutil", reason="the cluster extra: pip install -e '.[cluster]'")
pytest.importorskip("distributed", reason="the cluster extra: pip install -e '.[cluster]'")

# 4 short points (3 trials of 1-2 s)
GRID = ["--set", "dt=0.002,0.004", "--seeds", "0-1", "--fix", "iterations=3", "--fix", "T=2.0",
        "--fix", 'trial_length={kind="uniform", low=1.0, high=2.0}']
POINTS = ["paper-dt=0.002-seed=0", "paper-dt=0.002-seed=1", "paper-dt=0.004-seed=0", "paper-dt=0.004-seed=1"]


def dask(procs, name: str, *args: str, env: dict | None = None) -> subprocess.Popen:
    """``dask ARGS`` in a session of its own, ended (with its children) by the procs fixture;
    its scratch files in the test's folder."""
    log = procs.logdir / f"{name}.log"
    scratch = {"DASK_TEMPORARY_DIRECTORY": str(procs.logdir / "dask-scratch")}
    with open(log, "w") as f:
        p = subprocess.Popen([sys.executable, "-m", "dask", *args], stdout=f, stderr=subprocess.STDOUT,
                             stdin=subprocess.DEVNULL, start_new_session=True,
                             env={**os.environ, **scratch, **(env or {})})
    procs.procs.append((p, log))
    return p


def scheduler(procs, tmp_path: Path, env: dict | None = None) -> str:
    """A scheduler on a port of the OS's choice; its address, from its scheduler file."""
    file = tmp_path / "scheduler.json"
    p = dask(procs, "scheduler", "scheduler", "--host", "127.0.0.1", "--port", "0",
             "--dashboard-address", "127.0.0.1:0", "--scheduler-file", str(file), env=env)
    def address() -> str | None:
        try:
            return json.loads(file.read_text())["address"]
        except (FileNotFoundError, ValueError, KeyError):  # not yet (or not yet wholly) written
            return None

    wait_until(lambda: address() is not None or p.poll() is not None, 60, "the scheduler's file")
    assert p.poll() is None, procs.log(p)
    return address()


def cluster(procs, tmp_path: Path, workers: int = 2, env: dict | None = None) -> tuple[str, list[subprocess.Popen]]:
    """A scheduler and ``workers`` workers of one thread each, without a nanny (a killed
    worker stays dead, as a lost machine would), all registered."""
    address = scheduler(procs, tmp_path, env)
    ws = [dask(procs, f"worker{i}", "worker", address, "--nworkers", "1", "--nthreads", "1", "--no-nanny",
               "--host", "127.0.0.1", "--dashboard-address", "127.0.0.1:0", "--death-timeout", "30",
               "--local-directory", str(tmp_path / f"worker{i}"), "--name", f"worker{i}")
          for i in range(workers)]
    for w in ws:
        wait_until(lambda: "Registered to:" in procs.log(w) or w.poll() is not None, 60, "a worker to register")
        assert w.poll() is None, procs.log(w)
    return address, ws


@pytest.fixture(scope="module")
def local(tmp_path_factory) -> Path:
    """The grid's sweep, run here with -j 2: what the cluster must write."""
    from typer.testing import CliRunner

    from dilic.cli.main import app

    out = tmp_path_factory.mktemp("local") / "sweep"
    res = CliRunner().invoke(app, ["sweep", *GRID, "-j", "2", "--out", str(out)])
    assert res.exit_code == 0, res.output
    return out


def files(folder: Path) -> dict[str, bytes]:
    """Every file of a sweep folder but the points' sweep-status.json (it holds the seconds each took)."""
    return {str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*"))
            if p.is_file() and p.name != "sweep-status.json"}


def assert_same_sweep(out: Path, local: Path) -> None:
    assert (out / "summary.csv").read_bytes() == (local / "summary.csv").read_bytes()
    for name in POINTS:
        assert (out / name / "metrics.csv").read_bytes() == (local / name / "metrics.csv").read_bytes(), name
        assert json.loads((out / name / "sweep-status.json").read_text())["status"] == "done"
    assert files(out) == files(local)  # every point's files, the figure, and nothing else (no half point)


def test_a_sweep_on_two_workers_writes_the_local_sweep(procs, tmp_path, local):
    address, _ = cluster(procs, tmp_path)
    out = tmp_path / "cluster"
    p = procs.start("sweep", *GRID, "--scheduler", address, "--out", str(out), name="sweep")
    assert procs.wait(p, 240) == 0, procs.log(p)
    log = procs.log(p)
    assert f"sweep of 4 points on the Dask cluster at {address} (2 workers, 2 points at a time)" in log, log
    assert "Dask dashboard: http://127.0.0.1:" in log, log
    assert_same_sweep(out, local)


def _running_point(workers: list[subprocess.Popen]) -> tuple[subprocess.Popen, psutil.Process] | None:
    """A worker and the `dilic simulate` of a point it runs, once that point has recorded a trial."""
    for w in workers:
        try:
            kids = psutil.Process(w.pid).children(recursive=True)
        except psutil.NoSuchProcess:
            continue
        for k in kids:
            try:
                cmd = k.cmdline()
            except psutil.Error:
                continue
            if "simulate" in cmd and "--out" in cmd:
                manifest = Path(cmd[cmd.index("--out") + 1]) / "manifest.jsonl"
                if manifest.exists() and b'"record":"trial"' in manifest.read_bytes():
                    return w, k
    return None


def test_a_worker_killed_in_the_middle_of_a_point_loses_nothing_and_records_nothing_twice(procs, tmp_path, local):
    address, workers = cluster(procs, tmp_path)
    out = tmp_path / "cluster"
    p = procs.start("sweep", *GRID, "--scheduler", address, "--out", str(out), name="sweep")
    deadline = time.monotonic() + 120
    while (found := _running_point(workers)) is None:
        assert time.monotonic() < deadline and p.poll() is None, f"no point seen running on a worker:\n{procs.log(p)}"
        time.sleep(0.05)
    worker, point = found
    folder = Path(point.cmdline()[point.cmdline().index("--out") + 1])
    os.kill(worker.pid, signal.SIGKILL)  # the worker process only: its point must not run on unwatched
    wait_until(lambda: not point.is_running() or point.status() == psutil.STATUS_ZOMBIE, 15,
               "the killed worker's point to end")
    assert not folder.parent.exists()  # ended, not run to its end, and its scratch folder removed
    assert procs.wait(p, 240) == 0, procs.log(p)
    assert_same_sweep(out, local)  # the point cut short ran again, on the other worker, once


def test_an_unreachable_scheduler_is_one_clear_line(procs, tmp_path):
    out = tmp_path / "sw"
    address = f"tcp://127.0.0.1:{free_port()}"  # nobody listens there
    p = procs.start("sweep", *GRID, "--scheduler", address, "--out", str(out), name="sweep")
    assert procs.wait(p, 30) == 2
    log = procs.log(p)
    assert f"error: cannot reach a Dask scheduler at {address} (" in log, log
    assert "Traceback" not in log, log
    assert not (out / "sweep.json").exists()  # nothing started: the same command runs once the scheduler is up


def test_a_scheduler_without_workers_is_one_clear_line(procs, tmp_path):
    address = scheduler(procs, tmp_path)
    p = procs.start("sweep", *GRID, "--scheduler", address, "--wait-workers", "1", "--out", str(tmp_path / "sw"),
                    name="sweep")
    assert procs.wait(p, 30) == 2
    log = procs.log(p)
    assert f"error: the Dask scheduler at {address} has no worker after 1 s; start one with `dask worker {address}`" in log, log
    assert "Traceback" not in log, log


# two points: one runs, one fails as it starts (its plant adapter cannot be imported)
FAILING = ["--set", 'arm={plant="model"},{plant="adapter", adapter="no_such_module:make"}',
           "--fix", "iterations=2", "--fix", "T=1.0", "--fix", 'trial_length={kind="fixed"}']
RUNS, FAILS = "paper-arm=_plant=_model", "paper-arm=_plant=_adapter_adapter=_no_such_module_make"


def test_a_failed_point_is_reported_as_locally_the_others_go_on_and_resume_runs_only_it(procs, tmp_path):
    import csv

    here = tmp_path / "local"
    p = procs.start("sweep", *FAILING, "-j", "2", "--out", str(here), name="local")
    assert procs.wait(p, 120) == 1, procs.log(p)
    address, _ = cluster(procs, tmp_path, workers=1)
    out = tmp_path / "cluster"
    p = procs.start("sweep", *FAILING, "--scheduler", address, "--out", str(out), name="sweep")
    assert procs.wait(p, 120) == 1, procs.log(p)
    rows = {r["point"]: r for r in csv.DictReader(open(out / "summary.csv"))}
    expected = {r["point"]: r for r in csv.DictReader(open(here / "summary.csv"))}
    assert rows[RUNS] == expected[RUNS] and rows[RUNS]["status"] == "done"
    bad = rows[FAILS]
    assert bad["status"] == "failed"
    # the reason of the local sweep (the point's own error, its exit status and its log, here in --out), and where
    local_reason = expected[FAILS]["reason"].replace(str(here), str(out))
    assert local_reason.startswith("error: arm.adapter = 'no_such_module:make': cannot import it")
    assert bad["reason"].startswith(local_reason + "; on worker tcp://127.0.0.1:"), bad["reason"]
    assert "cannot import it" in (out / f".{FAILS}.log").read_text()
    assert files(out / RUNS) == files(here / RUNS)
    assert not (out / FAILS / "sweep-status.json").exists()

    ran = (out / RUNS / "metrics.csv").stat().st_mtime_ns
    failed = (out / f".{FAILS}.log").stat().st_mtime_ns
    p = procs.start("sweep", "--resume", str(out), "--scheduler", address, name="resume")
    assert procs.wait(p, 120) == 1, procs.log(p)
    assert (out / RUNS / "metrics.csv").stat().st_mtime_ns == ran  # done: not run again
    assert (out / f".{FAILS}.log").stat().st_mtime_ns != failed  # not done: run again
    assert not list(out.glob(".incoming-*"))
