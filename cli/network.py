"""`dilic coordinator`, `dilic agent`, `dilic run`, `dilic stop`, `dilic status`, `dilic router`."""

from __future__ import annotations

import logging
import os
import signal
import threading
import time
from contextlib import contextmanager
from pathlib import Path
from typing import Annotated, Optional

import typer
from rich.table import Table

from dilic.agents.core.pacing import DEFAULT_HOLD
from dilic.agents.errors import DilicError
from dilic.agents.services import launch
from dilic.protocol import access, keys
from dilic.protocol.messages import StopRequest

from .common import (
    ConfigArg, DtOpt, ExactOpt, IterationsOpt, OutOpt, SeedOpt, SetOpt, console, err_console, fail, finish_run,
    ResumeOpt, interrupted, load_experiment, results_folder, resume_writer, terminate_like_ctrl_c, trial_progress,
    TrialDtypeOpt, writable_file,
)

app = typer.Typer()

ListenOpt = Annotated[Optional[list[str]], typer.Option("--listen", "-l", help="Zenoh endpoint to listen on, e.g. tcp/0.0.0.0:7447 (repeatable).")]
ConnectOpt = Annotated[Optional[list[str]], typer.Option("--connect", "-e", help="Zenoh endpoint to connect to, e.g. tcp/10.0.0.1:7447 (repeatable).")]
ZenohConfigOpt = Annotated[Optional[Path], typer.Option("--zenoh-config", help="Zenoh session config (JSON5); default: $ZENOH_CONFIG, else zenoh's defaults.")]
ExperimentOpt = Annotated[str, typer.Option("--experiment", "-x", help="Experiment name (the key prefix dilic/<name>/).")]
TeamOpt = Annotated[Optional[str], typer.Option(
    "--experiment", "-x", help="Experiment name (the key prefix dilic/<name>/); default: that of the team running "
                               "on this host (dilic run, dilic coordinator --listen), else paper.")]
ModeOpt = Annotated[Optional[str], typer.Option("--mode", help="Zenoh mode: peer or client (default: the config's, else peer).")]
JoinOpt = Annotated[float, typer.Option("--join-timeout", help="Seconds to wait for the team (or the coordinator) to appear.")]
RateOpt = Annotated[Optional[float], typer.Option(
    "--rate", min=0.001,
    help="Pace the trials by the wall clock: HZ samples per second, e.g. 1000 (default: as fast as the team can).")]
PacedOpt = Annotated[bool, typer.Option("--paced", help="Pace the trials at 1/dt: the arms' own time (--rate 1/dt).")]
HoldOpt = Annotated[int, typer.Option(
    "--hold", min=1, help="Paced: periods an agent waits for a neighbour's late state before it ends the trial "
                          "for the team (status deadline).")]
LowLatencyOpt = Annotated[bool, typer.Option(
    "--lowlatency", help="Zenoh's low-latency transport (QoS off); every process of the team must use it. On one "
                         "host over Unix-socket endpoints (unixsock-stream/PATH) it was faster for a pair, not for "
                         "larger teams: docs/benchmarks.md.")]
RtOpt = Annotated[Optional[int], typer.Option(
    "--rt-priority", min=1, max=99, help="Run the agent's control loop under SCHED_FIFO at this priority (needs "
                                         "CAP_SYS_NICE or an rtprio limit; see deploy/systemd).")]


def _rate(exp, rate: float | None, paced: bool) -> float | None:
    """The samples per second of a paced run (None: unpaced); says what it means."""
    if paced and rate is not None:
        fail("give --rate HZ or --paced (the rate 1/dt), not both")
    if paced:
        rate = 1 / exp.dt
    if rate is not None:
        speed = rate * exp.dt
        console.print(f"paced at {rate:g} samples per second (period {1e3 / rate:g} ms, dt {exp.dt * 1e3:g} ms: "
                      + ("the arms' own time)" if abs(speed - 1) < 1e-9 else f"{speed:g} x the arms' own time)"))
    return rate


