"""`dilic simulate` and `dilic report`."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

from dilic.agents import results as results_mod
from dilic.agents.errors import DilicError
from dilic.agents.simulate import simulate as run_simulation

from .common import (
    ConfigArg, DtOpt, ExactOpt, IterationsOpt, OutOpt, SeedOpt, SetOpt, console, default_out, fail,
    load_experiment, summary_table,
)

app = typer.Typer()


def show_summary(res: results_mod.Results) -> None:
    its = res.iterations
    console.print(summary_table(results_mod.summarise(res.rows), its[0], its[-1]))


@app.command()
def simulate(
    config: ConfigArg = None, iterations: IterationsOpt = None, dt: DtOpt = None, seed: SeedOpt = None,
    out: OutOpt = None, set_: SetOpt = None, exact_law: ExactOpt = False,
    plots: Annotated[bool, typer.Option(help="Draw the figures at the end.")] = True,
) -> None:
    """Run the experiment with every agent in this process (in-memory bus)."""
    exp = load_experiment(config, set_, iterations, dt, seed, exact_law)
    out = out or default_out(exp.name)
    console.print(f"experiment [bold]{exp.name}[/]: {len(exp.agents)} agents, {exp.iterations} iterations, "
                  f"dt = {exp.dt} s, T = {exp.T} s -> {out}")
    with Progress(TextColumn("[progress.description]{task.description}"), BarColumn(), MofNCompleteColumn(),
                  TextColumn("{task.fields[error]}"), TimeElapsedColumn(), console=console) as progress:
        task = progress.add_task("iterations", total=exp.iterations, error="")

        def on_trial(result, rows) -> None:
            err = "  ".join(f"{r['agent']}: {r['gamma_rms']:.3g}" for r in rows)
            progress.update(task, advance=1, error=f"rms gamma {err}")

        try:
            run_simulation(experiment=exp, out=out, on_trial=on_trial)
        except DilicError as err:
            progress.stop()
            fail(str(err))
    res = results_mod.read(out)
    if plots:
        from dilic.agents.plots import render  # matplotlib loads only when drawing

        render(res)
    show_summary(res)
    console.print(f"results in {out}")


@app.command()
def report(
    folder: Annotated[Path, typer.Argument(help="A results folder written by dilic simulate or dilic run.")],
    plots: Annotated[bool, typer.Option(help="Redraw the figures.")] = True,
) -> None:
    """Redraw the figures of a results folder and print its summary."""
    try:
        res = results_mod.read(folder)
    except (FileNotFoundError, ValueError) as err:
        fail(str(err))
    if not res.rows:
        fail(f"{folder}: metrics.csv holds no iteration yet")
    if plots:
        from dilic.agents.plots import render

        render(res)
    show_summary(res)
