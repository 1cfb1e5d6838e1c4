"""Options and helpers shared by the commands."""

from __future__ import annotations

import datetime as _dt
import math
import os
import signal
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Annotated, Optional

import typer
from rich.console import Console
from rich.markup import escape
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn
from rich.table import Table

from dilic.agents import config as config_mod
from dilic.agents.core import ends
from dilic.agents.config import Experiment
from dilic.agents.errors import DilicError
from dilic.agents import results as results_mod
from dilic.agents.results import AgentSummary

console = Console()
err_console = Console(stderr=True, soft_wrap=True)

ConfigArg = Annotated[Optional[Path], typer.Argument(help="Experiment TOML file; omitted: the paper's experiment.")]
SetOpt = Annotated[Optional[list[str]], typer.Option("--set", help="Override a field, e.g. --set gains.P=20 or --set agents.2.offset=[0.1,0.2] (an agent by its id; repeatable).")]
IterationsOpt = Annotated[Optional[int], typer.Option("--iterations", "-k", help="Number of trials; default: the configuration's (50 for the paper).")]
DtOpt = Annotated[Optional[float], typer.Option("--dt", help="Sample time \\[s]; default: the configuration's (0.001 for the paper).")]
SeedOpt = Annotated[Optional[int], typer.Option("--seed", help="Seed of the trial-length draws; default: the configuration's (0 for the paper).")]
ExactOpt = Annotated[bool, typer.Option("--exact-law", help="The paper's law exactly: no Q-filter, constant P.")]
OutOpt = Annotated[Optional[Path], typer.Option("--out", "-o", help="Results folder; default runs/<timestamp>-<name>/.")]


def _trial_dtype(value: str) -> str:
    from dilic.agents.results.storage import TRIAL_DTYPES

    if value not in TRIAL_DTYPES:
        raise typer.BadParameter(f"{value!r}: give float32 (the default) or float64")
    return value


TrialDtypeOpt = Annotated[str, typer.Option(
    "--trial-dtype", callback=_trial_dtype, help="float32: the trials' time series (trials/) to 6e-8 of each number, 0.5 MB a trial of "
                          "the paper's; float64: every number exactly as computed, about 5x the size. Metrics "
                          "are exact either way. A --resume goes on as the run started.")]


def fail(message: str, code: int = 2) -> None:
    """Print ``message`` as the error it is (plain text: a fix such as dilic[ros2] keeps its
    brackets) and exit with ``code``."""
    err_console.print("[bold red]error:[/] " + escape(message), highlight=False)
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
        exp = config_mod.load(config, overrides, exact=exact)
        if exp.gains.theta0 == "model":  # a prior the theta bound would clip: refused before anything starts
            from dilic.agents.services.coordinator import check_slices

            check_slices(exp)
        return exp
    except DilicError as err:
        fail(str(err))
        raise  # unreachable


def results_folder(out: Path | None, name: str, command: str | None = None) -> Path:
    """``out``, or a new default folder for ``name``, created now: a folder that
    cannot be created, or (``command``: the one that writes a run there) that already
    holds a run, is refused before anything starts."""
    out = out or default_out(name)
    if command and any((out / f).exists() for f in ("metrics.csv", "manifest.jsonl")):
        fail(f"--out {out} already holds a run; choose another --out, or continue that run with "
             f"`dilic {command} --resume {out}`")
    try:
        out.mkdir(parents=True, exist_ok=True)
    except FileExistsError:
        fail(f"--out {out}: a file of that name exists; give a folder")
    except OSError as err:
        fail(f"--out {out}: cannot create this folder ({err.strerror}); choose another")
    if not os.access(out, os.W_OK):
        fail(f"--out {out}: this folder is not writable; choose another")
    return out


def writable_file(flag: str, path: Path | None) -> None:
    """A file an option will write (``--record FILE``), refused before anything
    starts when it cannot be: its folder missing or not writable, or a folder there."""
    if path is None:
        return
    folder = path.parent  # Path("x").parent is Path(".")
    if path.is_dir():
        fail(f"{flag} {path}: a folder; give a file name, e.g. {path / 'run.mcap'}")
    if not folder.is_dir():
        fail(f"{flag} {path}: no folder {folder}; create it first, or choose another path")
    existed = path.exists()
    try:  # the one test that holds everywhere (root, /proc, read-only mounts): open it
        with open(path, "ab"):
            pass
    except OSError as err:
        fail(f"{flag} {path}: cannot write this file ({err.strerror}); choose another path")
    if not existed:
        path.unlink(missing_ok=True)


