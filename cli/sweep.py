"""`dilic sweep`: a grid of experiments run in parallel, here or on a Dask cluster, with one summary."""

from __future__ import annotations

import math
import os
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Annotated, Optional

import typer
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn
from rich.table import Table

from dilic.agents.studies import cluster as cluster_mod
from dilic.agents.studies import sweep as sweep_mod
from dilic.agents.errors import DilicError
from dilic.agents.results.storage import atomic_write_text

from .common import console, fail, results_folder

app = typer.Typer()


def _pc(x) -> str:
    return "-" if x == "" or (isinstance(x, float) and math.isnan(x)) else f"{100 * x:.3g} %"


@contextmanager
def _progress(points: int) -> Iterator[Callable[[int, int, list], None]]:
    """A progress bar over the trials of the sweep, with the points finished (and not done) beside it."""
    with Progress(TextColumn("[progress.description]{task.description}"), BarColumn(), MofNCompleteColumn(),
                  TextColumn("{task.fields[note]}"), TimeElapsedColumn(), console=console) as progress:
        task = progress.add_task("trials", total=None, note="")

        def on_progress(done: int, total: int, outcomes: list) -> None:
            bad = sum(1 for o in outcomes if o.status != "done")
            note = f"points {len(outcomes)}/{points}" + (f", [red]{bad} not done[/]" if bad else "")
            progress.update(task, completed=done, total=total, note=note)

        yield on_progress


def _on_cluster(scheduler: str, points: list, out: Path, keep_trials: int, shared: bool,
                wait_workers: float) -> list:
    """The sweep's points run on the Dask cluster of ``scheduler``; a clear line, and a
    non-zero exit, when it cannot be reached, has no worker, or the run is interrupted."""
    try:
        cluster_mod.quiet_dask_logs()
        with cluster_mod.connect(scheduler, wait_workers=wait_workers) as cluster:
            threads = cluster.workers()
            console.print(f"sweep of {len(points)} points on the Dask cluster at {scheduler} ({len(threads)} workers, "
                          f"{sum(threads.values())} points at a time) -> {out}", highlight=False)
            console.print(f"Dask dashboard: {cluster.dashboard}", highlight=False)
            with _progress(len(points)) as on_progress:
                return cluster.run_sweep(points=points, out=out, keep_trials=keep_trials, shared=shared,
                                         on_progress=on_progress)
    except DilicError as err:
        fail(str(err))  # e.g. 'dilic[cluster]': fail prints it as it is
    except KeyboardInterrupt:
        fail(f"interrupted; the points done are kept: run the others with "
             f"dilic sweep --resume {out} --scheduler {scheduler}", 130)
    raise AssertionError("unreachable")


