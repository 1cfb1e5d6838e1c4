"""`dilic simulate` and `dilic report`."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from dilic.agents import results as results_mod
from dilic.agents.errors import DilicError
from dilic.agents.services.simulate import ENGINES, simulate as run_simulation
from dilic.agents.services.team import team_refusal

from .common import (
    FAILING_EXIT, ConfigArg, DtOpt, ExactOpt, IterationsOpt, OutOpt, ResumeOpt, SeedOpt, SetOpt, TrialDtypeOpt,
    console,
    fail, finish_run, interrupted, results_folder, load_experiment, resume_writer, show_summary,
    terminate_like_ctrl_c, trial_progress,
)

app = typer.Typer()


@app.command()
def simulate(
    config: ConfigArg = None, iterations: IterationsOpt = None, dt: DtOpt = None, seed: SeedOpt = None,
    out: OutOpt = None, set_: SetOpt = None, exact_law: ExactOpt = False,
    plots: Annotated[bool, typer.Option(help="Draw the figures at the end.")] = True,
    engine: Annotated[str, typer.Option(
        help="team: every agent in one compiled loop (fast, the paper's two-link arm only); services: one agent "
             "service each on an in-memory bus (the code of a distributed run; any arm). Both write the same "
             "bytes. auto: team when it can run every arm.")] = "auto",
    keep_trials: Annotated[int, typer.Option(
        min=0, help="Keep the time series (trials/) of every N-th trial, the first and the last among "
                    "them; 0: none. Metrics are kept for every trial.")] = 1,
    trial_dtype: TrialDtypeOpt = "float32", resume: ResumeOpt = None,
) -> None:
    """Run the experiment with every agent in this process."""
    terminate_like_ctrl_c()
    if engine not in ENGINES:
        fail(f"--engine {engine}: give one of {', '.join(ENGINES)}")
    writer = None
    if resume is not None:
        writer = resume_writer(resume, config=config, iterations=iterations, dt=dt, seed=seed, out=out, set_=set_,
                               exact_law=exact_law)
        exp, out = writer.exp, resume
        if writer.recorded >= exp.iterations:
            console.print(f"{out} already holds all {exp.iterations} iterations: nothing to resume")
            finish_run(out, plots)
            return
        console.print(f"experiment [bold]{exp.name}[/]: resuming {out} after trial {writer.recorded} "
                      f"of {exp.iterations}")
    else:
        exp = load_experiment(config, set_, iterations, dt, seed, exact_law)
        refusal = team_refusal(exp) if engine == "team" else None
        if refusal:
            fail(refusal)  # before a results folder is made
        out = results_folder(out, exp.name, "simulate")
        console.print(f"experiment [bold]{exp.name}[/]: {len(exp.agents)} agents, {exp.iterations} iterations, "
                      f"dt = {exp.dt} s, T = {exp.T} s -> {out}")
    try:
        with trial_progress(exp.iterations, done=writer.recorded if writer else 0) as on_trial:
            run_simulation(experiment=exp, out=None if writer else out, on_trial=on_trial, engine=engine,
                           keep_trials=keep_trials, trial_dtype=trial_dtype, resume=writer)
    except KeyboardInterrupt:
        done = results_mod.read(out).iterations[-1] if (out / "metrics.csv").exists() else 0
        raise interrupted(out, done, exp.iterations, "simulate") from None
    except DilicError as err:  # the bar is gone before the reason is printed
        fail(str(err))
    finish_run(out, plots)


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
        from dilic.agents.results.plots import render

        render(res)
    if show_summary(res):
        raise typer.Exit(FAILING_EXIT)
