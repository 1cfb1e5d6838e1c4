"""`dilic export`."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from dilic.agents import results as results_mod

from .common import console, fail

app = typer.Typer()


@app.command()
def export(
    folder: Annotated[Path, typer.Argument(help="A results folder written by dilic simulate or dilic run.")],
    mat: Annotated[Path, typer.Option("--mat", help="The MATLAB file to write (.mat, compressed).")],
) -> None:
    """Write a results folder as one MATLAB .mat file, every number a double: per trial its
    time t, the profiles' time t_profile, the reference q0 and Lambda, and per agent q, q',
    tau_l, tau, gamma, delta and the profiles; with dt, T, the agents, leaders, edges,
    offsets and joint names, the resolved configuration, the metrics and the units."""
    from dilic.agents.results.export import write_mat

    try:
        res = results_mod.read(folder)
    except (FileNotFoundError, ValueError) as err:
        fail(str(err))
    if mat.suffix != ".mat":
        fail(f"--mat {mat}: give a file name ending in .mat")
    try:
        with console.status(f"writing {mat} ..."):
            n = write_mat(res, mat)
    except OSError as err:
        fail(f"--mat {mat}: cannot write it ({err.strerror})")
    except KeyboardInterrupt:
        mat.unlink(missing_ok=True)  # a half-written file is not an export
        fail(f"interrupted: {mat} not written", 130)
    console.print(f"{mat}: {len(res.rows)} metrics rows, the time series of {n} trials, the experiment and units")