def _logging(verbose: bool, coordinator: bool = False) -> None:
    """Warnings, or everything with --verbose. A coordinator whose output is not a
    terminal (a log file, journald) has no progress bar: it logs the team's joins,
    losses, stops and each trial's start anyway."""
    logging.basicConfig(level=logging.INFO if verbose else logging.WARNING,
                        format="%(asctime)s %(name)s %(levelname)s %(message)s")
    if coordinator and not console.is_terminal:
        logging.getLogger("dilic.agents.services.node").setLevel(logging.INFO)


@contextmanager
def _bus(zenoh_config: Path | None, listen: list[str] | None, connect: list[str] | None, mode: str | None = None,
         open_timeout: float = 0.0, lowlatency: bool = False, delivery: str | None = None):
    from dilic.agents.transport.zenoh_bus import ZenohBus, session_config  # zenoh only where a command needs it

    try:
        conf = session_config(zenoh_config=zenoh_config, listen=listen or (), connect=connect or (), mode=mode,
                              lowlatency=lowlatency)
        bus = ZenohBus(conf, open_timeout=open_timeout, delivery=delivery)
    except DilicError as err:
        fail(str(err))
    try:
        yield bus
    finally:
        bus.close()


@contextmanager
def _graceful():
    """First SIGINT/SIGTERM sets the event (clean shutdown); a second one exits at once."""
    stop = threading.Event()

    def handler(signum, frame):
        if stop.is_set():
            os._exit(130)
        stop.set()

    old = {s: signal.signal(s, handler) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield stop
    finally:
        for s, h in old.items():
            signal.signal(s, h)


RecordOpt = Annotated[Optional[Path], typer.Option(
    "--record", help="Write the team's bus traffic to this MCAP file (Foxglove, PlotJuggler), with the "
                     "experiment: its metrics can be recomputed from it alone.")]

ProfileOpt = Annotated[str, typer.Option(
    "--profile", help="The recording's MCAP profile: json (Foxglove, PlotJuggler), or ros2 (ROS 2's readers, "
                      "rosbags and mcap-ros2-support: JointState and String messages in CDR; the ros2 extra; "
                      "docs/recordings.md).")]


def _check_profile(flag: str, record: Path | None, profile: str) -> None:
    """A recording's profile refused before anything starts: not one, its extra missing,
    or given with no file to record to."""
    from dilic.agents.results.recording import check_profile

    try:
        check_profile(profile)
    except DilicError as err:
        fail(str(err))
    if record is None and profile != "json":
        fail(f"--profile {profile}: for a recording; give {flag} FILE too")


FoxgloveOpt = Annotated[Optional[int], typer.Option(
    "--foxglove", min=1, max=65535, help="Serve the team's bus traffic live to Foxglove on ws://127.0.0.1:PORT "
                                         "(the channels of a recording).")]


def _coordinate(exp, out: Path, bus, join_timeout: float, resume=None, command: str = "coordinator",
               plots: bool = True, record: Path | None = None, foxglove: int | None = None,
               rate: float | None = None, hold: int = DEFAULT_HOLD, record_profile: str = "json",
               trial_dtype: str = "float32") -> None:
    """`dilic coordinator`'s run on ``bus``, with its progress bar, then the figures and the summary."""
    done = resume.recorded if resume is not None else 0
    try:
        with trial_progress(exp.iterations, waiting="waiting for agents", done=done) as on_trial:
            launch.coordinate(experiment=exp, bus=bus, out=out, join_timeout=join_timeout, resume=resume,
                              record=record, foxglove=foxglove, rate=rate, hold=hold, on_trial=on_trial, say=_say,
                              record_profile=record_profile, trial_dtype=trial_dtype)
    except launch.RunInterrupted as stop:
        raise _interrupted(stop, command) from None
    finish_run(out, plots)


def _say(text: str) -> None:
    console.print(text, highlight=False, markup=False)


def _interrupted(stop, command: str):
    how = " (with the same --listen / --connect)" if command == "coordinator" else ""
    return interrupted(stop.out, stop.recorded, stop.total, command, how)


@app.command()
def coordinator(
    config: ConfigArg = None, iterations: IterationsOpt = None, dt: DtOpt = None, seed: SeedOpt = None,
    out: OutOpt = None, set_: SetOpt = None, exact_law: ExactOpt = False, listen: ListenOpt = None, connect: ConnectOpt = None,
    zenoh_config: ZenohConfigOpt = None, mode: ModeOpt = None, join_timeout: JoinOpt = 120.0,
    resume: ResumeOpt = None,
    verbose: Annotated[bool, typer.Option("--verbose", "-v", help="Log every join, loss, stop and trial end (INFO).")] = False,
    plots: Annotated[bool, typer.Option(help="Draw the figures at the end.")] = True, record: RecordOpt = None,
    profile: ProfileOpt = "json",
    foxglove: FoxgloveOpt = None, rate: RateOpt = None, paced: PacedOpt = False, hold: HoldOpt = DEFAULT_HOLD,
    lowlatency: LowLatencyOpt = False, trial_dtype: TrialDtypeOpt = "float32",
) -> None:
    """Serve the agents their configuration, run the trials, write the results folder."""
    _logging(verbose, coordinator=True)
    terminate_like_ctrl_c()
    writer = None
    if resume is not None:
        writer = resume_writer(resume, config=config, iterations=iterations, dt=dt, seed=seed, out=out, set_=set_,
                         exact_law=exact_law)
        exp, out = writer.exp, resume
        console.print(f"coordinator of [bold]{exp.name}[/]: resuming {out} after trial {writer.recorded} "
                      f"of {exp.iterations}; waiting for agents {[a.id for a in exp.agents]}")
    else:
        exp = load_experiment(config, set_, iterations, dt, seed, exact_law)
    rate = _rate(exp, rate, paced)  # refused before a results folder is made
    writable_file("--record", record)
    _check_profile("--record", record, profile)
    if resume is None:
        out = results_folder(out, exp.name, "coordinator")
        console.print(f"coordinator of [bold]{exp.name}[/]: waiting for agents {[a.id for a in exp.agents]} -> {out}")
    # this host's `dilic status`, `stop` and `watch` find it (a wildcard address: over loopback)
    here = next((e.replace("/0.0.0.0:", "/127.0.0.1:").replace("/[::]:", "/[::1]:") for e in listen or ()
                 if not zenoh_config), None)
    with _bus(zenoh_config, listen, connect, mode, open_timeout=join_timeout, lowlatency=lowlatency) as bus, \
            launch.announced(exp.name, here):
        try:
            _coordinate(exp, out, bus, join_timeout, resume=writer, plots=plots, record=record, foxglove=foxglove,
                        rate=rate, hold=hold, record_profile=profile, trial_dtype=trial_dtype)
        except DilicError as err:
            fail(str(err), code=1)


@app.command()
def agent(
    id: Annotated[int, typer.Option("--id", "-i", help="This agent's id.")],
    experiment: ExperimentOpt = "paper", listen: ListenOpt = None, connect: ConnectOpt = None,
    zenoh_config: ZenohConfigOpt = None, mode: ModeOpt = None, join_timeout: JoinOpt = 120.0,
    checkpoint: Annotated[Optional[Path], typer.Option(help="File for this agent's learned profiles, resumed from after a restart of the same run; default ~/.local/state/dilic/<experiment>/agent-<id>.npz.")] = None,
    watchdog: Annotated[float, typer.Option(help="Seconds without a neighbour's state before the trial is ended early.")] = 1.0,
    verbose: Annotated[bool, typer.Option("--verbose", "-v", help="Log every join, loss, stop and trial end (INFO).")] = False,
    rt_priority: RtOpt = None,
    cpus: Annotated[Optional[str], typer.Option(
        "--cpus", help="Paced trials: run this agent on these CPUs only, e.g. 1 or 2,3.")] = None,
    spin_us: Annotated[float, typer.Option(
        "--spin-us", min=0.0, help="Paced trials: the last microseconds before a sample's time waited out awake "
                                   "rather than asleep (a wake-up is late by tens of us).")] = 100.0,
    lowlatency: LowLatencyOpt = False,
) -> None:
    """Run one manipulator; it gets its configuration from the coordinator (and, for a
    paced run, its rate: --rate is the coordinator's)."""
    from dilic.agents.transport import realtime
    from dilic.agents.services.launch import die_with_parent
    from dilic.agents.services.node import default_checkpoint, run_agent

    _logging(verbose)
    die_with_parent()
    checkpoint = checkpoint or default_checkpoint(experiment, id)
    cpu_list = None
    if cpus:
        try:
            cpu_list = [int(c) for c in cpus.split(",")]
        except ValueError:
            fail(f"--cpus {cpus}: give CPU numbers separated by commas, e.g. 2,3")
    # the CPUs first: zenoh's threads, started with the session, keep them; the priority is the loop's own
    for problem in realtime.prepare(cpus=cpu_list):
        err_console.print(f"warning: agent {id}: {problem}", highlight=False)
    with _graceful() as stop, _bus(zenoh_config, listen, connect, mode, open_timeout=join_timeout,
                                   lowlatency=lowlatency) as bus:
        for problem in realtime.prepare(rt_priority=rt_priority):
            err_console.print(f"warning: agent {id}: {problem}", highlight=False)
        try:
            svc = run_agent(agent=id, experiment=experiment, bus=bus, checkpoint=checkpoint, stop=stop,
                            join_timeout=join_timeout, watchdog=watchdog, spin=spin_us * 1e-6)
        except DilicError as err:
            fail(str(err), code=1)
    if svc is None:  # stopped before the coordinator answered
        return
    if svc.dropped:
        console.print(f"agent {id}: refused messages: {dict(svc.dropped)}")
    if svc.stragglers and verbose:
        console.print(f"agent {id}: {svc.stragglers} neighbour states came after their trial had ended here "
                      "(expected after an early end; ignored)")


@app.command()
def run(
    config: ConfigArg = None, iterations: IterationsOpt = None, dt: DtOpt = None, seed: SeedOpt = None,
    out: OutOpt = None, set_: SetOpt = None, exact_law: ExactOpt = False, join_timeout: JoinOpt = 60.0,
    resume: ResumeOpt = None,
    verbose: Annotated[bool, typer.Option("--verbose", "-v", help="Log every join, loss, stop and trial end (INFO).")] = False,
    plots: Annotated[bool, typer.Option(help="Draw the figures at the end.")] = True, record: RecordOpt = None,
    profile: ProfileOpt = "json",
    foxglove: FoxgloveOpt = None, rate: RateOpt = None, paced: PacedOpt = False, hold: HoldOpt = DEFAULT_HOLD,
    rt_priority: RtOpt = None,
    lowlatency: Annotated[bool, typer.Option(
        "--lowlatency", help="Zenoh's low-latency transport (QoS off) over Unix sockets in a temporary folder, "
                             "instead of TCP on loopback: faster for a pair (docs/benchmarks.md).")] = False,
    trial_dtype: TrialDtypeOpt = "float32",
) -> None:
    """The coordinator here and one OS process per agent, over Zenoh on loopback
    (or Unix sockets)."""
    _logging(verbose, coordinator=True)
    terminate_like_ctrl_c()
    writer = None
    if resume is not None:  # the agents resume from the folder's checkpoints
        writer = resume_writer(resume, config=config, iterations=iterations, dt=dt, seed=seed, out=out, set_=set_,
                         exact_law=exact_law)
        exp, out = writer.exp, resume
    else:
        exp = load_experiment(config, set_, iterations, dt, seed, exact_law)
    rate = _rate(exp, rate, paced)  # refused before a results folder is made
    writable_file("--record", record)
    _check_profile("--record", record, profile)
    if resume is None:
        out = results_folder(out, exp.name, "run")
    try:
        with trial_progress(exp.iterations, waiting="waiting for agents",
                            done=writer.recorded if writer is not None else 0) as on_trial:
            launch.run_team(experiment=exp, out=out, join_timeout=join_timeout, resume=writer, record=record,
                            foxglove=foxglove, rate=rate, hold=hold, rt_priority=rt_priority, lowlatency=lowlatency,
                            verbose=verbose, on_trial=on_trial, say=_say, record_profile=profile,
                            trial_dtype=trial_dtype)
    except launch.RunInterrupted as stop:
        raise _interrupted(stop, "run") from None
    except DilicError as err:
        fail(str(err), code=1)
    finish_run(out, plots)


def _ask_coordinator(bus, key: str, experiment: str, timeout: float, payload=None):
    """The coordinator's answer to a query on ``key``, asked again until ``timeout``
    (a session just opened may not reach it at once); exits when none comes."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        answer = bus.request(key, timeout=min(1.0, deadline - time.monotonic()), payload=payload)
        if answer is not None:
            return answer
    fail(f"no coordinator of experiment '{experiment}' answered within {timeout:g} s; for a team on another host "
         f"give its endpoint, e.g. --connect tcp/HOST:7447 (dilic run and dilic coordinator print theirs), "
         f"and --experiment its name", code=1)


@contextmanager
def _team_bus(experiment: str | None, zenoh_config: Path | None, listen: list[str] | None,
              connect: list[str] | None, mode: str | None, timeout: float):
    """The bus of an operator's command (status, stop, watch) and the experiment it asks
    about. Given no endpoint and no Zenoh configuration, it connects to the team running
    on this host (the newest `dilic run`, or `dilic coordinator --listen`), and takes
    its experiment when none is given."""
    from dilic.agents.services.launch import find_local_team

    if not (zenoh_config or listen or connect or os.environ.get("ZENOH_CONFIG")):
        team = find_local_team(experiment)
        if team is not None:
            connect, experiment = [team["endpoint"]], team["experiment"]
    with _bus(zenoh_config, listen, connect, mode, open_timeout=timeout) as bus:
        yield bus, experiment or "paper"


@app.command()
def stop(
    experiment: TeamOpt = None, listen: ListenOpt = None, connect: ConnectOpt = None,
    zenoh_config: ZenohConfigOpt = None, mode: ModeOpt = None,
    timeout: Annotated[float, typer.Option(help="Seconds to wait for the coordinator's answer.")] = 5.0,
    at_sample: Annotated[Optional[int], typer.Option(
        "--at-sample", min=0, help="End the running trial after this many samples instead of now: the team "
                                   "ends on exactly that sample, in every transport.")] = None,
) -> None:
    """Emergency stop: end the running trial now (learning takes it as a shorter trial)."""
    with _team_bus(experiment, zenoh_config, listen, connect, mode, timeout) as (bus, experiment):
        _ask_coordinator(bus, keys.stop_request(experiment), experiment, timeout,
                         payload=StopRequest(experiment=experiment, reason="stop requested", at_sample=at_sample))
        when = "now" if at_sample is None else f"after sample {at_sample}"
        console.print(f"stop requested: the coordinator of '{experiment}' ends the running trial {when}")


@app.command()
def status(
    experiment: TeamOpt = None, listen: ListenOpt = None, connect: ConnectOpt = None,
    zenoh_config: ZenohConfigOpt = None, mode: ModeOpt = None,
    timeout: Annotated[float, typer.Option(help="Seconds to wait for the coordinator's answer.")] = 5.0,
) -> None:
    """Who is alive, and which iteration and sample each agent is at (asks the coordinator)."""
    with _team_bus(experiment, zenoh_config, listen, connect, mode, timeout) as (bus, experiment):
        team = _ask_coordinator(bus, keys.team_status(experiment), experiment, timeout)
        table = Table(title=f"dilic/{experiment}: trial {team.iteration} of {team.iterations}")
        for col in ("agent", "alive", "iteration", "sample", "running", "refused"):
            table.add_column(col, justify="right")
        seen = {st.agent: st for st in team.agents}
        for i in sorted(set(seen) | set(team.alive)):
            st = seen.get(i)
            alive = "yes" if i in team.alive else "no"
            if st is None:
                table.add_row(str(i), alive, "", "", "", "")
            else:
                table.add_row(str(i), alive, str(st.iteration), str(st.sample), "yes" if st.running else "no",
                              str(st.refused))
        console.print(table)


SPARK = "▁▂▃▄▅▆▇█"


def sparkline(values: list[float], statuses: list[str]) -> str:
    """The last trials' errors, one character each on a log scale (! for a trial that
    ended early: its error is over a shorter time)."""
    import math

    good = [v for v in values if v > 0 and math.isfinite(v)]
    if not good:
        return ""
    lo, hi = math.log10(min(good)), math.log10(max(good))
    out = []
    for v, st in zip(values, statuses):
        if st != "complete" or not (v > 0 and math.isfinite(v)):
            out.append("!")
        else:
            f = 0.0 if hi == lo else (math.log10(v) - lo) / (hi - lo)
            out.append(SPARK[min(len(SPARK) - 1, int(f * len(SPARK)))])
    return "".join(out)


def watch_table(team) -> Table:
    """The live view of a team status: per agent, where it is and how it learns."""
    last = team.history[-1] if team.history else None
    title = f"dilic/{team.experiment}: trial {team.iteration} of {team.iterations}"
    if last is not None:
        title += f"; trial {last.iteration}: {last.status}"
    table = Table(title=title)
    for col in ("agent", "alive", "trial", "sample", "rms gamma_hat now", "last trials (rms gamma, log)",
                "last rms gamma"):
        table.add_column(col, justify="left" if col.startswith("last trials") else "right")
    seen = {st.agent: st for st in team.agents}
    for col, i in enumerate(team.ids or sorted(set(seen) | set(team.alive))):
        st = seen.get(i)
        rms = [h.gamma_rms[col] for h in team.history] if team.ids else []
        curve = sparkline(rms, [h.status for h in team.history])
        table.add_row(str(i), "yes" if i in team.alive else "[red]lost[/]",
                      str(st.iteration) if st else "", str(st.sample) if st else "",
                      f"{st.gamma_hat_rms:.3g}" if st and st.running else "", curve,
                      f"{rms[-1]:.3g}" if rms else "")
    return table


@app.command()
def watch(
    experiment: TeamOpt = None, listen: ListenOpt = None, connect: ConnectOpt = None,
    zenoh_config: ZenohConfigOpt = None, mode: ModeOpt = None,
    period: Annotated[float, typer.Option(min=0.05, help="Seconds between refreshes.")] = 0.5,
    once: Annotated[bool, typer.Option("--once", help="Print the view once and exit.")] = False,
    timeout: Annotated[float, typer.Option(help="Seconds to wait for the coordinator's answer.")] = 5.0,
) -> None:
    """A live view of a running team (asks the coordinator): per agent its trial and sample,
    the running trial's rms gamma_hat, the last trials' errors as a curve, alive or lost."""
    from rich.live import Live

    with _team_bus(experiment, zenoh_config, listen, connect, mode, timeout) as (bus, experiment):
        team = _ask_coordinator(bus, keys.team_status(experiment), experiment, timeout)
        if once:
            console.print(watch_table(team))
            return
        with _graceful() as stop, Live(watch_table(team), console=console, refresh_per_second=4) as live:
            while not stop.is_set():
                stop.wait(period)
                team = bus.request(keys.team_status(experiment), timeout=min(timeout, 2.0))
                if team is None:
                    live.stop()
                    console.print(f"the coordinator of '{experiment}' no longer answers (the experiment is over, "
                                  "or its link was lost)")
                    return
                live.update(watch_table(team))


@app.command()
def router(
    listen: ListenOpt = None, connect: ConnectOpt = None, zenoh_config: ZenohConfigOpt = None,
) -> None:
    """A Zenoh router for teams that want a hub (zenohd is not on PyPI; this session is one).
    With a configuration from `dilic lockdown`, it holds the team's access-control list.
    It listens only where it is told: no interface is opened by default."""
    if not listen and zenoh_config is None and not os.environ.get("ZENOH_CONFIG"):
        fail("give --listen ENDPOINT, the address the team reaches, e.g. --listen tcp/10.0.0.2:7447 "
             "(tcp/0.0.0.0:7447 opens every interface), or --zenoh-config FILE")
    from dilic.agents.transport.bus import SessionNotes
    from dilic.agents.transport.zenoh_bus import SessionTokens, session_config

    with _graceful() as stop, _bus(zenoh_config, listen, connect, "router") as bus:
        roles = _roles(session_config(zenoh_config=zenoh_config))
        sessions, notes = SessionTokens(bus), SessionNotes()
        console.print(f"router listening on {listen or bus.listening()}; Ctrl-C to stop")
        try:
            while not stop.wait(0.05):
                for who in sessions.poll():
                    held = sessions.sessions(who)
                    if held and roles is not None and who not in roles:
                        if notes.due(who):
                            err_console.print(
                                f"warning: {who} has {len(held)} session{'s' * (len(held) > 1)} ({notes.zids(held)}): a certificate "
                                "with no role in the team's access list. It can read and write nothing, but each "
                                "of its sessions takes one of the router's (at most "
                                f"{access.MAX_SESSIONS}): revoke it, and bound sessions per source address with "
                                "the firewall (docs/reliability.md)", highlight=False)
                    elif len(held) > 1:
                        if notes.due(who):
                            err_console.print(f"warning: {who} has {len(held)} sessions ({notes.zids(held)}): its "
                                              "credential is in use by another process", highlight=False)
                    else:
                        notes.clear(who)
        finally:
            sessions.close()


def _roles(conf) -> set[str] | None:
    """The identities the router's access list gives a role (its subjects' certificate
    names and user names), or None when it holds no access list."""
    import json

    acl = json.loads(conf.get_json("access_control"))
    if not acl.get("enabled"):
        return None
    return {name for s in acl.get("subjects") or []
            for name in (s.get("cert_common_names") or []) + (s.get("usernames") or [])}


@app.command()
def record(
    out: Annotated[Path, typer.Option("--out", "-o", help="The MCAP file to write.")],
    experiment: ExperimentOpt = "paper", listen: ListenOpt = None, connect: ConnectOpt = None,
    zenoh_config: ZenohConfigOpt = None, mode: ModeOpt = None,
    duration: Annotated[Optional[float], typer.Option(help="Stop after this many seconds; default: at the "
                                                           "experiment's end, or Ctrl-C.")] = None,
    profile: ProfileOpt = "json",
) -> None:
    """Record a running team's bus traffic to MCAP, from a subscriber of its own."""
    from dilic.agents.results.recording import Recorder

    writable_file("--out", out)
    _check_profile("--out", out, profile)
    with _graceful() as stop, _bus(zenoh_config, listen, connect, mode, delivery=FOLLOW_DELIVERY) as bus:
        try:
            rec = Recorder(out, experiment, bus, profile=profile)
        except DilicError as err:
            fail(str(err))
        console.print(f"recording dilic/{experiment}/** to {out}, on the team's simulated time from the first "
                      "trial start (it carries dt)")
        _follow(bus, rec, experiment, stop, duration, "recorded")
    console.print(f"recorded {rec.messages} messages to {out}")


