"""`dilic config ...`: see and check experiment configurations."""

from __future__ import annotations


from typing import Annotated

import typer

from .common import FAILING_EXIT, err_console, ConfigArg, DtOpt, ExactOpt, IterationsOpt, SeedOpt, SetOpt, load_experiment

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
    dry_run: Annotated[bool, typer.Option(
        help="Run trial 1 on the arms' models too (in memory, at its full length) and say whether it would end "
             "on a safety stop or a divergence: exit status 3 if it would.")] = True,
) -> None:
    """Validate an experiment without running it; dry-run its first trial on the arms' models."""
    from dilic.agents.services import preflight

    exp = load_experiment(config, set_, iterations, dt, seed, exact_law)
    typer.echo(f"ok: {exp.name}, {len(exp.agents)} agents, {exp.iterations} iterations, {exp.samples} samples per trial")
    from dilic.agents.services.coordinator import agent_bounds, hold_hops

    bounds = {a.id: agent_bounds(exp, a.id) for a in exp.agents}  # as each agent's slice gets them
    capped = [i for i, b in bounds.items() if b.depth is not None]
    if capped:
        who = ("every agent's loop_gain" if len(capped) == len(exp.agents) else
               f"the loop_gain of agents {', '.join(map(str, capped))} (whose D is not from the inertia)")
        typer.echo(f"graph: {max(exp.graph.hops().values())} hops from a leader, more than gains.depth_ref = "
                   f"{exp.gains.depth_ref}: {who} is {exp.gains.depth_rate * exp.dt:g} (depth_rate "
                   f"{exp.gains.depth_rate:g} /s), not {exp.gains.loop_gain:g}, and its loop_total is lowered in the "
                   "same ratio")
    held = sorted(i for i, h in hold_hops(exp).items() if h)
    if held:
        typer.echo(f"graph: agents {', '.join(map(str, held))} are more than gains.hold_hops = {exp.gains.hold_hops} "
                   "hops from a leader: after each trial each gives its profiles' first h samples (h its hops) "
                   "those of sample h, where its estimate held no leader's error yet")
    light = [(i, b.arm) for i, b in bounds.items() if b.arm is not None]
    before = sorted({f"{bounds[i].before_arm:g}" for i, _ in light})
    if light:
        typer.echo(f"arms: gains.loop_arm = {exp.gains.loop_arm:g} lowers the loop_gain of "
                   + ", ".join(f"agent {i} to {g:.3g}" for i, g in light)
                   + f" (not {' or '.join(before)}), and its loop_total in the same ratio: the fastest loop through each arm's inertia, with the "
                     "learning's own feedback and gravity's in it, stays within loop_arm per sample "
                     "(docs/learning.md, \"Light arms\")")
    if not dry_run:
        return
    if not preflight.dry_runnable(exp):
        typer.echo("trial 1 not dry-run: an adapter's or a ROS 2 plant is another program's (a robot)")
        return
    first = preflight.first_trial(exp)
    if not first.failed:
        typer.echo(f"trial 1, dry-run on the arms' models: {first.samples} of {first.of} samples, {first.status}")
        return
    err_console.print(f"[bold red]warning:[/] trial 1, dry-run on the arms' models, ends at sample {first.samples} "
                      f"of {first.of}: {first.status}. {first.why}. The law learns on from what each trial "
                      "ran; whether it recovers, only a run shows (docs/learning.md, Real arms)",
                      highlight=False)
    raise typer.Exit(FAILING_EXIT)