def default_out(name: str) -> Path:
    stamp = _dt.datetime.now().strftime("%Y%m%d-%H%M%S")
    base = Path("runs") / f"{stamp}-{name}"
    out, n = base, 1
    while out.exists():
        n += 1
        out = base.with_name(f"{base.name}-{n}")
    return out


FAILING_EXIT = 3  # a run whose trials mostly ended on safety stops or divergence, or that missed its periods


def summary_table(summaries: list[AgentSummary], complete: int, total: int) -> Table:
    table = Table(title=f"Impedance error gamma_rms per agent, over the {complete} complete trials of {total}")
    table.add_column("agent", justify="right")
    table.add_column("first complete", justify="right")
    table.add_column("last complete", justify="right")
    table.add_column("last / first", justify="right")
    table.add_column("< 5 % from k", justify="right")
    for s in summaries:
        if s.first is None:
            table.add_row(str(s.agent), "-", "-", "-", "no complete trial")
            continue
        table.add_row(str(s.agent), f"{s.first_rms:.4g} (k={s.first})", f"{s.last_rms:.4g} (k={s.last})",
                      f"{100 * s.ratio:.3g} %", str(s.below_5pc) if s.below_5pc is not None else "never")
    return table


def show_early_ends(early: results_mod.EarlyEnds) -> None:
    """What went wrong, before anything else; a failing run is named as such."""
    if not early.statuses:
        console.print(f"every one of the {early.trials} trials ran its full drawn length")
        return
    kinds = ", ".join(f"{k} {n}" for k, n in early.by_kind.items())
    style = "bold red" if early.failing or early.erring else "yellow"
    console.print(f"[{style}]early ends: {len(early.statuses)} of {early.trials} trials[/] ({kinds})", highlight=False)
    if early.failing:
        k, text = early.first_failure()
        err_console.print(
            f"[bold red]warning:[/] {early.failures} of {early.trials} trials ({100 * early.failures / early.trials:.0f} %) "
            f"ended on a safety stop or a divergence, the first at k = {k}: {text}. The law is not learning on this "
            "team and sample time: see docs/learning.md (a smaller dt, or the gains).", highlight=False)
    if early.erring:
        k, text = early.first_error()
        err_console.print(
            f"[bold red]warning:[/] {early.errors} of {early.trials} trials ({100 * early.errors / early.trials:.0f} %) "
            f"ended as errors of an agent's code or robot, the first at k = {k}: {text}", highlight=False)


def timing_table(timing: list[results_mod.AgentTiming]) -> Table:
    table = Table(title=f"Periods of the paced trials ({timing[0].trials} per agent)" if timing else "Periods")
    for name in ("agent", "periods", "missed", "lateness p50", "p99 (worst trial)", "max", "clock offset"):
        table.add_column(name, justify="right")
    for t in timing:
        bad = t.missed_share > results_mod.MISSED_FAILING
        missed = f"{t.missed} ({100 * t.missed_share:.3g} %)"
        table.add_row(str(t.agent), str(t.periods), f"[red]{missed}[/]" if bad else missed, f"{t.late_p50:.0f} us",
                      f"{t.late_p99:.0f} us", f"{t.late_max:.0f} us",
                      "-" if math.isnan(t.clock_offset) else f"{t.clock_offset:+.0f} us")
    return table


def show_summary(res: results_mod.Results) -> bool:
    """What ended early, the periods of a paced run, the learning; returns whether the
    run failed: too many trials ended on safety stops or divergence, or as errors (an
    agent's code or robot failing), or a paced run missed too many periods."""
    early = results_mod.early_ends(res.rows)
    show_early_ends(early)
    timing = results_mod.timing(res.rows)
    late = [t for t in timing if t.missed_share > results_mod.MISSED_FAILING]
    if late:
        err_console.print(
            f"[bold red]warning:[/] agents {[t.agent for t in late]} missed more than "
            f"{100 * results_mod.MISSED_FAILING:g} % of their periods: this team did not keep its rate here "
            "(docs/benchmarks.md: real time)", highlight=False)
    if timing:
        console.print(timing_table(timing))
    console.print(summary_table(results_mod.summarise(res.rows), early.trials - len(early.statuses), early.trials))
    return early.failing or early.erring or bool(late)