# A follower (`dilic record`, `dilic ros2`) takes messages off the network as they come
# and writes them from its own loop: written from zenoh's callback thread, a slow
# writer (rclpy's publish under load) held the links' reads back, and an agent whose
# session closed after its linger lost its last report on the way.
FOLLOW_DELIVERY = "queue"


def _follow(bus, rec, experiment: str, stop: threading.Event, duration: float | None, done: str) -> None:
    """Feed ``rec`` (a Recorder subscribed to the team) until the experiment's end and
    quiet, ``duration`` s, or ``stop``; then close it."""
    from dilic.protocol.messages import End

    ended = []
    bus.subscribe(keys.end(experiment), lambda key, msg: ended.append(msg) if isinstance(msg, End) else None)
    # A coordinator that answers a query sent after the subscriptions has them (one
    # link, in order): from then on nothing it sends is missed. One that does not
    # answer yet (a recorder started before the team) gets them when it comes.
    reached = time.monotonic() + 3.0
    while time.monotonic() < reached and not stop.is_set():
        if bus.request(keys.team_status(experiment), timeout=0.5) is not None:
            console.print(f"the coordinator of '{experiment}' is reached: its messages are {done} from now on")
            break
    deadline = None if duration is None else time.monotonic() + duration
    while not stop.is_set() and not ended and (deadline is None or time.monotonic() < deadline):
        bus.idle(0.05)
    if ended and not stop.is_set():
        # the end comes on the coordinator's link, the agents' last reports on their
        # own: they were sent before it, but may arrive after it. Follow until quiet.
        rec.until_quiet(bus, stop=stop)
    with bus.lock:
        rec.close()


