"""Options and helpers shared by the commands."""

from __future__ import annotations

import datetime as _dt
from pathlib import Path
from typing import Annotated, Optional

import typer
from rich.console import Console
from rich.table import Table

from dilic.agents import config as config_mod
from dilic.agents.config import Experiment
from dilic.agents.errors import DilicError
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