def finish_run(out: Path, plots: bool = True) -> None:
    """After a run: what ended early, the figures, the summary table, where the results
    are; exits with FAILING_EXIT if too many trials ended on safety stops or divergence,
    or a paced run missed too many periods."""
    res = results_mod.read(out)
    if plots:
        from dilic.agents.results.plots import render  # matplotlib loads only when drawing

        try:
            with console.status(f"drawing the figures in {out / 'plots'} ..."):
                render(res)
        except KeyboardInterrupt:
            err_console.print(f"interrupted while drawing the figures: the run is complete in {out}; draw them "
                              f"with `dilic report {out}`", highlight=False)
            raise typer.Exit(130) from None
    failed = show_summary(res)
    console.print(f"results in {out}")
    if failed:
        raise typer.Exit(FAILING_EXIT)


@contextmanager
def trial_progress(total: int, waiting: str = "", done: int = 0) -> Iterator:
    """A progress bar over iterations showing the current error; yields the
    ``on_trial(result, rows)`` callback that advances it."""
    with Progress(TextColumn("[progress.description]{task.description}"), BarColumn(), MofNCompleteColumn(),
                  TextColumn("{task.fields[error]}"), TimeElapsedColumn(), console=console) as progress:
        task = progress.add_task("iterations", total=total, completed=done, error=waiting)

        early: dict[str, int] = {}

        def on_trial(result, rows) -> None:
            err = "  ".join(f"{r['agent']}: {r['gamma_rms']:.3g}" for r in rows)
            if result.status.kind != ends.COMPLETE:
                early[result.status.kind] = early.get(result.status.kind, 0) + 1
            bad = ("  [red]early ends: " + ", ".join(f"{k} {n}" for k, n in early.items()) + "[/]") if early else ""
            progress.update(task, advance=1, error=f"rms gamma {err}{bad}")
            if not console.is_terminal:  # a log file or a pipe sees no bar: one line per trial instead
                console.print(f"trial {result.iteration}/{total}: {result.status.text}, {result.executed} samples, "
                              f"rms gamma {err}", highlight=False, markup=False)

        yield on_trial


ResumeOpt = Annotated[Optional[Path], typer.Option(
    "--resume", help="Continue the run of this results folder after its last recorded trial "
    "(the experiment and run id come from the folder).")]


def resume_writer(folder: Path, **given):
    """The writer of an interrupted run's folder; refuses options that would change its experiment."""
    names = {"config": "CONFIG", "iterations": "--iterations", "dt": "--dt", "seed": "--seed", "out": "--out",
             "set_": "--set", "exact_law": "--exact-law"}
    extra = [names[k] for k, v in given.items() if v not in (None, False, [])]
    if extra:
        fail(f"--resume takes the experiment from {folder / 'config.toml'}; drop {', '.join(extra)}")
    try:
        return results_mod.ResultsWriter.resume(folder)
    except DilicError as err:
        fail(str(err))


def terminate_like_ctrl_c() -> None:
    """SIGTERM (`kill PID`, systemd stopping a unit) ends this command as Ctrl-C does:
    the trial in progress is not recorded, and the agent processes it started end.
    SIGINT too, explicitly: a shell without job control starts a background command
    (`dilic run ... &` in a script) with SIGINT ignored, and Python then leaves it so."""
    def interrupt(signum, frame):
        raise KeyboardInterrupt

    signal.signal(signal.SIGTERM, interrupt)
    signal.signal(signal.SIGINT, signal.default_int_handler)


def interrupted(out: Path, done: int, total: int, command: str, how: str = "") -> typer.Exit:
    """Say what an interrupted run recorded and the command that resumes it; the exit to raise."""
    held = f"trials 1-{done} of {total} are recorded" if done else "no trial was recorded"
    err_console.print(f"interrupted: {held} in {out}; continue with `dilic {command} --resume {out}`{how}",
                      highlight=False)
    return typer.Exit(130)