@app.command("ros2")
def ros2(
    config: Annotated[Optional[Path], typer.Argument(
        help="The team's experiment TOML, with the coordinator's options below: then each trial's metrics too "
             "(and a URDF arm's joint names). Omitted, with no option: states and events only.")] = None,
    iterations: IterationsOpt = None, dt: DtOpt = None, seed: SeedOpt = None, set_: SetOpt = None,
    exact_law: ExactOpt = False,
    experiment: ExperimentOpt = "paper", listen: ListenOpt = None, connect: ConnectOpt = None,
    zenoh_config: ZenohConfigOpt = None, mode: ModeOpt = None,
    duration: Annotated[Optional[float], typer.Option(help="Stop after this many seconds; default: at the "
                                                           "experiment's end, or Ctrl-C.")] = None,
    depth: Annotated[int, typer.Option(min=1, help="Messages each topic keeps for subscribers that come late "
                                                   "(transient local).")] = 10000,
) -> None:
    """Publish a running team to ROS 2 (rclpy), beside it: each agent's state as
    sensor_msgs/JointState on /dilic/<experiment>/agent_<i>/joint_states, stamped with
    the team's simulated time; every message as std_msgs/String (JSON), each trial's
    metrics. The ROS 2 domain is the environment's (ROS_DOMAIN_ID)."""
    from dilic.agents.results import ros2_bridge
    from dilic.agents.results.recording import Recorder, check_profile
    from dilic.protocol.messages import TrialStart

    exp = None
    if config is not None or set_ or iterations is not None or dt is not None or seed is not None or exact_law:
        exp = load_experiment(config, set_, iterations, dt, seed, exact_law)
        experiment = exp.name

    try:
        check_profile("ros2")  # rosbags: the profile's messages
        ros_node = ros2_bridge.node(f"dilic_{experiment}".replace("-", "_"))
    except DilicError as err:
        fail(str(err))
    pubs, wrong = ros2_bridge.Publishers(ros_node, depth), []
    try:
        with _graceful() as stop, _bus(zenoh_config, listen, connect, mode, delivery=FOLLOW_DELIVERY) as bus:
            if exp is not None:  # the metrics are the team's only if its trials are this experiment's
                def check(key, msg):
                    if isinstance(msg, TrialStart) and (msg.dt, msg.nominal) != (exp.dt, exp.samples):
                        err_console.print(
                            f"error: the team's trial {msg.iteration} has dt = {msg.dt:g} s and {msg.nominal} "
                            f"samples, the experiment given {exp.dt:g} s and {exp.samples}: give the coordinator's "
                            "experiment and options (or none, for states and events only)", highlight=False)
                        wrong.append(msg)
                        stop.set()
                bus.subscribe(keys.trial_start(experiment), check)
            rec = Recorder(None, experiment, bus, experiment=exp, profile="ros2", sink=pubs)
            console.print(f"publishing dilic/{experiment}/** to ROS 2 (node /{ros_node.get_name()}), on the "
                          "team's simulated time" + (", with each trial's metrics" if exp is not None else
                                                     " from the first trial start (no experiment: no metrics)"))
            _follow(bus, rec, experiment, stop, duration, "published")
        pubs.close()
    finally:
        ros_node.destroy_node()
    if wrong:
        raise typer.Exit(2)
    console.print(f"published {pubs.published} ROS 2 messages of {rec.messages} dilic messages")


@app.command()
def replay(
    file: Annotated[Path, typer.Argument(help="An MCAP file written by dilic record or --record (either profile).")],
    listen: ListenOpt = None, connect: ConnectOpt = None, zenoh_config: ZenohConfigOpt = None, mode: ModeOpt = None,
    speed: Annotated[float, typer.Option(min=1e-6, help="Times faster than recorded.")] = 1.0,
) -> None:
    """Publish a recording again with its recorded timing, from its first trial's start (a
    coordinator's --record: its simulated time, a trial of T s in T s), for a viewer or to test a tool."""
    from dilic.agents.results.recording import replay as replay_file

    if not file.is_file():
        fail(f"{file}: no such recording")
    with _bus(zenoh_config, listen, connect, mode) as bus:
        try:
            n = replay_file(file, bus, speed=speed)
        except DilicError as err:
            fail(str(err))
    console.print(f"replayed {n} messages from {file}")
