"""`dilic config ...`: see and check experiment configurations."""

from __future__ import annotations


import typer

from .common import ConfigArg, DtOpt, ExactOpt, IterationsOpt, SeedOpt, SetOpt, load_experiment

app = typer.Typer(help="See and check experiment configurations.", no_args_is_help=True)


@app.command()
def show(
    config: ConfigArg = None, iterations: IterationsOpt = None, dt: DtOpt = None, seed: SeedOpt = None,
    set_: SetOpt = None, exact_law: ExactOpt = False,
) -> None:
    """Print the resolved experiment (default: the paper's) as TOML."""
    exp = load_experiment(config, set_, iterations, dt, seed, exact_law)
    typer.echo(exp.to_toml(), nl=False)


@app.command()
def check(
    config: ConfigArg = None, iterations: IterationsOpt = None, dt: DtOpt = None, seed: SeedOpt = None,
    set_: SetOpt = None, exact_law: ExactOpt = False,
) -> None:
    """Validate an experiment without running it."""
    exp = load_experiment(config, set_, iterations, dt, seed, exact_law)
    typer.echo(f"ok: {exp.name}, {len(exp.agents)} agents, {exp.iterations} iterations, {exp.samples} samples per trial")