@app.command()
def sweep(
    configs: Annotated[Optional[list[Path]], typer.Argument(
        help="Experiment TOML files, or folders of them; omitted: the paper's experiment.")] = None,
    set_: Annotated[Optional[list[str]], typer.Option(
        "--set", help="A grid axis FIELD=V1,V2,... (repeatable; every combination runs), e.g. --set dt=0.001,0.002.")] = None,
    seeds: Annotated[Optional[str], typer.Option(help="Seeds of the trial lengths, e.g. 0-3 or 0,2,5: an axis of the grid.")] = None,
    fixed: Annotated[Optional[list[str]], typer.Option(
        "--fix", help="FIELD=VALUE applied to every point (repeatable), e.g. --fix iterations=100.")] = None,
    jobs: Annotated[int, typer.Option("--jobs", "-j", min=0, help="Points run at once; 0: the number of cores.")] = 0,
    out: Annotated[Optional[Path], typer.Option("--out", "-o", help="Sweep folder; default runs/<timestamp>-sweep/.")] = None,
    resume: Annotated[Optional[Path], typer.Option(help="Continue the sweep of this folder: run only the points not yet done.")] = None,
    keep_trials: Annotated[int, typer.Option(
        min=0, help="Per point, keep the time series of every N-th trial (0: none; metrics are always kept).")] = 0,
    scheduler: Annotated[Optional[str], typer.Option(
        help="Run the points on the Dask cluster of this scheduler, e.g. tcp://10.0.0.5:8786 (docs/cluster.md).")] = None,
    shared: Annotated[bool, typer.Option(
        "--shared", help="With --scheduler: --out is at the same path on every worker (a shared filesystem); "
                         "the workers write the points there instead of streaming them back.")] = False,
    wait_workers: Annotated[float, typer.Option(
        min=0, help="With --scheduler: seconds to wait for a worker (before the sweep, and whenever none is left).")]
        = cluster_mod.WAIT_WORKERS,
) -> None:
    """Run a grid of experiments, each in a process of its own (here, or on a Dask cluster), and compare them."""
    if scheduler is None and shared:
        fail("--shared applies to a sweep on a cluster; give --scheduler tcp://HOST:PORT too, or drop --shared")
    if scheduler is not None and jobs:
        fail("-j applies to a local sweep; on a cluster each worker runs as many points at once as it has "
             "threads (dask worker --nthreads N): drop -j")
    try:
        if resume is not None:
            if configs or set_ or seeds or fixed:
                fail(f"--resume takes the grid from {resume / 'sweep.json'}; drop the other arguments")
            points = sweep_mod.load_points(resume)
            out = resume
        else:
            files: list[Path] = []
            for c in configs or []:
                if c.is_dir():
                    found = sorted(c.glob("*.toml"))
                    if not found:
                        fail(f"{c}: a folder with no .toml file in it")
                    files += found
                elif c.is_file():
                    files.append(c)
                else:
                    fail(f"{c}: no such configuration file or folder")
            points = sweep_mod.grid(configs=files, sets=list(set_ or []),
                                    seeds=sweep_mod.parse_seeds(seeds) if seeds else None, extra=list(fixed or []))
            out = results_folder(out, "sweep")
            if (out / "sweep.json").exists():
                fail(f"{out} already holds a sweep; choose another --out, or continue it with --resume {out}")
    except DilicError as err:
        fail(str(err))
    if scheduler is not None:
        outcomes = _on_cluster(scheduler, points, out, keep_trials, shared, wait_workers)
    else:
        jobs = jobs or os.cpu_count() or 1
        console.print(f"sweep of {len(points)} points, {jobs} at a time -> {out}")
        try:
            with _progress(len(points)) as on_progress:
                outcomes = sweep_mod.run_sweep(points=points, out=out, jobs=jobs, keep_trials=keep_trials,
                                               on_progress=on_progress)
        except KeyboardInterrupt:
            fail(f"interrupted; the points done are kept: run the others with dilic sweep --resume {out}", 130)
    rows = sweep_mod.summarise(out, outcomes)
    atomic_write_text(out / "summary.csv", sweep_mod.summary_csv(rows))
    sweep_mod.comparison_plot(out, outcomes, out / "comparison.png")
    table = Table(title=f"sweep {out}: worst agent's ratio to iteration 1")
    for col in ("point", "status", "early ends", "rms k=10", "max k=50", "rms k=100", "rms last"):
        table.add_column(col, justify="left" if col in ("point", "status", "early ends") else "right",
                         overflow="fold")  # a point's name is its folder: show it whole
    for r in rows:
        status = r["status"] if r["status"] == "done" else f"[red]{r['status']}[/]"
        early = f"{r['early_ends']} ({r['early_by_kind']})" if r["early_ends"] else ("0" if r["early_ends"] == 0 else "-")
        table.add_row(r["point"], status, early, _pc(r["rms10_worst"]), _pc(r["max50_worst"]),
                      _pc(r["rms100_worst"]), _pc(r["rms_last_worst"]))
    console.print(table)
    for r in rows:
        if r["status"] != "done":
            console.print(f"[red]{r['point']}: {r['status']}[/]: {r['reason']}", highlight=False)
    console.print(f"summary in {out / 'summary.csv'}, figure {out / 'comparison.png'}")
    if any(r["status"] != "done" for r in rows):
        raise typer.Exit(1)
