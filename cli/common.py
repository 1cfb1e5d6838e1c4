"""Options and helpers shared by the commands."""

from __future__ import annotations

import datetime as _dt
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Annotated, Optional

import typer
from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn
from rich.table import Table

from dilic.agents import config as config_mod
from dilic.agents.config import Experiment
from dilic.agents.errors import DilicError
from dilic.agents import results as results_mod
from dilic.agents.results import AgentSummary

console = Console()
err_console = Console(stderr=True, soft_wrap=True)

ConfigArg = Annotated[Optional[Path], typer.Argument(help="Experiment TOML file; omitted: the paper's experiment.")]
SetOpt = Annotated[Optional[list[str]], typer.Option("--set", help="Override a field, e.g. --set gains.P=20 (repeatable).")]
IterationsOpt = Annotated[Optional[int], typer.Option("--iterations", "-k", help="Number of trials.")]
DtOpt = Annotated[Optional[float], typer.Option("--dt", help="Sample time [s].")]
SeedOpt = Annotated[Optional[int], typer.Option("--seed", help="Seed of the trial-length draws.")]
ExactOpt = Annotated[bool, typer.Option("--exact-law", help="The paper's law exactly: no Q-filter, constant P.")]
OutOpt = Annotated[Optional[Path], typer.Option("--out", "-o", help="Results folder; default runs/<timestamp>-<name>/.")]


def fail(message: str, code: int = 2) -> None:
    err_console.print(f"[bold red]error:[/] {message}", highlight=False)
    raise typer.Exit(code)


def load_experiment(config: Path | None, sets: list[str] | None, iterations: int | None,
                    dt: float | None, seed: int | None, exact: bool = False) -> Experiment:
    """The experiment with every override applied; a bad one exits with the reason."""
    overrides = list(sets or [])
    # the common options are overrides like any other, applied last
    for field, value in (("iterations", iterations), ("dt", dt), ("seed", seed)):
        if value is not None:
            overrides.append(f"{field}={value!r}")
    try:
        return config_mod.load(config, overrides, exact=exact)
    except DilicError as err:
        fail(str(err))
        raise  # unreachable


def default_out(name: str) -> Path:
    stamp = _dt.datetime.now().strftime("%Y%m%d-%H%M%S")
    base = Path("runs") / f"{stamp}-{name}"
    out, n = base, 1
    while out.exists():
        n += 1
        out = base.with_name(f"{base.name}-{n}")
    return out


def summary_table(summaries: list[AgentSummary], first: int, last: int) -> Table:
    table = Table(title="Impedance error gamma_rms per agent")
    table.add_column("agent", justify="right")
    table.add_column(f"rms k={first}", justify="right")
    table.add_column(f"rms k={last}", justify="right")
    table.add_column("last / first", justify="right")
    table.add_column("< 5 % from k", justify="right")
    for s in summaries:
        table.add_row(str(s.agent), f"{s.first_rms:.4g}", f"{s.last_rms:.4g}", f"{100 * s.ratio:.3g} %",
                      str(s.below_5pc) if s.below_5pc is not None else "never")
    return table


@contextmanager
def trial_progress(total: int, waiting: str = "", done: int = 0) -> Iterator:
    """A progress bar over iterations showing the current error; yields the
    ``on_trial(result, rows)`` callback that advances it."""
    with Progress(TextColumn("[progress.description]{task.description}"), BarColumn(), MofNCompleteColumn(),
                  TextColumn("{task.fields[error]}"), TimeElapsedColumn(), console=console) as progress:
        task = progress.add_task("iterations", total=total, completed=done, error=waiting)

        def on_trial(result, rows) -> None:
            err = "  ".join(f"{r['agent']}: {r['gamma_rms']:.3g}" for r in rows)
            progress.update(task, advance=1, error=f"rms gamma {err}")

        yield on_trial


def show_summary(res: results_mod.Results) -> None:
    its = res.iterations
    console.print(summary_table(results_mod.summarise(res.rows), its[0], its[-1]))


def finish_run(out: Path, plots: bool = True) -> None:
    """After a run: the figures, the summary table, where the results are."""
    res = results_mod.read(out)
    if plots:
        from dilic.agents.plots import render  # matplotlib loads only when drawing

        render(res)
    show_summary(res)
    console.print(f"results in {out}")
